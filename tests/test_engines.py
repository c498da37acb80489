"""The physics engines of `push`: one contract for all, and the C engine against its oracles.

Every engine that can run here runs the same assertions (`TESTED` is parametrised: Warp too
where it is installed, on Warp's CPU backend if there is no GPU); the MuJoCo C engine is also
checked push by push against `mujoco_c.simulate_c`, for its one host call per batch and for
thread-count independence. The oracle runs on the engine's own trial models
(`mujoco_c.trial_model`: the world's model plus sensors and the obstacle fixes), which have the
world model's dynamics wherever obstacles are not involved (tested). Layout: 8 cubes,
1 obstacle; each jitted function compiles once (MJX's once per session: conftest's
`mjx_results`, shared with test_world).
"""

import dataclasses
import functools
import inspect
import math
import re

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import pushsort_jax as P
from pushsort_jax.pytree import stack
from pushsort_jax import scene as S
from pushsort_jax import world as W
from pushsort_jax import demo, engines, episode as E
from pushsort_jax.engines import ENGINES, common, mjx, mujoco_c, resolve_engine

from conftest import BACK, NUM_OBJECTS
from test_world import FIDELITY_TOL  # MJX against MuJoCo C after one push, in metres

TESTED = sorted(name for name in ENGINES if engines.availability(name) is None)


@pytest.fixture(scope="module")
def results(world, cases, mjx_results):
    """Each engine's ``(new_state, info)`` on the whole case batch (conftest's `cases`), computed
    once; MJX's comes from the session (`mjx_results`), which test_world shares."""
    out = {}
    for name in TESTED:
        if name == "mjx":
            out[name] = mjx_results
        else:
            out[name] = jax.jit(jax.vmap(functools.partial(ENGINES[name], world)))(*cases.batch())
    return out


def _c_oracle(world, arrays, states, actions, model_fn=mujoco_c.trial_model):
    """`mujoco_c.simulate_c` push by push, from lists of per-push arrays, states and actions.

    Returns poses ``[B, 1 + N, 3]``, touched ``[B]``, penetration ``[B]``, speed ``[B]``.
    """
    out = []
    for arr, state, action in zip(arrays, states, actions):
        model = model_fn(world, arr)
        end = np.asarray(W.target_pose(world, state.pusher_pose, int(action)), np.float64)
        out.append(mujoco_c.simulate_c(world, model, mujoco.MjData(model), np.asarray(state.object_poses),
                                np.asarray(state.pusher_pose, np.float64), end))
    return [np.array(x) for x in zip(*out)]


def _spec_oracle(world, specs, actions, model_fn=mujoco_c.trial_model):
    """`_c_oracle` of scenes' initial states."""
    return _c_oracle(world, [P.scene_arrays(s) for s in specs], [P.initial_state(s) for s in specs], actions, model_fn)


@pytest.mark.parametrize("engine", TESTED)
def test_push_contract(engine, cases, results):
    new, info = results[engine]
    b = len(cases.kinds)
    assert new.object_poses.shape == (b, NUM_OBJECTS, 3) and new.object_poses.dtype == jnp.float32
    assert new.pusher_pose.shape == (b, 3) and new.pusher_pose.dtype == jnp.float32
    for field in ("contact", "valid", "path_blocked", "diverged"):
        assert getattr(info, field).shape == (b,) and getattr(info, field).dtype == jnp.bool_, field
    assert info.penetration.shape == (b,) and info.penetration.dtype == jnp.float32
    assert not bool(jnp.any(info.diverged))
    for i, kind in enumerate(cases.kinds):
        before = cases.states[i]
        blocked, valid, contact = bool(info.path_blocked[i]), bool(info.valid[i]), bool(info.contact[i])
        if kind in ("wall", "obstacle"):
            assert blocked and not valid and not contact, kind
            # Blocked pushes come back unchanged.
            np.testing.assert_array_equal(np.asarray(new.object_poses[i]), np.asarray(before.object_poses))
            np.testing.assert_array_equal(np.asarray(new.pusher_pose[i]), np.asarray(before.pusher_pose))
        elif kind == "edge":
            assert not blocked and not valid and contact, "an object shoved out of bounds is invalid"
        elif kind == "aimed":
            # Box2D's position correction (3 iterations a step) leaves up to ~2 mm after a dense
            # push; MuJoCo's contacts end within 1 mm. Both are within the validity tolerance.
            deepest = 0.002 if engine == "box2d" else 0.001
            assert contact and valid and float(info.penetration[i]) < deepest
            np.testing.assert_allclose(np.asarray(new.pusher_pose[i])[:2], np.asarray(before.pusher_pose)[:2] + [0.05, 0.0], atol=5e-4)
        elif kind == "back":
            assert not contact and valid
            np.testing.assert_allclose(np.asarray(new.object_poses[i]), np.asarray(before.object_poses), atol=1e-6)
        elif kind == "others":
            assert not contact and not blocked


