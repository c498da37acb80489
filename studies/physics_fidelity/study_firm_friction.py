"""The physics-fidelity study's last screen: the candidate defaults, with a ground friction the engines agree on.

Hard ground friction (`world.PhysicsConfig.ground_friction_hard`, the first screen's gain) gives
the friction rows the contacts' impedance: solimp 0.99-0.999, which stops the creep, and a time
constant of 2 timesteps (0.01 s), MuJoCo's stability limit, which makes dense pushes bifurcate:
on one push of the engine tests' dense scenes MuJoCo C ends 12.8 mm from MJX and Warp (which
agree within 1.7 mm), so the agreement tests fail with it as the default. With the time
constant at 4 timesteps (0.02 s, MuJoCo's default; `ground_friction_timeconst=4`) a cube under
half its friction force creeps 1.0 mm in 0.2 s (soft: 10.3 mm) and the engines agree within
0.4 mm: "firm" friction here.

Rows: firm friction with the pusher free to move 5 cm past the workspace's edges
(`scene.SceneDistribution.pusher_margin`, study_wall_reach), and firm friction alone. Algorithm 1
as written (trap test on, nu = 0.05), Table I's "Ours" (n_max 500, K 8, d_max 3), 20 cubes of 2
classes, the same scenes and seeds as study_friction.
"""

from pushsort_jax.configs._common import algorithm1_screen
from pushsort_jax.experiment import Task
from pushsort_jax.scene import SceneDistribution
from pushsort_jax.world import PhysicsConfig

_FIRM = PhysicsConfig(ground_friction_hard=True, ground_friction_timeconst=4.0)

EXPERIMENT = algorithm1_screen(
    "study_firm_friction",
    "Algorithm 1 as written (trap test on, nu 0.05): Table I's Ours, n_max 500, K 8, d_max 3, 20 cubes x 2 "
    "classes, firm ground friction (hard, time constant 4 timesteps), with and without a 5 cm pusher margin",
    (
        Task("20 x 2 firm, pusher margin 5 cm", SceneDistribution(num_objects=20, num_classes=2, pusher_margin=0.05),
             physics=_FIRM),
        Task("20 x 2 firm", SceneDistribution(num_objects=20, num_classes=2), physics=_FIRM),
    ),
)
