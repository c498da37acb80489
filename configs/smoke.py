"""A smoke test of the whole evaluation path: two tiny tasks, two methods, three trials.

Finishes on a CPU in a minute or two (``pushsort eval smoke``); CI runs it.
"""

from pushsort_jax import baselines, episode, mcts
from pushsort_jax.experiment import Experiment, Method, Task
from pushsort_jax.scene import SceneDistribution

EXPERIMENT = Experiment(
    name="smoke",
    description="smoke test: 6 and 8 cubes, 2 classes; Ours (n_max 16, K 8, d_max 2, trap test on) and Greedy-one-step; step cap 10",
    tasks=(Task("6 objs, 2 classes", SceneDistribution(num_objects=6, num_classes=2)),
           Task("8 objs, 2 classes", SceneDistribution(num_objects=8, num_classes=2))),
    methods=(Method("Ours", episode.PlannerConfig(
                 planner=mcts.MCTSConfig(max_iterations=16, num_leaves=8, rollout_depth=2), max_steps=10,
                 use_trap_test=True)),
             Method("Greedy-one-step", episode.PlannerConfig(planner=baselines.GreedyOneStep(), max_steps=10,
                                                             use_trap_test=False))),
    trials=3,
    batch_size=3,
)
