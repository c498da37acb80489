"""The Warp engine (MJX's Warp implementation) on Warp's CPU backend, against MuJoCo C.

`test_engines.py` runs the engine contract on every engine, Warp included; this module checks
what is Warp's own: one simulation per batched call however the vmaps nest, per-world
obstacles and friction, buffer overflows reported as failed pushes, agreement with the C
oracle on dense scenes with obstacles, compaction (`WarpSettings.compact`: the GPU's default
path, run here on the CPU) answering as the uncompacted engine and C do, and the one-line
error when it cannot run. Layout: 8 cubes, 1 obstacle (conftest); each jitted function
compiles once.
"""

import functools
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pushsort_jax as P
from pushsort_jax import engines
from pushsort_jax import scene as S
from pushsort_jax import world as W
from pushsort_jax.engines import mujoco_c
from pushsort_jax.engines import warp as warp_engine
from pushsort_jax.pytree import stack

from conftest import BACK
from test_world import FIDELITY_TOL  # an engine against MuJoCo C after one push, in metres

TRIALS, LEAVES = 2, 3


def _batch(specs, actions, friction=None):
    arrays = [P.scene_arrays(s, None if friction is None else friction[i]) for i, s in enumerate(specs)]
    return stack(arrays), stack([P.initial_state(s) for s in specs]), jnp.asarray(actions, jnp.int32)


@pytest.fixture(scope="module")
def dense(scenes):
    """Aimed and random pushes on the dense scenes with their obstacle, friction varied per world."""
    rng = np.random.default_rng(1)
    specs = [*scenes, *scenes]
    actions = [0] * len(scenes) + [int(a) for a in rng.integers(0, P.NUM_ACTIONS, len(scenes))]
    friction = rng.uniform(0.5, 2.0, (len(specs), scenes[0].num_objects)).astype(np.float32)
    return specs, np.array(actions, np.int32), friction


@pytest.fixture(scope="module")
def warp_and_c(world, dense):
    specs, actions, friction = dense
    args = _batch(specs, actions, friction)
    run = lambda push: jax.device_get(jax.jit(jax.vmap(functools.partial(push, world)))(*args))
    return run(warp_engine.push), run(mujoco_c.push)


def test_warp_agrees_with_c_on_dense_scenes_with_obstacles(warp_and_c):
    (w_new, w_info), (c_new, c_info) = warp_and_c
    for field in ("path_blocked", "valid", "contact"):
        np.testing.assert_array_equal(getattr(w_info, field), getattr(c_info, field), err_msg=field)
    assert not np.any(w_info.overflow)
    kept = np.asarray(c_info.valid)
    assert kept.sum() >= 4
    diff = np.abs(np.asarray(w_new.object_poses)[kept, :, :2] - np.asarray(c_new.object_poses)[kept, :, :2])
    assert diff.max() < FIDELITY_TOL, diff.max()
    pusher = np.abs(np.asarray(w_new.pusher_pose)[kept, :2] - np.asarray(c_new.pusher_pose)[kept, :2])
    assert pusher.max() < FIDELITY_TOL, pusher.max()


def test_warp_agrees_with_c_with_firm_ground_friction(scenes, dense):
    """Hard ground friction at MuJoCo's default time constant (`PhysicsConfig.ground_friction_timeconst`
    4): the same pushes, the same tolerance. (At 2 timesteps one of these pushes bifurcates.)"""
    firm = P.make_world(scenes[0], W.PhysicsConfig(ground_friction_hard=True, ground_friction_timeconst=4.0))
    specs, actions, friction = dense
    args = _batch(specs, actions, friction)
    run = lambda push: jax.device_get(jax.jit(jax.vmap(functools.partial(push, firm)))(*args))
    (w_new, w_info), (c_new, c_info) = run(warp_engine.push), run(mujoco_c.push)
    np.testing.assert_array_equal(w_info.valid, c_info.valid)
    kept = np.asarray(c_info.valid)
    assert kept.sum() >= 4
    diff = np.abs(np.asarray(w_new.object_poses)[kept, :, :2] - np.asarray(c_new.object_poses)[kept, :, :2])
    assert diff.max() < FIDELITY_TOL, diff.max()


