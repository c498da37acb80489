"""Root parallelisation: the paper's "8 threads" (Sec. VI-E) read as root parallelisation,
Algorithm 1 as written (trap test on, nu = 0.05).

`mcts.RootParallelMCTS`: 8 independent trees of Table I's "Ours" (n_max 500 each, K 8, d_max 3),
merged at the root; g_hat is the best reward any tree saw. That is 4,000 iterations an action,
the budget that `studies/search_budget/study_budget.py` (one tree of 2,000) showed to avoid the trap test's
false alarms. The one-tree row on the same seeds is `eval_table1_cpu/` cut at nu = 0.05.
"""

import dataclasses

from pushsort_jax.configs._common import algorithm1_screen
from pushsort_jax.experiment import Method, Task
from pushsort_jax.mcts import RootParallelMCTS
from pushsort_jax.scene import SceneDistribution

_SCREEN = algorithm1_screen(
    "study_root_parallel",
    "Algorithm 1 as written (trap test on, nu 0.05): Table I's Ours (n_max 500, K 8, d_max 3) as 8 root-parallel "
    "trees (the paper's 8 threads), 20 cubes x 2 classes",
    (Task("20 x 2, 8 trees", SceneDistribution(num_objects=20, num_classes=2)),),
)
(_OURS,) = _SCREEN.methods
EXPERIMENT = dataclasses.replace(_SCREEN, methods=(Method("Ours, 8 trees", dataclasses.replace(
    _OURS.planner, planner=RootParallelMCTS(_OURS.planner.planner, num_trees=8))),))
