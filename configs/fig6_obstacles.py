"""Figs. 5-6: 20 cubes, 2 classes, 1-3 immovable obstacles, three (n_min, n_max, d_max)
settings, each with the random rollout policy and with the learned one (Sec. VI-C).

The learned rows use the shipped policy, ``policy="learned"`` (pushsort_jax/policies/); its
file's bytes are part of the config hash, so results of another policy never mix with these.
The paper gives these results only as a plot, so there are no paper numbers to print; it
gives the planning time per action at 500-1500-3: 3.09 s random, 4.37 s learned (Sec. VI-E).
Reported on seeds from 100; on one GPU, searching in MuJoCo Warp and executing each push in
MuJoCo C (``warp+mujoco``: with Warp alone, 4 of the first 6 trials ended in Warp's invalid
states, results/eval_fig6_obstacles/). ``--mix-tasks`` runs a method's three obstacle counts in
one batch of 300 lanes (a scene's spare obstacle slots parked far away, `world.shared_layout`):
6 programs to compile instead of 18, and a batch that fills the GPU:

    pip install -e ".[cuda]"
    pushsort eval fig6_obstacles --engine warp+mujoco --seed-offset 100 --trials 100 --mix-tasks \\
        --batch-size 300 --time-budget 3600 --out results/eval_fig6_obstacles_pair
"""

from pushsort_jax import episode, mcts
from pushsort_jax.experiment import Experiment, Method, Task
from pushsort_jax.scene import SceneDistribution

SETTINGS = ((500, 1500, 6), (500, 1500, 3), (500, 500, 6))
POLICIES = (("random", None), ("learned", "learned"))


def _planner(n_min, n_max, d_max):
    # Sec. VI-C: the iteration count adapts between n_min and n_max, d_max is the rollout
    # depth. Algorithm 1 as written: IsTrapped's improvement test (nu 0.05) ends a trapped
    # trial inside the loop, rather than after it has run to the 1,000-step cap, which on a
    # GPU would hold its lane (and the batch) for hundreds of actions.
    return episode.PlannerConfig(
        planner=mcts.MCTSConfig(min_iterations=n_min, max_iterations=n_max, rollout_depth=d_max, num_leaves=8),
        max_steps=1000, use_trap_test=True)


EXPERIMENT = Experiment(
    name="fig6_obstacles",
    description="Fig. 6: 20 cubes, 2 classes, 1-3 obstacles; (n_min, n_max, d_max) in (500,1500,6), (500,1500,3), "
                "(500,500,6); the random rollout policy against the shipped learned one",
    tasks=tuple(Task(f"20 objs, {k} obstacles", SceneDistribution(num_objects=20, num_classes=2, num_obstacles=k))
                for k in (1, 2, 3)),
    methods=tuple(Method(f"{name} {a}-{b}-{d}", _planner(a, b, d), policy=policy)
                  for a, b, d in SETTINGS for name, policy in POLICIES),
)
