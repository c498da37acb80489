"""The study of Ours' free parameters on Table I's 20 cubes of 2 classes (n_max 500,
d_max 3, step cap 300): lambda of the reward (Eqs. 3-5; the paper gives none), K, the leaves
per wave (virtual loss spreads a wave's K leaves; the paper's sequential MCTS is K = 1), and
nu of IsTrapped's improvement test (Sec. V-B).

Every method runs with the improvement test OFF and records each search's improvement
(g_hat - g(x)) / |g(x)|, so one run gives every nu exactly: `evaluate.with_trap_test` cuts a
trial where the test would have fired (summary.md's last table; nu = 0.05 is the paper's
Algorithm 1). Methods are listed in the order worth running first.
"""

from pushsort_jax import episode, mcts
from pushsort_jax.experiment import Experiment, Method, Task
from pushsort_jax.scene import SceneDistribution


def _ours(num_leaves: int, lam: float) -> Method:
    return Method(f"K={num_leaves}, lambda={lam:g}", episode.PlannerConfig(
        planner=mcts.MCTSConfig(max_iterations=500, num_leaves=num_leaves), lam=lam, use_trap_test=False,
        max_steps=300))


EXPERIMENT = Experiment(
    name="study_search",
    description="Ours with the trap test off (nu applied afterwards), lambda in {30, 100, 400} m^-2 at K 8 and "
                "K in {1, 8, 32, 128} at lambda 100; 20 cubes, 2 classes, n_max 500, d_max 3, step cap 300",
    tasks=(Task("20 objs, 2 classes", SceneDistribution(num_objects=20, num_classes=2)),),
    methods=(_ours(8, 100.0), _ours(32, 100.0), _ours(128, 100.0), _ours(8, 30.0), _ours(8, 400.0),
             _ours(1, 100.0)),
    batch_size=16,
)