def _step_calls(text: str) -> list[str]:
    """The ``mjx.step`` FFI calls of a lowered program."""
    return [line for line in text.splitlines() if "stablehlo.custom_call" in line and "jax_callable" in line]


def _call_worlds(world, call: str) -> int:
    """How many worlds an ``mjx.step`` call steps (the leading axis of its qpos operand)."""
    # Shared model fields have a leading axis of 1; qpos, qvel and the per-world fields have the worlds'.
    return max(int(w) for w in re.findall(rf"tensor<(\d+)x{world.mj_model.nq}xf32>", call))


@pytest.mark.parametrize("compact", [False, True])
def test_trials_times_leaves_is_one_simulation_call(world, scenes, compact):
    """vmap over trials of a vmap over leaves, as the search does: ONE Warp call per substep
    over all trials x leaves worlds, with a contact buffer sized for all of them. Compacted
    (`WarpSettings.compact`), the program holds one such call per call size, of which one runs:
    two sizes here (each Warp call costs seconds to lower on the CPU)."""
    specs = [scenes[i % len(scenes)] for i in range(TRIALS * LEAVES)]
    arrays, states, actions = _batch(specs, np.zeros(len(specs)))
    grid = lambda x: x.reshape((TRIALS, LEAVES) + x.shape[1:])
    engine = warp_engine.make_push(warp_engine.WarpSettings(compact=compact, buckets=2))
    push = jax.vmap(jax.vmap(functools.partial(engine, world)))
    calls = _step_calls(jax.jit(push).lower(*jax.tree.map(grid, (arrays, states, actions))).as_text())
    worlds = TRIALS * LEAVES
    sizes = engine.simulator(world).call_sizes(worlds)
    assert sizes[-1] == worlds and (len(sizes) > 1) == compact
    assert sorted(_call_worlds(world, call) for call in calls) == sizes  # mjx.step, inside each scan over substeps
    contacts, _ = warp_engine.WarpSettings().sizes(world)
    for call in calls:  # each call's contact buffer is sized for its own worlds
        assert re.search(rf"tensor<{_call_worlds(world, call) * contacts}x3xf32>", call)


def test_obstacles_are_per_world_and_collide_where_placed(world, scenes):
    """The same aimed push in two worlds: an obstacle placed right in front of the pushed
    object stops it in one world; the other world's obstacle is far away."""
    spec = scenes[0]
    state = P.initial_state(spec)
    end = np.asarray(W.target_pose(world, state.pusher_pose, 0))
    heading = np.array([math.cos(float(state.pusher_pose[2])), math.sin(float(state.pusher_pose[2]))])
    # The object the pusher faces: nearest to the pusher's end pose, ahead of it.
    ahead = np.asarray(spec.object_poses[:, :2]) - end[:2]
    front = int(np.argmin(np.where(ahead @ heading > 0, np.linalg.norm(ahead, axis=1), np.inf)))
    wall_center = spec.object_poses[front, :2] + heading * (S.CUBE_SIZE / 2 + 0.006)
    near = np.array([[*wall_center, math.atan2(heading[1], heading[0])]], np.float32)
    arrays = [P.scene_arrays(spec), P.scene_arrays(spec)]
    arrays = [a.replace(obstacle_poses=jnp.asarray(p), obstacle_half_extents=jnp.asarray([[0.005, 0.05]], jnp.float32))
              for a, p in zip(arrays, [near, np.array([[0.25, -0.25, 0.0]], np.float32)])]
    batch = stack(arrays), stack([state, state]), jnp.zeros(2, jnp.int32)
    run = lambda push: jax.device_get(jax.jit(jax.vmap(functools.partial(push, world)))(*batch))
    (w_new, _), (c_new, _) = run(warp_engine.push), run(mujoco_c.push)
    moved = np.linalg.norm(np.asarray(w_new.object_poses)[:, front, :2] - spec.object_poses[front, :2], axis=-1)
    assert moved[1] > 0.02, "without the obstacle in front, the object is pushed along"
    assert moved[0] < moved[1] - 0.02, "the obstacle placed in front of it stops it"
    c_moved = np.linalg.norm(np.asarray(c_new.object_poses)[:, front, :2] - spec.object_poses[front, :2], axis=-1)
    np.testing.assert_allclose(moved, c_moved, atol=FIDELITY_TOL)


