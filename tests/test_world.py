"""The MJX push transition against MuJoCo's C engine, and the contract of `push`.

Every jitted function here is compiled once for the module's layout (8 cubes, 1 obstacle);
MJX's pushes are conftest's `mjx_results` on the `cases` batch, compiled once per session
(test_engines checks the same batch).
"""

import functools
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import pushsort_jax as P
from pushsort_jax import scene as S
from pushsort_jax import world as W
from pushsort_jax.engines import common, mujoco_c

from conftest import NUM_OBJECTS

# Tolerance of MJX against MuJoCo C after one push, in metres. Both engines run the same MJCF
# with the same substeps; they differ in contact generation details (MJX box-box emits up to
# 4 points per pair, C up to 8) and in float32 vs float64. 2 mm is under a tenth of a cube and
# under the 5 cm action resolution by a factor 25, so it cannot change which action a planner
# prefers in a meaningful way.
FIDELITY_TOL = 0.002


def _c_push(world, spec, state, action, arrays=None):
    arrays = arrays if arrays is not None else P.scene_arrays(spec)
    m = mujoco_c.mj_model_for(world, arrays)
    d = mujoco.MjData(m)
    start = np.asarray(state.pusher_pose, np.float64)
    end = np.asarray(W.target_pose(world, state.pusher_pose, action), np.float64)
    return mujoco_c.simulate_c(world, m, d, np.asarray(state.object_poses), start, end)


def _select(results, rows):
    return jax.tree.map(lambda x: x[np.asarray(rows)], results)


@pytest.fixture(scope="module")
def aimed_results(scenes, cases, mjx_results):
    """MJX's action 0 on each of ``scenes`` (the "aimed" cases)."""
    aimed = cases.where("aimed")
    assert len(aimed) == len(scenes)
    return _select(mjx_results, aimed)


def test_mjx_push_agrees_with_mujoco_c(scenes, world, aimed_results):
    new, info = aimed_results
    errors = []
    for i, spec in enumerate(scenes):
        poses_c, touched_c, pen_c, _ = _c_push(world, spec, P.initial_state(spec), 0)
        err = np.abs(np.asarray(new.object_poses[i])[:, :2] - poses_c[1:, :2]).max()
        errors.append(err)
        assert bool(info.contact[i]) and touched_c
        assert bool(info.valid[i])
    assert max(errors) < FIDELITY_TOL, errors


def test_pushing_is_rigid_and_penetration_stays_within_1mm(scenes, aimed_results):
    new, info = aimed_results
    for i, spec in enumerate(scenes):
        before, after = spec.object_poses, np.asarray(new.object_poses[i])
        moved = np.linalg.norm(after[:, :2] - before[:, :2], axis=1)
        target = int(np.argmin(before[:, 0]))
        # The aimed object starts 1 cm in front of the pusher: a rigid 5 cm push carries it
        # about 4 cm (rotation and deflection by neighbours take a little).
        assert moved[target] > 0.03, moved
        # The pusher itself ends where it was commanded to go.
        np.testing.assert_allclose(np.asarray(new.pusher_pose[i])[:2], np.array(spec.pusher.pose[:2]) + [0.05, 0.0], atol=5e-4)
        assert float(info.penetration[i]) < 0.001


def test_the_pusher_sinks_less_than_1mm_into_a_pushed_cube(world):
    spec = S.SceneSpec(
        objects=(S.ObjectSpec("cube", 0, (-0.1, 0.0, 0.0)),)
        + tuple(S.ObjectSpec("cube", i % 2, (0.04 * i - 0.1, 0.15 if i % 2 else -0.15, 0.0)) for i in range(1, NUM_OBJECTS)),
        pusher=S.PusherSpec((-0.1 - 0.0125 - 0.01 - 0.005, 0.0, 0.0)),
        num_classes=2,
        obstacles=(S.ObstacleSpec((0.2, -0.2), (0.01, 0.01)),),
    )
    # Watch every substep in the C engine on the same MJCF: the deepest contact of the push.
    arrays = P.scene_arrays(spec)
    m = mujoco_c.mj_model_for(world, arrays)
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(common.state_to_qpos(P.initial_state(spec)))
    start = np.array(spec.pusher.pose)
    d.mocap_pos[0] = (*start[:2], 0)
    deepest = 0.0
    for f in common.substep_fractions(world.physics):
        d.mocap_pos[0, 0] = start[0] + 0.05 * float(f)
        mujoco.mj_step(m, d)
        if d.ncon:
            deepest = max(deepest, -d.contact.dist[: d.ncon].min())
    cube_x = d.qpos[3]
    final = -d.contact.dist[: d.ncon].min() if d.ncon else 0.0
    assert final < 0.001
    # While moving, the pusher closes v*dt = 1.5 * 5 cm / push_steps per substep at peak speed
    # before a new contact can push back: the transient penetration is bounded by that.
    assert deepest < 1.5 * 0.05 / world.physics.push_steps
    # The cube started 5 mm ahead of the pusher's face: a rigid push carries it the remaining
    # 4.5 cm. The pusher overshoots by under 2 mm while it decelerates (the feedforward of
    # `common.substep_fractions`), and the cube keeps that.
    assert abs((cube_x - (-0.1)) - 0.045) < 0.002
    assert abs(d.qpos[0] - (start[0] + 0.05)) < 5e-4
    # Quasistatic: with the pusher held still, the objects stay where the push left them.
    rest = d.qpos[3:].copy()
    for _ in range(20):
        mujoco.mj_step(m, d)
    assert np.abs(d.qpos[3:] - rest).max() < 3e-4, "objects must come to rest when the pusher stops"


