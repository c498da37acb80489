"""Issue 3's study: success and steps of Ours against K, the leaves per wave (20 cubes,
2 classes, n_max 500, d_max 3). K changes only how the 500 iterations are batched
(virtual loss spreads a wave's K leaves), so the paper's sequential MCTS is K = 1."""

from pushsort_jax import episode, mcts
from pushsort_jax.experiment import Experiment, Method, Task
from pushsort_jax.scene import SceneDistribution

EXPERIMENT = Experiment(
    name="study_leaves",
    description="Ours vs. K (leaves per wave) = 1, 8, 32, 128; 20 cubes, 2 classes, n_max 500, d_max 3, step cap 300",
    tasks=(Task("20 objs, 2 classes", SceneDistribution(num_objects=20, num_classes=2)),),
    methods=tuple(Method(f"K={k}", episode.PlannerConfig(planner=mcts.MCTSConfig(max_iterations=500, num_leaves=k),
                                                          max_steps=300))
                  for k in (1, 8, 32, 128)),
)