def test_buffer_overflow_is_a_failed_push(world, scenes):
    """With one contact slot per world, a push with several contacts overflows the contact
    buffer, which all worlds of a call share: every push of that call fails (invalid, state
    kept), since which contacts were dropped is unknown. A call whose pushes touch nothing
    does not overflow."""
    tiny = jax.jit(jax.vmap(functools.partial(
        warp_engine.make_push(warp_engine.WarpSettings(contacts_per_world=1, constraints_per_world=80)), world)))
    back = 4
    new, info = jax.device_get(tiny(*_batch(scenes[:2], [0, back])))
    assert np.all(info.overflow) and not np.any(info.valid)
    for i in range(2):
        np.testing.assert_array_equal(np.asarray(new.object_poses[i]), scenes[i].object_poses.astype(np.float32))
    new, info = jax.device_get(tiny(*_batch(scenes[:2], [back, back])))
    assert not np.any(info.overflow) and np.all(info.valid)


def test_settings_and_availability_give_one_line_errors(monkeypatch):
    with pytest.raises(ValueError, match="contacts_per_world: must be None or a positive int, got 0"):
        warp_engine.WarpSettings(contacts_per_world=0)
    with pytest.raises(ValueError, match="graph_mode: expected None or one of"):
        warp_engine.WarpSettings(graph_mode="CUDA")
    assert warp_engine.availability() is None  # installed with the package; Warp runs on the CPU too
    reason = "engine 'warp' needs warp, which is not installed: " + warp_engine.INSTALL_HINT
    monkeypatch.setattr(warp_engine, "availability", lambda: reason)
    with pytest.raises(ValueError) as err:
        engines.resolve_engine("warp")
    assert str(err.value) == reason and "\n" not in str(err.value)
    assert engines.resolve_engine("auto")[0] == "mujoco"  # never an engine that cannot run


def test_each_wave_of_the_search_is_one_simulation_per_push_step(world, scenes):
    """The whole search, vmapped over trials: a wave's K expansions are ONE Warp call over
    trials x K worlds, and so is each rollout step; nothing else simulates."""
    from pushsort_jax import episode as E, mcts as M

    config = M.MCTSConfig(max_iterations=2 * LEAVES, num_leaves=LEAVES, rollout_depth=2)

    def plan(arrays, state, key):
        model = E.search_model(world, arrays, warp_engine.push, num_classes=2, lam=E.DEFAULT_LAMBDA)
        return M.search(model, config, key, state).action

    specs = scenes[:TRIALS]
    args = (stack([P.scene_arrays(s) for s in specs]), stack([P.initial_state(s) for s in specs]),
            jax.random.split(jax.random.key(0), TRIALS))
    calls = _step_calls(jax.jit(jax.vmap(plan)).lower(*args).as_text())
    # The expansions' substep scan and the rollout step's, each once per call size (one size on the
    # CPU, where the default engine does not compact).
    sizes = warp_engine.push.simulator(world).call_sizes(TRIALS * LEAVES)
    assert sorted(_call_worlds(world, call) for call in calls) == sorted(2 * sizes)


