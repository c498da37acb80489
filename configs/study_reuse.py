"""Issue 3's tree-reuse study (Sec. VII's future work): Ours with and without reusing the
executed action's subtree, at the same number of new iterations per action."""

from pushsort_jax import episode, mcts
from pushsort_jax.experiment import Experiment, Method, Task
from pushsort_jax.scene import SceneDistribution

EXPERIMENT = Experiment(
    name="study_reuse",
    description="Ours vs. Ours with tree reuse, n_max 100 and 500 new iterations per action, K 8, d_max 3, step cap 300",
    tasks=(Task("12 objs, 2 classes", SceneDistribution(num_objects=12, num_classes=2)),
           Task("20 objs, 2 classes", SceneDistribution(num_objects=20, num_classes=2))),
    methods=tuple(Method(f"n_max {n}{', reuse' if reuse else ''}", episode.PlannerConfig(
        planner=mcts.MCTSConfig(max_iterations=n, num_leaves=8, reuse_tree=reuse), max_steps=300))
        for n in (100, 500) for reuse in (False, True)),
)
