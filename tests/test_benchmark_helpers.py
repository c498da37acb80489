"""Pure helpers of benchmarks/ and of the studies' shared tools (`pushsort_jax.studies._tools`: failures.py's
per-trial figures, paired.py's pairing; planning_speed.py's n_max pick, ...) against
hand-counted oracles; no physics."""

import dataclasses
import json
import os
import sys
import types

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
import box2d_fidelity  # noqa: E402
import gpu_engines  # noqa: E402
import model_agreement  # noqa: E402
import planning_speed  # noqa: E402

from pushsort_jax.studies._tools import failures, search_probe  # noqa: E402
from pushsort_jax.studies._tools import paired as paired_cells  # noqa: E402
from pushsort_jax.studies.planning_model import substep_cost  # noqa: E402
from pushsort_jax.studies.walls import wall_trap  # noqa: E402

from pushsort_jax import episode, mcts  # noqa: E402
from pushsort_jax import world as world_lib  # noqa: E402


def test_gpu_engines_counts_the_invalid_pushes_by_the_cause_an_episode_would_name():
    """gpu_engines.invalid_causes: valid pushes count for nothing; each invalid one counts once, under the first
    of blocked path, overflow, divergence, penetration past the tolerance, else the workspace (hand-made flags)."""
    world = types.SimpleNamespace(physics=types.SimpleNamespace(penetration_tolerance=0.002))
    f, t = False, True
    info = world_lib.PushInfo(
        contact=np.ones(7, bool), valid=np.array([t, f, f, f, f, f, f]),
        path_blocked=np.array([f, t, f, f, f, f, f]), overflow=np.array([f, f, t, f, f, f, f]),
        diverged=np.array([f, f, t, t, f, f, f]), penetration=np.array([0.01, 0, 0, 0, 0.003, 0.003, 0.001]),
        solver_limit=np.zeros(7, bool))
    assert gpu_engines.invalid_causes(world, info) == {"penetration": 2, "path_blocked": 1, "buffer_overflow": 1,
                                                       "diverged": 1, "left_workspace": 1}
    assert list(gpu_engines.invalid_causes(world, info))[0] == "penetration"  # most frequent first
    assert gpu_engines.causes_text({}) == "" and gpu_engines.causes_text({"diverged": 2}) == " (diverged 2)"


def test_gpu_engines_copy_spread_is_how_far_the_copies_of_one_push_disagree():
    """gpu_engines.copy_spread: 0 for identical copies; else the largest difference (mm) from the first copy of
    the same scene, and how many scenes' copies differ (more than 1 um)."""
    scenes = np.arange(3 * 5 * 2, dtype=float).reshape(3, 5, 2)
    tiled = scenes[np.arange(7) % 3]  # 7 pushes: copies 0, 1 and 2 of scene 0, copies 0 and 1 of scenes 1 and 2
    assert gpu_engines.copy_spread(tiled, 3) == (0.0, 0)
    assert gpu_engines.copy_spread(tiled[:3], 3) == (None, 0)
    tiled[6, 4, 1] += 0.002  # scene 0's third copy, 2 mm off
    tiled[4, 0, 0] -= 0.0005  # scene 1's second copy
    spread, differ = gpu_engines.copy_spread(tiled, 3)
    assert differ == 2 and spread == pytest.approx(2.0)


def test_gpu_engines_perturb_moves_every_copy_but_the_first():
    import pushsort_jax as P
    from pushsort_jax import scene as S

    specs = S.sample_aimed_scenes(S.SceneDistribution(num_objects=4, num_classes=2), 2)
    _, plain, _ = gpu_engines.pushes(specs, 5)
    _, moved, _ = gpu_engines.pushes(specs, 5, perturb=1e-6)
    offset = np.asarray(moved.object_poses) - np.asarray(plain.object_poses)
    assert np.all(offset[:2] == 0) and np.all(offset[2:, :, 2] == 0)  # the first copies, and every yaw, unmoved
    assert 0 < np.abs(offset[2:, :, :2]).max() < 1e-5
    np.testing.assert_array_equal(moved.pusher_pose, plain.pusher_pose)
    assert P.initial_state(specs[0]).object_poses.shape == plain.object_poses.shape[1:]