def test_actions_are_robot_centric(world):
    pose = jnp.array([0.0, 0.0, math.pi / 2])
    np.testing.assert_allclose(W.target_pose(world, pose, 0), [0.0, 0.05, math.pi / 2], atol=1e-6)
    np.testing.assert_allclose(W.target_pose(world, pose, 2), [-0.05, 0.0, math.pi / 2], atol=1e-6)
    diag = 0.05 / math.sqrt(2)
    np.testing.assert_allclose(W.target_pose(world, pose, 1), [-diag, diag, math.pi / 2], atol=1e-6)
    np.testing.assert_allclose(W.target_pose(world, pose, 8), [0.0, 0.0, 3 * math.pi / 4], atol=1e-6)
    np.testing.assert_allclose(W.target_pose(world, pose, 9), [0.0, 0.0, math.pi / 4], atol=1e-6)
    assert W.action_table().shape == (P.NUM_ACTIONS, 3)


def test_invalid_pushes_are_reported_and_not_simulated(world, cases, mjx_results):
    # 1: pusher near the right wall facing it; 2: pusher facing the obstacle 3 cm away;
    # 3: an object at the edge pushed out of bounds; 4: scenes[0]'s aimed push (conftest's `cases`).
    rows = [*cases.where("wall"), *cases.where("obstacle"), *cases.where("edge"), cases.where("aimed")[0]]
    assert cases.actions[rows].tolist() == [0, 0, 0, 0]
    new, info = _select(mjx_results, rows)
    assert bool(info.path_blocked[0]) and not bool(info.valid[0])
    assert bool(info.path_blocked[1]) and not bool(info.valid[1])
    # Blocked pushes come back unchanged.
    for i in (0, 1):
        np.testing.assert_array_equal(np.asarray(new.object_poses[i]), np.asarray(cases.states[rows[i]].object_poses))
        np.testing.assert_array_equal(np.asarray(new.pusher_pose[i]), np.asarray(cases.states[rows[i]].pusher_pose))
    # The pusher could move, but it shoved an object out of the workspace.
    assert not bool(info.path_blocked[2]) and not bool(info.valid[2])
    assert bool(info.contact[2])
    assert not bool(jnp.any(info.diverged))
    mask = jax.jit(functools.partial(P.action_mask, world))(cases.arrays[rows[0]], cases.states[rows[0]])
    assert not bool(mask[0]) and bool(mask[4]), "straight ahead is blocked by the wall, straight back is free"


def test_no_divergence_over_random_dense_pushes():
    """Random actions on dense 20-cube scenes, C engine on the same MJCF (cheap to run)."""
    rng = np.random.default_rng(0)
    dist = S.SceneDistribution(num_objects=20, num_classes=2, num_obstacles=1)
    specs = [S.sample_scene(dist, seed=s) for s in range(3)]
    world = P.make_world(specs[0])
    # Jitted once (the action traced): eager dispatch ran every operation on its own, 90 times.
    path_blocked = jax.jit(functools.partial(W.path_blocked, world))
    target_pose = jax.jit(functools.partial(W.target_pose, world))
    worst, simulated, touching = 0.0, 0, 0
    for spec in specs:
        arrays = P.scene_arrays(spec)
        m = mujoco_c.mj_model_for(world, arrays)
        d = mujoco.MjData(m)
        poses = spec.object_poses.astype(np.float64)
        pusher = np.asarray(spec.pusher.pose, np.float64)
        # Walk towards the clump, then push around at random.
        for k in range(30):
            to_center = math.atan2(-pusher[1], -pusher[0])
            if k < 6:
                pusher[2] = to_center
            action = 0 if k < 6 else int(rng.integers(0, P.NUM_ACTIONS))
            if bool(path_blocked(arrays, jnp.asarray(pusher, jnp.float32), action)):
                continue
            end = np.asarray(target_pose(jnp.asarray(pusher, jnp.float32), action), np.float64)
            out, _, pen, speed = mujoco_c.simulate_c(world, m, d, poses, pusher, end)
            assert np.all(np.isfinite(out)) and speed < world.physics.divergence_speed
            worst = max(worst, pen)
            simulated += 1
            touching += bool(np.any(np.abs(out[1:, :2] - poses[:, :2]) > 1e-4))
            pusher, poses = out[0], out[1:]
    # The walk pushed the clumps (not only free space, not only blocked pushes), and nothing diverged.
    assert simulated >= 45 and touching >= 15, (simulated, touching)
    assert worst < world.physics.penetration_tolerance


def test_physics_config_rejects_bad_values():
    with pytest.raises(ValueError, match="^push_steps"):
        P.PhysicsConfig(push_steps=0)
    with pytest.raises(ValueError, match="^contact_timeconst"):
        P.PhysicsConfig(contact_timeconst=1.0)
    with pytest.raises(ValueError, match="^condim"):
        P.PhysicsConfig(condim=4)
