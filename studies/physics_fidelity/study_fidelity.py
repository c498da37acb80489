"""The physics-fidelity study's first screen: which part of our transition model or scenes keeps Algorithm 1 as written
(IsTrapped's improvement test on, nu = 0.05) from the paper's success on Table I's 20 cubes of
2 classes.

One task per suspect, every one changing a single setting of the default (Table I's scenes and
`world.PhysicsConfig()`); the method is Table I's "Ours" (n_max 500, K 8, d_max 3) with the trap
test ON, so success and steps are Algorithm 1's own. The same seeds for every task: the physics
rows share their scenes with the default, the pusher row its objects (the pusher's start is
drawn for its size), the packing row only its seeds. Tune on seeds 0-99 (the study's tuning seeds); the default
row at the same batch shape is Table I's "Ours" cut at nu = 0.05 (`evaluate.with_trap_test`,
exact), so `eval_table1_cpu/` already holds it for seeds 0-98.
"""

from pushsort_jax.configs._common import algorithm1_screen
from pushsort_jax.experiment import Task
from pushsort_jax.scene import SceneDistribution
from pushsort_jax.world import PhysicsConfig

_SCENE = dict(num_objects=20, num_classes=2)


def _task(name, physics=None, **scene):
    return Task(f"20 x 2, {name}", SceneDistribution(**_SCENE, **scene), physics=physics)


TASKS = (
    _task("default"),
    _task("hinge armature 1x", PhysicsConfig(hinge_armature_ratio=1.0)),
    _task("contact friction 0.2", PhysicsConfig(contact_friction=0.2)),
    _task("contact friction 0.8", PhysicsConfig(contact_friction=0.8)),
    _task("ground friction 25", PhysicsConfig(ground_friction=25.0)),
    _task("pusher 2 x 10 cm", pusher_half_extents=(0.01, 0.05)),
    _task("pusher 2 x 2.5 cm", pusher_half_extents=(0.01, 0.0125)),
    _task("packing 0.30", packing=0.30),
    _task("packing 0.60", packing=0.60),
)

EXPERIMENT = algorithm1_screen(
    "study_fidelity",
    "Algorithm 1 as written (trap test on, nu 0.05): Table I's Ours, n_max 500, K 8, d_max 3, on "
    "20 cubes x 2 classes with one physics or scene setting changed per row",
    TASKS,
)