@pytest.mark.parametrize("flags, expected", [
    ([], 0), ([False], 0), ([True], 1), ([True, True, False, True], 2), ([False, True, True, True], 3),
])
def test_longest_run(flags, expected):
    assert failures.longest_run(np.array(flags, bool)) == expected


def test_trial_report_counts_the_recorded_steps_only():
    out = dict(
        step=np.array([5]), success=np.array([False]), failure=np.array([int(episode.FailureReason.NO_CONTACT)]),
        rewards=np.array([[-9.0, -8.0, -7.0, -7.0, -7.0, -6.5, -6.0, 0.0, 0.0]]),
        improvements=np.array([[0.5, 0.04, 0.009, 0.0, 0.2, 0.001, 0.001, 0.001]]),
        contacts=np.array([[True, False, False, True, False, True, True, True]]),
    )
    r = failures.trial_report(out, 0, seed=7)
    assert r["seed"] == 7 and r["steps"] == 5 and not r["success"]
    assert r["failure_reason"] == episode.FailureReason.NO_CONTACT.label
    assert r["initial_reward"] == -9.0 and r["final_reward"] == -6.5
    assert r["longest_no_contact"] == 2  # steps 1, 2 (step 4 alone); steps 5+ are past the end
    assert r["contact_share"] == pytest.approx(2 / 5)
    assert r["searches_under_1pct"] == 2  # 0.009, 0.0
    assert r["searches_under_5pct"] == 3  # and 0.04


def test_trial_report_counts_the_search_that_found_no_gain():
    out = dict(step=np.array([0]), success=np.array([False]), failure=np.array([int(episode.FailureReason.NO_IMPROVEMENT)]),
               rewards=np.array([[-9.0, 0.0]]), improvements=np.array([[0.001]]), contacts=np.array([[False]]))
    r = failures.trial_report(out, 0, seed=0)
    assert r["steps"] == 0 and r["searches_under_1pct"] == 1 and r["longest_no_contact"] == 0


@pytest.mark.parametrize("reason, searches", [
    (episode.FailureReason.NONE, 5), (episode.FailureReason.NO_CONTACT, 5), (episode.FailureReason.STEP_CAP, 5),
    (episode.FailureReason.NO_IMPROVEMENT, 6), (episode.FailureReason.NO_VALID_ACTION, 6),
])
def test_failure_reason_searches(reason, searches):
    assert reason.searches(5) == searches


@pytest.mark.parametrize("text", ["500", "ax3", "0x3", "500x-1"])
def test_parse_probe_names_the_flag(text):
    with pytest.raises(SystemExit, match="--probe"):
        failures.parse_probe(text)


def test_parse_probe():
    assert failures.parse_probe("2000x6") == (2000, 6)


def _checkpoint(tmp_path, lanes, array_seeds, done, task="20 objs, 3 classes", method="Ours", **more):
    """An in-flight checkpoint as `pushsort eval` writes it (evaluate.inflight), of two lanes whose every
    field holds its own numbers; returns (path, the experiment, the state)."""
    from pushsort_jax import experiment
    from pushsort_jax.evaluate import inflight

    exp = experiment.load_experiment("algorithm1")
    rng = np.random.default_rng(0)
    steps, searches = 6, 5

    def arr(shape, dtype=np.float32):
        return rng.integers(0, 100, size=(2, *shape)).astype(dtype)

    host = episode.EpisodeState(
        state=world_lib.WorldState(object_poses=arr((4, 3)), pusher_pose=arr((3,))), key=arr((2,), np.uint32),
        step=np.array([3, 5], np.int32), no_contact=arr((), np.int32), done=np.asarray(done),
        success=np.array([False, True]), failure=np.array([int(episode.FailureReason.NO_IMPROVEMENT), 0], np.int32),
        object_poses=arr((steps, 4, 3)), pusher_poses=arr((steps, 3)), rewards=arr((steps,)), best_rewards=arr((searches,)),
        improvements=arr((searches,)), actions=arr((searches,), np.int32), contacts=arr((searches,), bool),
        iterations=arr((searches,), np.int32), q_values=arr((searches, 10)))
    meta = dict(task=task, method=method, config_hash=exp.digest("mujoco"), batch_size=2, num_devices=1, processes=1,
                lanes=lanes, array_seeds=array_seeds, clock=[[10.0, 10.0], [20.0, 20.0]], **more)
    path = str(tmp_path / "inflight-x.npz")
    inflight._save_inflight(path, meta, np.arange(2), host)
    return path, exp, host


