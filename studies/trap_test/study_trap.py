"""Why Table I's look-ahead baselines fall short: the same planners with IsTrapped's
improvement test (nu = 0.05, Sec. V-B) on and off; 20 cubes, 2 classes, n 500, step cap 300."""

import dataclasses

from pushsort_jax.configs._common import methods
from pushsort_jax.experiment import Experiment, Method, Task
from pushsort_jax.scene import SceneDistribution

_BASE = methods(("Greedy-rollout", "MCTS-no-rollout", "Ours-avg", "Ours"), max_steps=300)

EXPERIMENT = Experiment(
    name="study_trap",
    description="Greedy-rollout, MCTS-no-rollout, Ours-avg, Ours with the trap test on and off; 20 cubes, 2 classes, n 500, K 8, step cap 300",
    tasks=(Task("20 objs, 2 classes", SceneDistribution(num_objects=20, num_classes=2)),),
    methods=tuple(Method(f"{m.name}, trap {'on' if trap else 'off'}", dataclasses.replace(m.planner, use_trap_test=trap))
                  for m in _BASE for trap in (True, False)),
)