def test_warp_plans_in_the_planning_model_and_executes_in_the_exact_one(world, scenes):
    """`PlannerConfig.planning_physics` on the Warp engine: the search's first action is MCTS in
    the planning world, and the executed transition is the execution world's push, bit for bit
    (one Warp model per world in one program)."""
    from pushsort_jax import episode as E, mcts as M

    spec = scenes[0]
    search = M.MCTSConfig(max_iterations=2 * LEAVES, num_leaves=LEAVES, rollout_depth=1)
    config = E.PlannerConfig(planner=search, max_steps=1, planning_physics=W.PhysicsConfig(push_steps=12, settle_steps=2))
    problem = E.Problem(world=world, num_classes=2, eps=spec.eps, plan_push=warp_engine.push)
    arrays, state, key = P.scene_arrays(spec), P.initial_state(spec), jax.random.key(0)
    carry = jax.device_get(jax.jit(functools.partial(E.run_episode, problem, config))(arrays, state, key))
    plan_world = E.planning_world(world, config)
    model = E.search_model(plan_world, arrays, warp_engine.push, num_classes=2, lam=config.lam, mask_world=world)
    out = jax.device_get(jax.jit(functools.partial(M.search, model, search))(jax.random.split(key)[1], state))
    assert int(carry.actions[0]) == int(out.action) >= 0
    executed, _ = jax.device_get(jax.jit(functools.partial(warp_engine.push, world))(arrays, state, out.action))
    np.testing.assert_array_equal(carry.object_poses[1], executed.object_poses)
    np.testing.assert_array_equal(carry.pusher_poses[1], executed.pusher_pose)


def test_a_skip_contact_free_world_is_answered_without_its_contact_free_pushes(world, dense, warp_and_c):
    """``PhysicsConfig.skip_contact_free`` on Warp, which simulates a whole batch anyway: the
    contact-free pushes (`world.push_touches_nothing`) come back with the pusher at its target and
    the objects where they were, as the host engines answer them; every other push is Warp's own
    answer in the default world, bit for bit."""
    import dataclasses

    specs, actions, friction = dense
    arrays, states, acts = _batch(specs, actions, friction)
    skip_world = W.cached_world(world.layout, dataclasses.replace(world.physics, skip_contact_free=True))

    def push_and_free(a, s, x):
        end = W.target_pose(world, s.pusher_pose, x)
        return warp_engine.push(skip_world, a, s, x), W.push_touches_nothing(world, s, end), end

    (new, info), free, end = jax.device_get(jax.jit(jax.vmap(push_and_free))(arrays, states, acts))
    (plain, plain_info), _ = warp_and_c
    free = np.asarray(free) & ~np.asarray(info.path_blocked)
    assert 1 <= free.sum() < len(free), free  # both kinds of push are in the batch
    np.testing.assert_array_equal(new.pusher_pose[free], np.asarray(end)[free])
    np.testing.assert_allclose(new.object_poses[free], np.asarray(states.object_poses)[free], atol=1e-6)  # yaw re-wrap
    assert np.all(info.valid[free]) and not np.any(info.contact[free])
    rest = ~free
    np.testing.assert_array_equal(new.object_poses[rest], plain.object_poses[rest])
    for field in ("contact", "valid", "path_blocked"):
        np.testing.assert_array_equal(getattr(info, field)[rest], getattr(plain_info, field)[rest], err_msg=field)