def test_kept_from_checkpoint_names_each_field_and_finds_finished_lanes(tmp_path):
    # Lane 0 finished seed 100 (done, not yet refilled); lane 1 runs seed 107.
    path, exp, host = _checkpoint(tmp_path, lanes=[None, 107], array_seeds=[100, 107], done=[True, False])
    kept = failures.kept_from_checkpoint(path, exp, "mujoco", "20 objs, 3 classes", "Ours", [107, 100])
    for name in failures.KEPT:
        np.testing.assert_array_equal(kept[name], getattr(host, name)[[1, 0]], err_msg=name)
    assert float(kept["wall_seconds"]) == 20.0


def test_kept_from_checkpoint_names_what_is_wrong(tmp_path):
    path, exp, _ = _checkpoint(tmp_path, lanes=[None, 107], array_seeds=[100, 107], done=[False, False])
    with pytest.raises(SystemExit, match=r"--seeds: 100 is in no lane .* holds seeds \[107\]"):
        failures.kept_from_checkpoint(path, exp, "mujoco", "20 objs, 3 classes", "Ours", [100])  # lane 0 is idle
    with pytest.raises(SystemExit, match="holds task '20 objs, 3 classes', not '20 objs, 2 classes'"):
        failures.kept_from_checkpoint(path, exp, "mujoco", "20 objs, 2 classes", "Ours", [107])
    with pytest.raises(SystemExit, match="holds config_hash"):
        failures.kept_from_checkpoint(path, exp, "mjx", "20 objs, 3 classes", "Ours", [107])
    with pytest.raises(SystemExit, match="not an in-flight checkpoint"):
        failures.kept_from_checkpoint(str(tmp_path / "missing.npz"), exp, "mujoco", "20 objs, 3 classes", "Ours", [107])


def test_kept_from_checkpoint_of_a_mixed_batch_reads_the_lanes_of_its_task(tmp_path):
    # `pushsort eval --mix-tasks`: the lanes of two tasks, both on seed 107.
    path, exp, host = _checkpoint(tmp_path, lanes=[107, 107], array_seeds=[107, 107], done=[False, False],
                                  task="20 objs, 2 classes + 20 objs, 3 classes",
                                  lane_tasks=["20 objs, 2 classes", "20 objs, 3 classes"])
    for lane, task in enumerate(("20 objs, 2 classes", "20 objs, 3 classes")):
        kept = failures.kept_from_checkpoint(path, exp, "mujoco", task, "Ours", [107])
        np.testing.assert_array_equal(kept["rewards"], host.rewards[[lane]])
    with pytest.raises(SystemExit, match="not '20 objs, 4 classes'"):
        failures.kept_from_checkpoint(path, exp, "mujoco", "20 objs, 4 classes", "Ours", [107])


def test_largest_within_picks_the_largest_fitting_n_max_per_engine_trials_and_k():
    row = lambda engine, k, n, s: dict(engine=engine, trials=1, leaves=k, iterations=n, seconds_per_action=s)
    rows = [row("warp", 64, 2000, 0.9), row("warp", 64, 8000, 2.5), row("warp", 64, 4000, 1.9),
            row("warp", 256, 4000, 3.0), row("mujoco", 64, 2000, 2.16)]
    fits = planning_speed.largest_within(rows, 2.16)
    assert fits[("warp", 1, 64)]["iterations"] == 4000  # 8000 is over, 2000 is smaller
    assert fits[("warp", 1, 256)] is None  # nothing of the sweep fits
    assert fits[("mujoco", 1, 64)]["iterations"] == 2000  # the budget itself still fits


