"""The search-budget screen: Algorithm 1 as written (trap test on, nu = 0.05) with more
iterations per action than Table I's n_max = 500.

The paper ran its MCTS "with 8 threads" (Sec. VI-E) and gives n_max = 500 without saying whether
that is per thread or in all. If each thread ran 500 iterations, its planner searched up to
4,000 iterations per action, and IsTrapped's g_hat (the best reward any of them saw) would be
higher than one 500-iteration search's. This screen runs Table I's "Ours" (K 8, d_max 3) at
n_max 2,000 on the same scenes and seeds as the other screens; the n_max 500 row on the same
seeds is `eval_table1_cpu/` cut at nu = 0.05 afterwards.
"""

from pushsort_jax.configs._common import algorithm1_screen
from pushsort_jax.experiment import Task
from pushsort_jax.scene import SceneDistribution

EXPERIMENT = algorithm1_screen(
    "study_budget",
    "Algorithm 1 as written (trap test on, nu 0.05): Table I's Ours (K 8, d_max 3) with n_max 2000 instead of "
    "500, 20 cubes x 2 classes",
    (Task("20 x 2, n_max 2000", SceneDistribution(num_objects=20, num_classes=2)),),
    iterations=2000,
)