def test_compaction_simulates_only_the_needed_pushes_and_answers_as_without_it(world, dense):
    """`WarpSettings.compact` on a batch with blocked and, with ``skip_contact_free``, contact-free
    pushes: the pushes simulated are the needed ones, padded to the smallest call size that holds
    them, and every answer is the uncompacted engine's (the same worlds, simulated in a smaller call).
    Two call sizes, 4 and 8 (each Warp call costs seconds to lower and compile on the CPU), for 8
    pushes of which 1 is blocked and 4 contact-free: the 3 needed go in a call of 4."""
    import dataclasses

    specs, actions, friction = dense
    actions = actions.copy()
    actions[0] = next(a for a in range(P.NUM_ACTIONS)  # one push whose own path is blocked
                      if W.path_blocked(world, P.scene_arrays(specs[0]), P.initial_state(specs[0]).pusher_pose, a))
    actions[1:3] = BACK  # and two more contact-free ones (stepping back), beside the dense batch's two
    args = _batch(specs, actions, friction)
    skip_world = W.cached_world(world.layout, dataclasses.replace(world.physics, skip_contact_free=True))
    counted = warp_engine.make_push(warp_engine.WarpSettings(compact=True, count_pushes=True, buckets=2))
    plain = warp_engine.make_push(warp_engine.WarpSettings(compact=False))
    run = lambda push: jax.device_get(jax.jit(jax.vmap(functools.partial(push, skip_world)))(*args))
    (new, info), (ref, ref_info) = run(counted), run(plain)
    for a, b in zip(jax.tree.leaves((new, info)), jax.tree.leaves((ref, ref_info))):
        np.testing.assert_allclose(a, b, atol=1e-6)
    needed = int(np.sum(~np.asarray(info.path_blocked) & np.asarray(info.contact | ~info.valid)))
    assert info.path_blocked[0] and counted.num_offered == len(specs)
    sizes = counted.simulator(skip_world).call_sizes(len(specs))
    assert counted.num_simulated == min(size for size in sizes if size >= counted.simulator(skip_world).num_needed)
    assert needed <= counted.simulator(skip_world).num_needed < counted.num_simulated < len(specs)  # padded, smaller
    with pytest.raises(AttributeError, match="count_pushes"):
        plain.num_simulated


def test_the_default_engine_compacts_on_a_gpu_only(world, monkeypatch):
    """`WarpSettings.compact` None (the default) resolves by JAX's default backend when the simulator is made."""
    for backend, compact in (("gpu", True), ("cuda", True), ("cpu", False)):
        monkeypatch.setattr(jax, "default_backend", lambda backend=backend: backend)
        assert warp_engine.make_push().simulator(world).compact is compact, backend


@pytest.fixture(scope="module")
def as_on_a_gpu(world, cases):
    """The default Warp engine as it is made on a GPU (compacting), the uncompacted engine and C, on
    conftest's `cases` with one more blocked push in the middle: 18 pushes, 3 of them blocked and
    interleaved with the others, so the 15 needed pushes are gathered into a call of 16 worlds that
    simulates one blocked push as padding. Returns ``(gpu_default, simulator, plain, c)``."""
    index = len(cases.kinds) // 2
    arrays, states = list(cases.arrays), list(cases.states)
    arrays.insert(index, cases.arrays[cases.where("wall")[0]])
    states.insert(index, cases.states[cases.where("wall")[0]])
    actions = np.insert(cases.actions, index, cases.actions[cases.where("wall")[0]])
    args = stack(arrays), stack(states), jnp.asarray(actions)
    gpu_default = warp_engine.make_push()
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(jax, "default_backend", lambda: "gpu")
        simulator = gpu_default.simulator(world)  # made now, so it compacts as on a GPU
    run = lambda push: jax.device_get(jax.jit(jax.vmap(functools.partial(push, world)))(*args))
    plain = warp_engine.make_push(warp_engine.WarpSettings(compact=False))
    return run(gpu_default), simulator, run(plain), run(mujoco_c.push)


def test_compaction_as_on_a_gpu_answers_as_without_it_and_as_c(as_on_a_gpu):
    """The GPU's default path on the CPU: blocked pushes left out of the call, the needed ones
    gathered from between them and scattered back, a padding world simulated and discarded. Every
    answer is the uncompacted engine's, and agrees with MuJoCo C within the fidelity tolerance."""
    (new, info), simulator, (ref, ref_info), (c_new, c_info) = as_on_a_gpu
    assert simulator.compact
    blocked = np.asarray(c_info.path_blocked)
    needed = int(np.sum(~blocked))
    assert blocked.sum() == 3 and np.flatnonzero(blocked).max() > np.flatnonzero(~blocked).min()  # the gather permutes
    call = min(size for size in simulator.call_sizes(len(blocked)) if size >= needed)
    assert call > needed, (call, needed)  # the call holds padding
    for a, b in zip(jax.tree.leaves((new, info)), jax.tree.leaves((ref, ref_info))):
        np.testing.assert_allclose(a, b, atol=1e-6)
    for field in ("path_blocked", "valid", "contact"):
        np.testing.assert_array_equal(getattr(info, field), getattr(c_info, field), err_msg=field)
    np.testing.assert_array_equal(new.object_poses[blocked], c_new.object_poses[blocked])  # as they started
    kept = np.asarray(c_info.valid)
    assert kept.sum() >= 10
    for got, want in ((new.object_poses, c_new.object_poses), (new.pusher_pose, c_new.pusher_pose)):
        diff = np.abs(np.asarray(got)[kept][..., :2] - np.asarray(want)[kept][..., :2]).max()
        assert diff < FIDELITY_TOL, diff