def test_largest_within_keeps_planning_models_apart():
    row = lambda model, n, s: dict(engine="mujoco", model=model, trials=1, leaves=8, iterations=n, seconds_per_action=s)
    rows = [row("exact", 500, 2.0), row("exact", 1000, 4.0), row("push_steps=12,settle_steps=2", 1000, 2.1)]
    fits = planning_speed.largest_within(rows, 2.16)
    assert fits[("mujoco", 1, 8)]["iterations"] == 500
    assert fits[("mujoco[push_steps=12,settle_steps=2]", 1, 8)]["iterations"] == 1000


def test_planning_speed_loads_each_rollout_policy_or_names_the_one_that_does_not(tmp_path, capsys):
    """``--policies``: uniform is pi_roll^0 without weights; a name that does not load stops the
    run with one line naming the flag, before anything is timed."""
    import argparse

    parser = argparse.ArgumentParser(prog="planning_speed.py")
    assert planning_speed.load_policies(["uniform"], parser) == [("uniform", episode.uniform_rollout, None)]
    missing = str(tmp_path / "no_such_policy.msgpack")
    with pytest.raises(SystemExit) as exit_info:
        planning_speed.load_policies(["uniform", missing], parser)
    assert exit_info.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error.startswith("planning_speed.py: error: --policies: ") and "no_such_policy" in error, error


def test_edge_gaps_of_straight_and_turned_cubes():
    """A cube of half side h at (x, y, yaw) lies h (|cos| + |sin|) of yaw from its centre along x and y."""
    h = 0.0125
    poses = np.array([[0.2, 0.0, 0.0], [0.0, -0.23, 0.0], [0.2, 0.0, np.pi / 4], [0.0, 0.0, np.pi / 2]])
    gaps = wall_trap.edge_gaps(poses, (0.5, 0.5), h)
    np.testing.assert_allclose(gaps, [0.05 - h, 0.02 - h, 0.05 - h * np.sqrt(2), 0.25 - h], atol=1e-12)


def test_search_probe_variants():
    config = episode.PlannerConfig(planner=mcts.MCTSConfig(max_iterations=500, num_leaves=8))
    physics = world_lib.PhysicsConfig()
    search, margin, phys = search_probe.parse_variant("leaves=1,depth=6,margin=0.05,physics=push_steps:12", config, physics)
    assert (search.num_leaves, search.rollout_depth, search.max_iterations) == (1, 6, 500)
    assert margin == 0.05 and phys.push_steps == 12 and phys.settle_steps == physics.settle_steps
    assert search_probe.parse_variant("base", config, physics) == (config.planner, 0.0, physics)
    forest, _, _ = search_probe.parse_variant("trees=8,iterations=200", config, physics)
    assert forest == mcts.RootParallelMCTS(dataclasses.replace(config.planner, max_iterations=200), num_trees=8)
    assert search_probe.parse_variant("trees=1", config, physics)[0] == config.planner
    # a variant of an 8-tree method changes its trees' search and keeps their number unless told
    eight = episode.PlannerConfig(planner=mcts.RootParallelMCTS(config.planner, num_trees=8))
    assert search_probe.parse_variant("leaves=1", eight, physics)[0].num_trees == 8
    assert search_probe.parse_variant("trees=1", eight, physics)[0] == config.planner
    for bad, message in [("leaves=x", "leaves=x"), ("speed=2", "unknown key 'speed'"), ("physics=push_steps:0", "push_steps"),
                         ("trees=0", "trees must be at least 1")]:
        with pytest.raises(ValueError, match=f"--variants: .*{message}"):
            search_probe.parse_variant(bad, config, physics)


