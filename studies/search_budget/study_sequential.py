"""Sequential against batched search: the paper's sequential MCTS (K = 1 leaf per wave) against our batched
waves (K = 8), on the same seeds, with the trap test on (Algorithm 1 as written, nu = 0.05).

Algorithm 1 selects, expands, rolls out and backs up one leaf at a time. Our waves select K
leaves before any of their returns is backed up (virtual visits keep them apart,
`mcts` module docstring), so a wave's later leaves do not see its earlier leaves' returns.
With K = 1 the search is exactly sequential MCTS. The question is whether the batching
loses the improvement that IsTrapped needs: Table I's "Ours" (n_max 500, d_max 3) at K = 1,
20 cubes of 2 classes, on the default physics and on hard ground friction (the first screen's
gain, `world.PhysicsConfig.ground_friction_hard`). The K = 8 rows on the same seeds are
`eval_table1_cpu/` (default physics, cut at nu = 0.05 afterwards) and `eval_study_friction/`
("20 x 2, hard ground friction").
"""

from pushsort_jax.configs._common import algorithm1_screen
from pushsort_jax.experiment import Task
from pushsort_jax.scene import SceneDistribution
from pushsort_jax.world import PhysicsConfig

_SCENE = SceneDistribution(num_objects=20, num_classes=2)

EXPERIMENT = algorithm1_screen(
    "study_sequential",
    "Algorithm 1 as written (trap test on, nu 0.05): Table I's Ours with sequential MCTS (K 1), n_max 500, "
    "d_max 3, 20 cubes x 2 classes, hard ground friction and the default physics",
    (
        Task("20 x 2 hard, K 1", _SCENE, physics=PhysicsConfig(ground_friction_hard=True)),
        Task("20 x 2 default, K 1", _SCENE),
    ), num_leaves=1,
)
