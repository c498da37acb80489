"""Fig. 5 (bottom): 20 objects, 2 classes, 10-50 % U-shaped non-convex objects (Sec. VI-C).

The paper gives these results only as a plot, so there are no paper numbers to print.
"""

from pushsort_jax import episode, mcts
from pushsort_jax.experiment import Experiment, Method, Task
from pushsort_jax.scene import SceneDistribution

EXPERIMENT = Experiment(
    name="fig5_ushapes",
    description="Fig. 5: 20 objects (2 classes) with 10-50 % U-shapes; Ours, n_min 500 / n_max 1500 / nu_t 0.2, d_max 3",
    tasks=tuple(Task(f"20 objs, {p}% U", SceneDistribution(num_objects=20, num_classes=2, u_share=p / 100))
                for p in (10, 20, 30, 40, 50)),
    methods=(Method("Ours", episode.PlannerConfig(
        planner=mcts.MCTSConfig(min_iterations=500, max_iterations=1500, num_leaves=8), max_steps=1000,
        use_trap_test=False)),),
)
