"""The tree-reuse study (Sec. VII's future work): Ours with and without reusing the
executed action's subtree, at the same number of new iterations per action (K 8, d_max 3,
step cap 300).

As in study_search, the improvement test of IsTrapped is off and applied afterwards for every
nu (`evaluate.with_trap_test`); with reuse, g_hat includes the kept subtree's values, so the
test reads a better-informed g_hat. "n_max 500" on 20 objects is study_search's
"K=8, lambda=100" (the same planner, scenes and seeds), so either run serves as the baseline.
"""

from pushsort_jax import episode, mcts
from pushsort_jax.experiment import Experiment, Method, Task
from pushsort_jax.scene import SceneDistribution

EXPERIMENT = Experiment(
    name="study_reuse",
    description="Ours vs. Ours with tree reuse, n_max 100 and 500 new iterations per action, K 8, d_max 3, "
                "trap test off (nu applied afterwards), step cap 300",
    tasks=(Task("20 objs, 2 classes", SceneDistribution(num_objects=20, num_classes=2)),
           Task("12 objs, 2 classes", SceneDistribution(num_objects=12, num_classes=2))),
    methods=tuple(Method(f"n_max {n}{', reuse' if reuse else ''}", episode.PlannerConfig(
        planner=mcts.MCTSConfig(max_iterations=n, num_leaves=8, reuse_tree=reuse), use_trap_test=False,
        max_steps=300))
        for n in (500, 100) for reuse in (True, False)),
    batch_size=16,
)
