"""Walls study: a pusher that may reach past the workspace's edges.

The trapped trials' pictures (studies/walls/README.md) show cubes pushed against a
workspace edge early, while the classes are still mixed, and a cluster of the other class formed
around them there. A pusher confined to the workspace, like the objects, can never get between
such a cube and the edge: the cube lies closer to the edge than the pusher (2 cm) is thick, so
no push moves it inwards, and IsTrapped fires. The workspace is where the objects must stay (the
paper's real-robot failures are cubes pushed out of it); there is no wall, and the paper does not
confine the pusher to it. `scene.SceneDistribution.pusher_margin` lets the pusher move up to that
far beyond the edges (the objects still may not).

Algorithm 1 as written (trap test on, nu = 0.05), Table I's "Ours" (n_max 500, K 8, d_max 3), 20
cubes of 2 classes, the same scenes and seeds as study_friction (the margin changes no scene).
"""

from pushsort_jax.configs._common import algorithm1_screen
from pushsort_jax.experiment import Task
from pushsort_jax.scene import SceneDistribution
from pushsort_jax.world import PhysicsConfig

EXPERIMENT = algorithm1_screen(
    "study_wall_reach",
    "Algorithm 1 as written (trap test on, nu 0.05): Table I's Ours, n_max 500, K 8, d_max 3, 20 cubes x 2 "
    "classes, the pusher free to move 5 cm past the workspace's edges",
    (
        Task("20 x 2 hard, pusher margin 5 cm", SceneDistribution(num_objects=20, num_classes=2, pusher_margin=0.05),
             physics=PhysicsConfig(ground_friction_hard=True)),
        Task("20 x 2 default, pusher margin 5 cm", SceneDistribution(num_objects=20, num_classes=2, pusher_margin=0.05)),
    ),
)