def test_box2d_fidelity_compares_only_the_objects_that_moved_in_the_reference():
    start = np.zeros((1, 3, 3))
    reference = np.array([[[0.03, 0.0, 0.0], [0.0, 0.02, 0.1], [0.0, 0.0, 0.0]]])  # objects 0, 1 moved
    poses = np.array([[[0.033, 0.004, 0.0], [0.0, 0.02, 0.1 + np.radians(2)], [0.5, 0.0, 0.0]]])
    row = box2d_fidelity.compare(poses, reference, start)
    assert row["moved_objects"] == 2  # object 2 did not move in the reference: not counted
    assert row["max_mm"] == pytest.approx(5.0)  # object 0: (3, 4) mm
    assert row["p50_mm"] == pytest.approx(2.5)  # median of 5 and 0
    assert row["yaw_p50_deg"] == pytest.approx(1.0)  # median of 0 and 2 degrees
    # Travel counts every object: (0.0335 + 0.02 + 0.5) / (0.03 + 0.02).
    assert row["travel_ratio"] == pytest.approx((np.hypot(0.033, 0.004) + 0.02 + 0.5) / 0.05)


def test_search_probe_exhaustive_best_tries_every_sequence_and_stops_at_invalid_pushes():
    import jax.numpy as jnp

    # A toy model: action 1 adds 1, action 0 subtracts 0.5; a state of 2.5 or more is invalid.
    def step_fn(states, actions):
        new = states + jnp.where(actions == 1, 1.0, -0.5)
        return mcts.Transition(state=new, reward=new, contact=jnp.ones_like(new, bool), valid=new < 2.5)

    best = search_probe.exhaustive_best(step_fn, 0.0, jnp.float32(0.0), 3, 2)
    # 1 push: 1; 2 pushes: 2; 3 pushes: 3 is invalid, 2.5 too; 0 + 1 + 1 - 0.5 = 1.5 < 2: still 2.
    assert best == [1.0, 2.0, 2.0]
    # From 2.0 every push of action 1 is invalid; 2 - 0.5 + 1 = 2.5 invalid; the best stays the start.
    assert search_probe.exhaustive_best(step_fn, 2.0, jnp.float32(2.0), 2, 2) == [2.0, 2.0]


def test_model_agreement_ranking_against_hand_counts():
    g0 = np.array([-2.0, -4.0, -1.0])
    # State 0: both pick action 1 (top1, no regret); pairs (0,1) (0,2) (1,2): the model swaps (0,2).
    # State 1: the model picks action 2, worth -3.5 in the reference whose best is -3.0 (regret 0.5 / 4).
    # State 2: the model's pick (action 0) is invalid in the reference.
    g_ref = np.array([[-1.5, -1.0, -1.8], [-3.0, -3.9, -3.5], [-0.5, -0.9, -0.8]])
    valid_ref = np.array([[True, True, True], [True, True, True], [False, True, True]])
    g = np.array([[-1.9, -0.5, -1.2], [-3.6, -3.9, -3.1], [-0.1, -0.9, -0.8]])
    valid = np.ones((3, 3), bool)
    r = model_agreement.ranking_agreement(g0, g_ref, valid_ref, g, valid)
    assert r["states"] == 3
    assert r["top1"] == pytest.approx(1 / 3)
    assert r["invalid_pick"] == pytest.approx(1 / 3)
    assert r["regret"] == pytest.approx(np.mean([0.0, 0.5 / 4]))
    # Concordant pairs: state 0: (0,1) yes, (0,2) no, (1,2) yes; state 1: (0,1) yes, (0,2) no, (1,2) yes;
    # state 2 (actions 1, 2 valid in both): (1,2) yes. 5 of 7.
    assert r["concordance"] == pytest.approx(5 / 7)


