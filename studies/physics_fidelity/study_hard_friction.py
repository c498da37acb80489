"""The physics-fidelity study's second screen: the suspects of studies/physics_fidelity/study_fidelity.py again, on top of hard
ground friction (`world.PhysicsConfig.ground_friction_hard`, the first screen's gain: Table I's
20 x 2 at nu = 0.05 from 65 % to 84 % on seeds 0-31, studies/physics_fidelity/eval_study_friction/).

Algorithm 1 as written (trap test on, nu = 0.05), Table I's "Ours" (n_max 500, K 8, d_max 3),
20 cubes of 2 classes, one setting changed per row besides the hard friction; the same seeds
for every row (the scene rows draw other scenes for them). The base row is study_friction's
"hard ground friction" (the same planner, scenes and physics).
"""

from pushsort_jax.configs._common import algorithm1_screen
from pushsort_jax.experiment import Task
from pushsort_jax.scene import SceneDistribution
from pushsort_jax.world import PhysicsConfig


def _task(name, physics=None, **scene):
    physics = dict(ground_friction_hard=True, **(physics or {}))
    return Task(f"20 x 2 hard, {name}", SceneDistribution(num_objects=20, num_classes=2, **scene),
                physics=PhysicsConfig(**physics))


EXPERIMENT = algorithm1_screen(
    "study_hard_friction",
    "Algorithm 1 as written (trap test on, nu 0.05): Table I's Ours, n_max 500, K 8, d_max 3, 20 cubes x 2 "
    "classes, hard ground friction, one more setting changed per row",
    (
        _task("hinge armature 1x", dict(hinge_armature_ratio=1.0)),
        _task("contact friction 0.8", dict(contact_friction=0.8)),
        _task("contact friction 0.2", dict(contact_friction=0.2)),
        _task("packing 0.30", packing=0.30),
        _task("packing 0.60", packing=0.60),
    ),
)
