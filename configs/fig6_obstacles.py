"""Figs. 5-6: 20 cubes, 2 classes, 1-3 immovable obstacles, three (n_min, n_max, d_max)
settings with the random rollout policy (Sec. VI-C). The learned-policy columns need a
trained policy: add ``Method(..., policy="path/to/policy")`` rows once one exists.
The paper gives these results only as a plot, so there are no paper numbers to print.
"""

from pushsort_jax import episode, mcts
from pushsort_jax.experiment import Experiment, Method, Task
from pushsort_jax.scene import SceneDistribution

SETTINGS = ((500, 1500, 6), (500, 1500, 3), (500, 500, 6))

EXPERIMENT = Experiment(
    name="fig6_obstacles",
    description="Fig. 6: 20 cubes, 2 classes, 1-3 obstacles; (n_min, n_max, d_max) in (500,1500,6), (500,1500,3), (500,500,6); random policy",
    tasks=tuple(Task(f"20 objs, {k} obstacles", SceneDistribution(num_objects=20, num_classes=2, num_obstacles=k))
                for k in (1, 2, 3)),
    methods=tuple(Method(f"random {a}-{b}-{d}", episode.PlannerConfig(
        planner=mcts.MCTSConfig(min_iterations=a, max_iterations=b, rollout_depth=d, num_leaves=8), max_steps=1000,
        use_trap_test=False))
        for a, b, d in SETTINGS),
)
