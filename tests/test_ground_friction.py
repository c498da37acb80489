"""The ground's friction on an object (`world.PhysicsConfig`: ``ground_friction``,
``ground_friction_directions``, ``ground_friction_hard``), measured on the compiled MuJoCo model.

Oracle: Coulomb friction. A cube of mass m on the ground stays put under a steady horizontal
force below ``m * ground_friction`` and slides above it, the same in every direction, and it
slides along the force. The tests apply such a force to one cube (nothing else touching it)
for 0.2 s and read how far it went.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from pushsort_jax import scene as scene_lib
from pushsort_jax import world as world_lib

SPEC = scene_lib.SceneSpec(
    objects=(scene_lib.ObjectSpec("cube", 0, (0.15, -0.15, 0.0)), scene_lib.ObjectSpec("cube", 1, (0.2, 0.2, 0.0))),
    pusher=scene_lib.PusherSpec((-0.1, -0.1, 0.0)), num_classes=2)
LIMIT = world_lib.PhysicsConfig().object_mass * world_lib.PhysicsConfig().ground_friction  # 10 N for a cube


def slide(physics: world_lib.PhysicsConfig, force: float, angle_deg: float, seconds: float = 0.2):
    """(distance in m, direction in degrees) the first cube moves under a steady force."""
    model = world_lib.make_world(SPEC, physics).mj_model
    data = mujoco.MjData(model)
    # The pusher's joints are the first three dofs, then three per object (x, y, yaw).
    data.qpos[3:9] = (0.15, -0.15, 0.0, 0.2, 0.2, 0.0)
    angle = math.radians(angle_deg)
    for _ in range(round(seconds / model.opt.timestep)):
        data.qfrc_applied[:] = 0.0
        data.qfrc_applied[3:5] = force * math.cos(angle), force * math.sin(angle)
        mujoco.mj_step(model, data)
    dx, dy = data.qpos[3] - 0.15, data.qpos[4] + 0.15
    return math.hypot(dx, dy), math.degrees(math.atan2(dy, dx))


HARD_ISOTROPIC = world_lib.PhysicsConfig(ground_friction_hard=True, ground_friction_directions=4)


@pytest.mark.parametrize("angle", [0.0, 22.5, 45.0, 67.5])
def test_hard_isotropic_friction_holds_below_the_limit_and_slides_along_the_force_above_it(angle):
    held, _ = slide(HARD_ISOTROPIC, 0.9 * LIMIT, angle)
    assert held < 1e-3, "a cube under 90 % of its friction force stays within 1 mm"
    moved, direction = slide(HARD_ISOTROPIC, 1.1 * LIMIT, angle)
    assert moved > 0.02, "above the limit it slides"
    assert abs(direction - angle) < 2.0, "along the force"


def test_the_default_square_friction_is_anisotropic_and_soft():
    physics = world_lib.PhysicsConfig()
    # The square: 1.2x the limit along a diagonal does not move it far, and 1.1x the limit at
    # 22.5 degrees slides it towards the x axis.
    diagonal, _ = slide(physics, 1.2 * LIMIT, 45.0)
    assert diagonal < 0.03
    moved, direction = slide(physics, 1.15 * LIMIT, 22.5)
    assert moved > 0.02 and direction < 15.0
    # Soft: half the limit creeps about 10 mm in 0.2 s; hard friction holds it to under 1 mm.
    soft, _ = slide(physics, 0.5 * LIMIT, 0.0)
    hard, _ = slide(world_lib.PhysicsConfig(ground_friction_hard=True), 0.5 * LIMIT, 0.0)
    assert soft > 5e-3 and hard < 1e-3


def test_the_octagon_is_two_diagonal_tendons_per_object_and_off_by_default():
    assert world_lib.make_world(SPEC).mj_model.ntendon == 0
    model = world_lib.make_world(SPEC, HARD_ISOTROPIC).mj_model
    assert model.ntendon == 2 * SPEC.num_objects
    np.testing.assert_allclose(model.tendon_frictionloss, LIMIT * math.pi / 8, rtol=1e-6)
    for bad in (3, True, 0):
        with pytest.raises(ValueError, match="ground_friction_directions"):
            world_lib.PhysicsConfig(ground_friction_directions=bad)
    with pytest.raises(ValueError, match="ground_friction_hard"):
        world_lib.PhysicsConfig(ground_friction_hard=1)


def test_a_trials_friction_scale_scales_the_tendons_too():
    from pushsort_jax.engines import mujoco_c

    world = world_lib.make_world(SPEC, HARD_ISOTROPIC)
    arrays = world_lib.scene_arrays(SPEC, friction_scale=[2.0, 0.5])
    model = mujoco_c.trial_model(world, arrays)
    np.testing.assert_allclose(model.tendon_frictionloss, LIMIT * math.pi / 8 * np.array([2.0, 2.0, 0.5, 0.5]), rtol=1e-6)
    np.testing.assert_allclose(model.dof_frictionloss[3:5], LIMIT * math.pi / 8 * 2.0, rtol=1e-6)


def test_firm_friction_holds_within_a_millimetre_with_mujocos_default_time_constant():
    firm = world_lib.PhysicsConfig(ground_friction_hard=True, ground_friction_timeconst=4.0)
    model = world_lib.make_world(SPEC, firm).mj_model
    # The friction rows (the objects' dofs) get 4 timesteps, the contacts keep 2.
    np.testing.assert_allclose(model.dof_solref[3:, 0], 4 * firm.timestep)
    np.testing.assert_allclose(model.geom_solref[:, 0], firm.contact_timeconst * firm.timestep)
    crept, _ = slide(firm, 0.5 * LIMIT, 0.0)
    stiff, _ = slide(world_lib.PhysicsConfig(ground_friction_hard=True), 0.5 * LIMIT, 0.0)
    soft, _ = slide(world_lib.PhysicsConfig(), 0.5 * LIMIT, 0.0)
    # The creep is the impedance's (solimp): 1.0 mm against 0.5 mm at 2 timesteps and 10 mm soft.
    assert stiff < crept < 1.5e-3 < 5e-3 < soft
    moved, direction = slide(firm, 1.1 * LIMIT, 0.0)
    assert moved > 0.02 and abs(direction) < 2.0


@pytest.mark.parametrize("fields, message", [
    (dict(ground_friction_timeconst=4.0), "only applies with ground_friction_hard"),
    (dict(ground_friction_hard=True, ground_friction_timeconst=1.5), "at least 2 timesteps"),
    (dict(ground_friction_hard=True, ground_friction_timeconst=math.nan), "at least 2 timesteps"),
    (dict(ground_friction_hard=True, ground_friction_timeconst=True), "at least 2 timesteps"),
])
def test_a_bad_friction_time_constant_is_refused_by_name(fields, message):
    with pytest.raises(ValueError, match=f"ground_friction_timeconst: .*{message}"):
        world_lib.PhysicsConfig(**fields)