def test_model_agreement_pushes_against_hand_counts():
    start = np.zeros((4, 2, 3))
    ref = dict(poses=np.zeros((4, 2, 3)), valid=np.array([True, True, False, True]),
               contact=np.array([True, True, True, False]), blocked=np.array([False, False, False, True]))
    ref["poses"][0, 0, 0] = 0.02  # pushes 0 and 1 move object 0 by 2 cm and 1 cm
    ref["poses"][1, 0, 0] = 0.01
    out = dict(poses=ref["poses"].copy(), valid=np.array([True, False, True, True]),
               contact=np.array([True, True, False, False]), blocked=ref["blocked"])
    out["poses"][0, 0, 0] = 0.03  # 1 cm farther than the reference
    r = model_agreement.push_agreement(start, ref, out)
    assert r["pushes"] == 3 and r["contact_pushes"] == 3  # push 3 is blocked: not counted
    assert r["false_invalid"] == pytest.approx(1 / 3)  # push 1
    assert r["missed_invalid"] == pytest.approx(1 / 3)  # push 2
    assert r["contact_disagree"] == pytest.approx(1 / 3)  # push 2
    assert r["travel_ratio"] == pytest.approx(1.5)  # push 0 only: 3 cm against 2 cm
    assert r["err_p50_mm"] == pytest.approx(10.0)


def test_model_agreement_reads_the_sweep_names():
    assert model_agreement.resolve_model("exact") == ("exact", None)
    text, physics = model_agreement.resolve_model("14 substeps of 10 ms")
    assert physics == world_lib.PhysicsConfig.parse(text) and physics.num_substeps == 14
    with pytest.raises(ValueError, match="substeps"):
        model_agreement.resolve_model("substeps=3")


def test_planning_speed_plans_from_the_recorded_states():
    """``--episode``: one root per asked step, each the state the recorded trial was in then."""
    import argparse

    folder = os.path.join(os.path.dirname(__file__), "..", "studies", "trap_test", "failures_table1_20x2_cpu")
    parser = argparse.ArgumentParser()
    specs, world, roots = planning_speed.recorded_roots(folder, [0, 7], parser)
    data, meta, *_ = failures.load_kept(folder)
    assert len(roots) == 2 and world.num_objects == specs[0].num_objects == data["object_poses"].shape[2]
    for (arrays, states), step in zip(roots, [0, 7]):
        np.testing.assert_array_equal(np.asarray(states.object_poses)[0], data["object_poses"][0, step])
        np.testing.assert_array_equal(np.asarray(states.pusher_pose)[0], data["pusher_poses"][0, step])
        assert np.asarray(arrays.classes).shape == (1, world.num_objects)
    with pytest.raises(SystemExit):  # a step the trial never reached: argparse's one-line error
        planning_speed.recorded_roots(folder, [int(data["step"][0]) + 1], parser)


def test_substep_cost_pairs_rounds_against_the_first_model():
    """Each round's ratio is the base's time over the model's in the same round; medians of those."""
    rows = substep_cost.paired({"base": [2.0, 4.0, 3.0], "cheap": [1.0, 1.0, 3.0]}, "base")
    assert rows["base"]["speedup"] == 1.0 and rows["base"]["ms_per_push"] == 3.0
    assert rows["cheap"]["speedup"] == 2.0  # ratios 2, 4, 1
    assert rows["cheap"]["speedup_quartiles"] == [1.5, 3.0]
    assert rows["cheap"]["rounds_ms"] == [1.0, 1.0, 3.0]


def test_substep_cost_replays_every_clear_push_of_the_recorded_states():
    folder = os.path.join(os.path.dirname(__file__), "..", "studies", "trap_test", "failures_table1_20x2_cpu")
    spec, world, arrays, objects, starts, ends, meta = substep_cost.recorded_pushes(folder, every=40)
    data, *_ = failures.load_kept(folder)
    steps = range(0, int(data["step"][0]) + 1, 40)
    clear = [(t, a) for t in steps for a in range(world_lib.NUM_ACTIONS)
             if not bool(world_lib.path_blocked(world, arrays, data["pusher_poses"][0, t], a))]
    assert len(objects) == len(starts) == len(ends) == len(clear) > 0
    for i, (t, a) in enumerate(clear):
        np.testing.assert_array_equal(objects[i], data["object_poses"][0, t])
        np.testing.assert_allclose(ends[i], np.asarray(world_lib.target_pose(world, data["pusher_poses"][0, t], a)))