WORST_20_CUBE_SEED = 87
"""benchmarks/results/warp_fidelity_cpu.txt's worst of 128 aimed pushes on 20 cubes: scene 87
(`scene.sample_aimed_scenes`, seed 87), where Warp ends 18.08 mm from MuJoCo C."""
WORST_20_CUBE_TOL = 0.020  # metres: that benchmark's measured 18.08 mm, rounded up


@pytest.fixture(scope="module")
def worst_20_cubes():
    """Warp's and C's object positions ``[N, 2]`` after the aimed push of that scene (one push of
    a 20-cube world: its own compile, but a single world of 28 substeps)."""
    (spec,) = S.sample_aimed_scenes(S.SceneDistribution(num_objects=20, num_classes=2), 1,
                                    first_seed=WORST_20_CUBE_SEED)
    world = P.make_world(spec)
    args = P.scene_arrays(spec), P.initial_state(spec), jnp.asarray(0, jnp.int32)
    out = {}
    for name, push in (("warp", warp_engine.push), ("c", mujoco_c.push)):
        new, info = jax.device_get(jax.jit(functools.partial(push, world))(*args))
        assert bool(info.valid) and not bool(info.overflow)
        out[name] = np.asarray(new.object_poses)[:, :2]
    return out["warp"], out["c"]


def test_warp_agrees_with_c_on_the_worst_20_cube_push_within_its_stated_tolerance(worst_20_cubes):
    warp, c = worst_20_cubes
    assert np.abs(warp - c).max() < WORST_20_CUBE_TOL, np.abs(warp - c).max()


@pytest.mark.xfail(strict=True, reason="known: 20 cubes, scene 87 of benchmarks/results/warp_fidelity_cpu.txt: "
                                       "Warp ends 18 mm from MuJoCo C, beyond the 2 mm of the 8-cube scenes")
def test_warp_agrees_with_c_on_the_worst_20_cube_push_within_the_8_cube_tolerance(worst_20_cubes):
    warp, c = worst_20_cubes
    assert np.abs(warp - c).max() < FIDELITY_TOL, np.abs(warp - c).max()


def test_settings_parse_from_text_with_one_clear_error_per_bad_field():
    """`WarpSettings.parse`, what ``benchmarks/planning_speed.py --warp-settings`` reads."""
    S = warp_engine.WarpSettings
    assert S.parse("default") == S() and S.parse("") == S()
    assert S.parse("compact=false,buckets=4") == S(compact=False, buckets=4)
    assert S.parse("compact=none,count_pushes=true,graph_mode=WARP") == S(count_pushes=True, graph_mode="WARP")
    assert S.parse("contacts_per_world=64,compact=true") == S(contacts_per_world=64, compact=True)
    for text, message in (("speed=1", "warp settings: unknown field 'speed'"), ("compact", "expected FIELD=VALUE"),
                          ("compact=maybe", "compact='maybe' is not a valid bool or None"),
                          ("buckets=four", "buckets='four' is not a valid int"),
                          ("buckets=0", "warp settings: buckets: must be a positive int"),
                          ("graph_mode=FAST", "graph_mode: expected None or one of")):
        with pytest.raises(ValueError, match=message):
            S.parse(text)