@pytest.mark.parametrize("engine", TESTED)
def test_a_parked_obstacle_slot_changes_no_push(engine, world, cases, results):
    """The case batch in a world of 2 obstacle slots, the second parked (`world.shared_layout`, as a
    mixed batch of 1- and 2-obstacle tasks runs it): the pushes of the scene's own world, bit for bit in
    MuJoCo C, Box2D and Warp. MJX's dense solver gets contact rows for the parked geom too: within its
    fidelity tolerance."""
    wide = W.cached_world(dataclasses.replace(world.layout, num_obstacles=2))
    _, states, actions = cases.batch()
    parked = stack([W.park_obstacles(a, 2) for a in cases.arrays])
    new, info = jax.jit(jax.vmap(functools.partial(ENGINES[engine], wide)))(parked, states, actions)
    own_new, own_info = results[engine]
    assert np.asarray(info.contact).sum() >= 4 and np.asarray(info.path_blocked)[cases.where("obstacle")].all()
    if engine == "mjx":
        for field in ("contact", "valid", "path_blocked"):
            np.testing.assert_array_equal(np.asarray(getattr(info, field)), np.asarray(getattr(own_info, field)))
        np.testing.assert_allclose(np.asarray(new.object_poses)[..., :2], np.asarray(own_new.object_poses)[..., :2],
                                   rtol=0, atol=FIDELITY_TOL)
        return
    for a, b in zip(jax.tree.leaves((new, info)), jax.tree.leaves((own_new, own_info))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_engines_agree_within_the_fidelity_tolerance(world, cases, results):
    (mjx_new, mjx_info), (c_new, c_info) = results["mjx"], results["mujoco"]
    for field in ("contact", "valid", "path_blocked"):
        np.testing.assert_array_equal(np.asarray(getattr(mjx_info, field)), np.asarray(getattr(c_info, field)), err_msg=field)
    # Compare the pushes whose result is kept (valid), on positions as the MJX fidelity test does.
    keep = np.asarray(c_info.valid)
    assert keep.sum() >= 10
    err = np.abs(np.asarray(mjx_new.object_poses) - np.asarray(c_new.object_poses))[keep][..., :2].max()
    assert err < FIDELITY_TOL, err


def test_c_contact_flag_is_the_oracle_s(world, cases, results):
    """Touched or not, with and without contacts between objects: as in `mujoco_c.simulate_c`."""
    _, info = results["mujoco"]
    _, touched, _, _ = _c_oracle(world, cases.arrays, cases.states, cases.actions)
    unblocked = ~np.asarray(info.path_blocked)
    np.testing.assert_array_equal(np.asarray(info.contact)[unblocked], touched[unblocked])
    assert touched[unblocked].any() and not touched[unblocked].all()
    # The "others" cases are meaningful: two objects are in contact when the push starts.
    for i in (i for i, kind in enumerate(cases.kinds) if kind == "others"):
        model = mujoco_c.trial_model(world, cases.arrays[i])
        data = mujoco.MjData(model)
        data.qpos[:] = np.asarray(common.state_to_qpos(cases.states[i]))
        mujoco.mj_forward(model, data)
        dists = [data.contact.dist[j] for j in range(data.ncon) if world.pusher_geom not in data.contact.geom[j]]
        assert dists and min(dists) < 0


def test_c_engine_under_vmap_of_vmap_is_simulate_c_with_one_host_call(world, scenes, cases):
    # Trials x K leaves as the search has them: per-trial arrays [T], (state, action) [T, K].
    # Trial 0 is scenes[0] with the wall / obstacle / edge variants among its leaves (blocked
    # pushes included); trials 1 and 2 have their own obstacle, trial 2 its own friction.
    rng = np.random.default_rng(1)
    trial_arrays = [P.scene_arrays(scenes[0]), P.scene_arrays(scenes[1]),
                    P.scene_arrays(scenes[2], friction_scale=rng.uniform(0.5, 1.5, NUM_OBJECTS))]
    leaf_states = [[cases.states[i] for i in (0, 1, 2, 3, 7)],
                   [P.initial_state(scenes[1])] * 5, [P.initial_state(scenes[2])] * 5]
    leaf_actions = np.array([[0, 0, 0, 0, BACK], [0, BACK, 1, 8, 9], [0, BACK, 2, 6, 7]], np.int32)
    # A cache smaller than the number of trials: models are evicted between calls, not within.
    engine = mujoco_c.make_push(model_cache_size=2)
    fn = jax.jit(jax.vmap(jax.vmap(functools.partial(engine, world), in_axes=(None, 0, 0))))
    args = (stack(trial_arrays), stack([stack(row) for row in leaf_states]), jnp.asarray(leaf_actions))
    sim = engine.simulator(world)
    new, info = jax.block_until_ready(fn(*args))
    assert sim.num_calls == 1
    jax.block_until_ready(fn(*args))
    assert sim.num_calls == 2, "one host call per batched call"
    blocked = np.asarray(info.path_blocked).reshape(-1)
    assert blocked.sum() == 2
    assert sim.num_simulated == 2 * int((~blocked).sum()), "blocked pushes are not simulated"

    flat_arrays = [trial_arrays[t] for t in range(3) for _ in range(5)]
    flat_states = [s for row in leaf_states for s in row]
    poses, touched, penetration, speed = _c_oracle(world, flat_arrays, flat_states, leaf_actions.reshape(-1))
    expected = jax.jit(jax.vmap(functools.partial(common.finish_push, world)))(
        stack(flat_states), jnp.asarray(blocked), jnp.asarray(poses, jnp.float32), jnp.asarray(touched),
        jnp.asarray(penetration, jnp.float32), jnp.asarray(speed, jnp.float32))
    got = jax.tree.map(lambda x: np.asarray(x).reshape((-1,) + x.shape[2:]), (new, info))
    for g, e in zip(jax.tree.leaves(got), jax.tree.leaves(expected)):
        np.testing.assert_array_equal(g, np.asarray(e))
    # Trial 2's friction is its own: the same push with nominal friction ends elsewhere.
    nominal = _c_oracle(world, [P.scene_arrays(scenes[2])], [leaf_states[2][0]], [0])[0][0]
    assert np.abs(nominal - poses[10]).max() > 1e-4


def test_c_results_do_not_depend_on_the_thread_count(world, cases):
    outs = []
    # Two threads, in rollout calls of 4 pushes: the batch is split across threads and calls.
    for nthread, max_chunk in ((1, 1024), (2, 4)):
        engine = mujoco_c.make_push(nthread=nthread, max_chunk=max_chunk)
        outs.append(jax.jit(jax.vmap(functools.partial(engine, world)))(*cases.batch()))
        assert engine.simulator(world).nthread == nthread
    for a, b in zip(jax.tree.leaves(outs[0]), jax.tree.leaves(outs[1])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("u_share, num_obstacles", [(0.25, 0), (0.0, 2)])
def test_c_engine_is_simulate_c_on_other_layouts(u_share, num_obstacles):
    """U-shapes without obstacles, and two obstacles: the batched engine is the oracle."""
    specs = S.sample_aimed_scenes(S.SceneDistribution(num_objects=NUM_OBJECTS, u_share=u_share, num_obstacles=num_obstacles), 2)
    world = P.make_world(specs[0])
    specs, actions = specs * 2, np.array([0, 0, 2, 6], np.int32)
    arrays, states = [P.scene_arrays(s) for s in specs], [P.initial_state(s) for s in specs]
    new, info = jax.jit(jax.vmap(functools.partial(mujoco_c.push, world)))(stack(arrays), stack(states), jnp.asarray(actions))
    poses, touched, penetration, speed = _c_oracle(world, arrays, states, actions)
    assert bool(info.contact[0]) and bool(info.contact[1])
    expected = jax.jit(jax.vmap(functools.partial(common.finish_push, world)))(
        stack(states), info.path_blocked, jnp.asarray(poses, jnp.float32), jnp.asarray(touched),
        jnp.asarray(penetration, jnp.float32), jnp.asarray(speed, jnp.float32))
    for g, e in zip(jax.tree.leaves((new, info)), jax.tree.leaves(expected)):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(e))


def test_engine_model_has_the_dynamics_of_the_world_model(world, scenes):
    # The sensors and the obstacle fixes change nothing else: an aimed push away from the
    # obstacle is bit-identical in the world's own C model.
    specs, actions = scenes[:2], np.zeros(2, np.int32)
    ours = _spec_oracle(world, specs, actions)
    theirs = _spec_oracle(world, specs, actions, mujoco_c.mj_model_for)
    for a, b in zip(ours, theirs):
        np.testing.assert_array_equal(a, b)


def test_obstacles_collide_where_they_are_placed():
    """Rotated obstacles, two of them: a cube overlapping each by 2 mm has that contact."""
    layout = W.Layout(("cube",) * 2, 2, (0.6, 0.6), S.PUSHER_HALF_EXTENTS)
    world = P.make_world(layout)
    poses = np.array([[-0.15, 0.1, math.pi / 4], [0.15, -0.1, -math.pi / 3]], np.float32)
    half = np.array([[0.05, 0.01], [0.04, 0.015]], np.float32)
    arrays = W.SceneArrays(classes=jnp.zeros(2, jnp.int32), obstacle_poses=jnp.asarray(poses),
                           obstacle_half_extents=jnp.asarray(half), friction_scale=jnp.ones(2))
    model = mujoco_c.trial_model(world, arrays)
    data = mujoco.MjData(model)
    data.qpos[:3] = (0.0, 0.25, 0.0)
    for k in range(2):
        # Along the obstacle's own long axis, just past its end: an axis-aligned obstacle
        # would miss the cube.
        x, y, yaw = (float(v) for v in poses[k])
        reach = float(half[k, 0]) + S.CUBE_SIZE / 2 - 0.002
        data.qpos[3 + 3 * k:6 + 3 * k] = (x + reach * math.cos(yaw), y + reach * math.sin(yaw), yaw)
    mujoco.mj_forward(model, data)
    for k, g in enumerate(world.obstacle_geoms):
        cube = world.object_geoms[k]
        dist = [data.contact.dist[i] for i in range(data.ncon) if set(data.contact.geom[i]) == {g, cube}]
        assert dist and min(dist) == pytest.approx(-0.002, abs=1e-6), (k, dist)


def test_c_pushes_that_blow_up_are_reported_as_diverged(world, scenes):
    """MuJoCo C resets the data on bad numbers instead of returning NaN: caught by the time."""
    spec = scenes[0]
    sim = mujoco_c.Simulator(world, nthread=1)
    model = mujoco_c.trial_model(world, P.scene_arrays(spec), sim.base_model)
    objects = np.stack([spec.object_poses] * 2).astype(np.float32)
    objects[1, 0, 0] = np.nan
    start = np.stack([np.asarray(spec.pusher.pose, np.float32)] * 2)
    end = np.asarray(W.target_pose(world, jnp.asarray(start[0]), 0))[None].repeat(2, 0)
    _, _, _, speed = sim.simulate([model] * 2, objects, start, end)
    assert np.isfinite(speed[0]) and speed[1] == np.inf
    sim.close()


def test_resolve_engine(monkeypatch):
    assert resolve_engine("mjx") == ("mjx", mjx.push)
    assert resolve_engine("mujoco") == ("mujoco", mujoco_c.push)
    with pytest.raises(ValueError, match="^engine: .*'auto', 'mjx', 'mujoco'"):
        resolve_engine("bullet")
    # "auto" on each backend, whatever this machine is: a GPU gets warp (where it can run), the CPU gets mujoco.
    warp_push = object()
    monkeypatch.setitem(engines.ENGINES, "warp", warp_push)
    monkeypatch.setattr(engines, "availability", lambda name: None)
    for backend in ("gpu", "cuda"):
        monkeypatch.setattr(jax, "default_backend", lambda backend=backend: backend)
        assert resolve_engine("auto") == ("warp", warp_push)
    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
    assert resolve_engine("auto") == ("mujoco", mujoco_c.push)


def test_an_engine_pair_plans_with_the_first_and_executes_with_the_second():
    assert engines.resolve_pair("mjx+mujoco") == ("mjx+mujoco", mjx.push, mujoco_c.push)
    assert engines.resolve_pair("mujoco") == engines.resolve_pair("mujoco+mujoco") == ("mujoco", mujoco_c.push, None)
    assert engines.resolve_pair("auto+mjx")[0] == f"{resolve_engine('auto')[0]}+mjx"  # the label names what ran
    for bad, message in (("mujoco+", "a pair is PLAN+EXECUTE"), ("mjx+mujoco+mjx", "a pair is PLAN+EXECUTE"),
                         ("bullet+mujoco", "the engine that plans, 'bullet'"),
                         ("mujoco+bullet", "the engine that executes, 'bullet'")):
        with pytest.raises(ValueError, match=re.escape(message)):
            engines.resolve_pair(bad)
    # Only the commands that take a pair accept one on the command line.
    assert engines.flag_error("mjx+mujoco", pair=True) is None
    assert "got 'mjx+mujoco'" in engines.flag_error("mjx+mujoco")
    assert "or a pair PLAN+EXECUTE" in engines.flag_error("mjx+bullet", pair=True)


def test_an_unavailable_engine_is_refused_in_one_line(monkeypatch):
    reason = "engine 'warp' needs warp-lang: pip install -e '.[cuda]'"
    monkeypatch.setitem(engines.ENGINES, "warp", mjx.push)
    monkeypatch.setattr(engines, "availability", lambda name: reason if name == "warp" else None)
    with pytest.raises(ValueError) as err:
        resolve_engine("warp")
    assert str(err.value) == reason
    assert resolve_engine("auto")[0] == "mujoco"
    assert engines.flag_error("warp") == f"--engine warp: {reason}"


def test_library_defaults_resolve_auto(world):
    auto = resolve_engine("auto")[1]
    problem = E.Problem(world=world, num_classes=2, eps=0.05)
    assert problem.plan_push is auto
    assert problem == E.Problem(world=world, num_classes=2, eps=0.05, plan_push=auto)
    assert hash(problem) == hash(E.Problem(world=world, num_classes=2, eps=0.05, plan_push=auto))
    for fn in (E.solve, demo.greedy_pushes):
        assert inspect.signature(fn).parameters["push_fn"].default is None


def test_c_engine_runs_unbatched(world, scenes, results):
    spec = scenes[0]
    new, info = jax.jit(functools.partial(mujoco_c.push, world))(P.scene_arrays(spec), P.initial_state(spec), 0)
    batched_new, batched_info = results["mujoco"]
    aimed = 3  # the first "aimed" case is scenes[0] with action 0
    np.testing.assert_array_equal(np.asarray(new.object_poses), np.asarray(batched_new.object_poses[aimed]))
    assert bool(info.valid) and bool(info.contact)