def test_planning_speed_noop_push_moves_the_pusher_only():
    """``--engine noop``: the pusher at its target, the objects where they were, no contact; a
    blocked push is kept and invalid, as every engine keeps it."""
    from pushsort_jax import scene as scene_lib

    spec = scene_lib.sample_scene(scene_lib.SceneDistribution(num_objects=6, num_classes=2), seed=3)
    world, arrays, state = world_lib.make_world(spec), world_lib.scene_arrays(spec), world_lib.initial_state(spec)
    blocked = [bool(world_lib.path_blocked(world, arrays, state.pusher_pose, a)) for a in range(world_lib.NUM_ACTIONS)]
    assert not all(blocked)
    for action in range(world_lib.NUM_ACTIONS):
        new, info = planning_speed.noop_push(world, arrays, state, action)
        np.testing.assert_array_equal(new.object_poses, state.object_poses)
        assert not bool(info.contact) and bool(info.path_blocked) == blocked[action]
        if blocked[action]:
            assert not bool(info.valid)
            np.testing.assert_array_equal(new.pusher_pose, state.pusher_pose)
        else:
            assert bool(info.valid)
            np.testing.assert_allclose(new.pusher_pose, world_lib.target_pose(world, state.pusher_pose, action), atol=1e-6)


def test_substep_cost_labels_each_model_per_thread_count():
    assert substep_cost.timed_labels(["exact", "a=1"], [1]) == [("exact", 1, "exact"), ("a=1", 1, "a=1")]
    assert substep_cost.timed_labels(["exact", "a=1"], [1, 2]) == [
        ("exact", 1, "exact [1 thread]"), ("exact", 2, "exact [2 threads]"),
        ("a=1", 1, "a=1 [1 thread]"), ("a=1", 2, "a=1 [2 threads]")]


def test_paired_cells_trap_hazard_counts_searches_up_to_the_trap():
    """Hand-counted: a sorted trial of 3 searches, a trial the test stops at its 2nd search (cut
    from a trap-off line of 4), a no-contact failure of 5 and an invalid executed push after 2 (its
    cause in the label): 1 stop in 3 + 2 + 5 + 2 searches."""
    from pushsort_jax.evaluate.trap import with_trap_test

    def line(seed, success, reason, improvements):
        n = len(improvements)
        return dict(seed=seed, success=success, failure_reason=reason, steps=n, improvements=improvements,
                    rewards=[-10.0 + k for k in range(n + 1)], final_reward=-10.0 + n)

    lines = [line(0, True, "none", [0.3, 0.2, 0.1]), line(1, True, "none", [0.3, 0.01, 0.4, 0.2]),
             line(2, False, "no_contact", [0.2] * 5), line(3, False, "invalid_state: left_workspace", [0.3, 0.2])]
    cell = {r["seed"]: with_trap_test(r, 0.05) for r in lines}
    assert cell[1]["failure_reason"] == "no_improvement" and cell[1]["steps"] == 1
    hazard = paired_cells.trap_hazard(cell, 0.05)
    assert hazard == dict(trapped=1, searches=12, per_search=1 / 12)
    assert paired_cells.trap_hazard(cell, None) is None  # no nu: no hazard
    assert paired_cells.trap_hazard({0: {k: v for k, v in lines[0].items() if k != "improvements"}}, 0.05) is None


def test_paired_cells_refuses_a_cell_of_two_config_hashes(tmp_path):
    """Lines of one task and method under two config hashes are two configs' trials: no cell of them."""
    def line(seed, config_hash):
        return dict(task="T", method="M", seed=seed, success=True, failure_reason="none", steps=3, config_hash=config_hash)

    with open(tmp_path / "results.jsonl", "w") as f:
        for r in (line(0, "aaaa"), line(1, "aaaa"), line(2, "bbbb")):
            f.write(json.dumps(r) + "\n")
    with pytest.raises(SystemExit, match="2 config hashes"):
        paired_cells.load_cell(f"{tmp_path}|T|M", None)
    with open(tmp_path / "results.jsonl", "w") as f:
        for r in (line(0, "aaaa"), line(1, "aaaa")):
            f.write(json.dumps(r) + "\n")
    assert sorted(paired_cells.load_cell(f"{tmp_path}|T|M", None)) == [0, 1]
