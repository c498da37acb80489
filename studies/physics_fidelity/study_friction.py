"""The ground-friction screen: Algorithm 1 as written (IsTrapped's improvement test on,
nu = 0.05) on Table I's 20 cubes of 2 classes, with the ground's friction modelled as Coulomb
friction should behave.

Our default ground friction (`world.PhysicsConfig`) has two defects a planar pusher feels:

* it is soft: MuJoCo's default impedance for friction rows lets a loaded object creep (a cube
  under half its friction force slides 10 mm in 0.2 s), so clusters flow apart under the forces
  a push sends through them, where Coulomb friction holds them (``ground_friction_hard``);
* it is a square: the slide-x and slide-y joints bound their force components separately, so
  the friction force is up to 1.41x larger along a diagonal and a push at 22.5 degrees slides an
  object along the x axis (``ground_friction_directions=4`` adds two diagonal friction tendons:
  an octagon within 4 % of the disc, like a planar simulator's friction joint).

One task per model, the same scenes and seeds (Table I's); the method is Table I's "Ours"
(n_max 500, K 8, d_max 3) with the trap test ON. At batch 16 the default row is Table I's
"Ours" cut at nu = 0.05, exactly (`evaluate.with_trap_test`), which `eval_table1_cpu/` holds.
"""

from pushsort_jax.configs._common import algorithm1_screen
from pushsort_jax.experiment import Task
from pushsort_jax.scene import SceneDistribution
from pushsort_jax.world import PhysicsConfig

_SCENE = SceneDistribution(num_objects=20, num_classes=2)

EXPERIMENT = algorithm1_screen(
    "study_friction",
    "Algorithm 1 as written (trap test on, nu 0.05): Table I's Ours, n_max 500, K 8, d_max 3, on 20 cubes "
    "x 2 classes, the ground friction soft or hard, square or isotropic",
    (
        Task("20 x 2, default (soft, square)", _SCENE),
        Task("20 x 2, hard ground friction", _SCENE, physics=PhysicsConfig(ground_friction_hard=True)),
        Task("20 x 2, hard isotropic ground friction", _SCENE,
             physics=PhysicsConfig(ground_friction_hard=True, ground_friction_directions=4)),
        Task("20 x 2, isotropic ground friction", _SCENE, physics=PhysicsConfig(ground_friction_directions=4)),
    ),
)
