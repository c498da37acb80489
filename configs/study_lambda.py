"""Issue 3's study: lambda of the reward (Eq. 3-5; the paper gives none) and the IsTrapped
improvement test (nu = 0.05, Sec. V-B), Ours on 20 cubes of 2 classes, n_max 500, K 8."""

from pushsort_jax import episode, mcts
from pushsort_jax.experiment import Experiment, Method, Task
from pushsort_jax.scene import SceneDistribution

EXPERIMENT = Experiment(
    name="study_lambda",
    description="Ours with lambda in {30, 100, 400} m^-2, trap test on/off; 20 cubes, 2 classes, n_max 500, K 8, step cap 300",
    tasks=(Task("20 objs, 2 classes", SceneDistribution(num_objects=20, num_classes=2)),),
    methods=tuple(Method(f"lambda={lam:g}, trap {'on' if trap else 'off'}", episode.PlannerConfig(
        planner=mcts.MCTSConfig(max_iterations=500, num_leaves=8), lam=lam, use_trap_test=trap, max_steps=300))
        for lam in (30.0, 100.0, 400.0) for trap in (True, False)),
)
