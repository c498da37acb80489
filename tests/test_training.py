"""The tiny preset of the training pipeline end to end (Sec. V-D): autoencoder, data, policy.

One module-scoped run of each stage (and of its resumption or extension) feeds every test;
the jitted programs are cached per config, so a resumed run compiles nothing new.
"""

import dataclasses
import functools
import glob
import json
import os
import types

import flax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pushsort_jax as P
from pushsort_jax import engines, episode as E, mcts as M
from pushsort_jax import policy as Pl
from pushsort_jax import train_cli
from pushsort_jax import training as T

from conftest import fixed_logits_policy, ranking_policy

TINY = T.PRESETS["tiny"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    out = types.SimpleNamespace(ae=str(root / "ae"), data=str(root / "data"), policy=str(root / "policy"))
    ae = dataclasses.replace(TINY.autoencoder, epochs=2)
    out.ae_first = T.train_autoencoder(ae, out.ae)
    out.ae_second = T.train_autoencoder(dataclasses.replace(ae, epochs=3), out.ae)
    # Segments of 2 actions: the tiny episodes take several, so a run stopped after each one
    # has trials in flight to save and resume (one compiled segment program for all of them).
    collect = dataclasses.replace(TINY.collect, trials=2, batch_trials=2, segment_actions=2)
    out.collect_first = T.collect(collect, out.data)
    # Three trials on two lanes, collected by calls that each run one segment (a budget shorter
    # than any) and stop: every call but the last leaves the lanes in a file the next resumes,
    # and the third trial starts in the lane the first to end frees.
    out.cut, out.cut_calls = str(root / "cut"), []
    while True:
        result = T.collect(dataclasses.replace(collect, trials=3), out.cut, time_budget=1e-9)
        inflight = glob.glob(os.path.join(out.cut, "inflight-*.npz"))
        steps = [np.load(p)["leaf3"].tolist() for p in inflight]  # EpisodeState.step: after state (2 leaves), key
        out.cut_calls.append((result["stopped_early"], [os.path.basename(p) for p in inflight], steps))
        if not result["stopped_early"] or len(out.cut_calls) > 60:
            break
    out.collect_second = T.collect(dataclasses.replace(collect, trials=4), out.data)
    out.collect_third = T.collect(dataclasses.replace(collect, trials=4), out.data)
    policy = dataclasses.replace(TINY.policy, epochs=2)
    out.policy_first = T.train_policy(policy, out.data, out.ae, out.policy)
    out.policy_second = T.train_policy(dataclasses.replace(policy, epochs=4), out.data, out.ae, out.policy)
    return out


def test_image_scenes_are_valid():
    """The autoencoder's scenes keep their gaps (oracle: `scene.rects_overlap`)."""
    from pushsort_jax import scene as S

    dist = TINY.autoencoder.images
    arrays, states = jax.jit(jax.vmap(lambda k: T.sample_image_scene(dist, k)))(
        jax.random.split(jax.random.key(0, impl=T.KEY_IMPL), 12))
    counts = []
    for b in range(12):
        classes, poses = np.asarray(arrays.classes[b]), np.asarray(states.object_poses[b])
        cubes = [S.object_rects("cube", poses[i]) for i in np.nonzero(classes >= 0)[0]]
        counts.append(len(cubes))
        half = np.asarray(arrays.obstacle_half_extents[b])
        obstacles = [[S.rect_corners(np.asarray(arrays.obstacle_poses[b, k, :2]), half[k], float(arrays.obstacle_poses[b, k, 2]))]
                     for k in range(len(half)) if half[k, 0] > 0]
        pusher = [S.rect_corners(np.asarray(states.pusher_pose[b, :2]), S.PUSHER_HALF_EXTENTS, float(states.pusher_pose[b, 2]))]
        for i in range(len(cubes)):
            assert S.inside_workspace(cubes[i], dist.workspace)
            assert not S.rects_overlap(pusher, cubes[i], 0.009)
            for j in range(i + 1, len(cubes)):
                assert not S.rects_overlap(cubes[i], cubes[j], 0.0009)
        for o in obstacles:
            assert not any(S.rects_overlap(o, c, 0.029) for c in cubes) and not S.rects_overlap(o, pusher, 0.009)
    assert min(counts) >= dist.objects[0] - 1 and max(counts) <= dist.objects[1]
    assert len(set(counts)) > 1


def test_image_scenes_that_cannot_fit_their_packing_are_refused_naming_the_fields():
    """30 cubes at packing 0.2 need a 0.31 m square: a 0.25 m workspace is refused, not clamped."""
    dist = T.ImageDistribution(objects=(20, 30), workspace=(0.25, 0.25))
    with pytest.raises(ValueError, match=r"^packing: 30 cubes \(objects \(20, 30\)\) at packing 0.2 .* workspace "
                                         r"\(0.25, 0.25\) leaves"):
        T.sample_image_scene(dist, jax.random.key(0))
    from pushsort_jax.training.images import check_packing_fits

    for preset in T.PRESETS.values():  # every shipped preset fits
        check_packing_fits(preset.autoencoder.images)


def test_autoencoder_learns_and_resumes(runs):
    first, second = runs.ae_first, runs.ae_second
    assert (first["start_epoch"], first["epochs_done"]) == (1, 2)
    assert (second["start_epoch"], second["epochs_done"]) == (3, 3)
    history = second["history"]
    assert [row["epoch"] for row in history] == [1, 2, 3]
    assert history[-1]["val_loss"] < history[0]["val_loss"]
    # It learns the objects, not only the floor: below the blank-floor image's MSE (a decoder
    # whose sigmoid saturates on the white floor stays above it, and at the paper's scale
    # collapses onto it exactly).
    assert history[-1]["val_loss"] < 0.95 * history[-1]["baseline_val_loss"], history
    for name in ("config.json", "history.json", "loss.png"):
        assert os.path.exists(os.path.join(runs.ae, name))
    config, encoder = T.load_encoder(runs.ae, expect=TINY.autoencoder.model)
    assert config == TINY.autoencoder.model
    for a, b in zip(jax.tree.leaves(encoder), jax.tree.leaves(second["state"]["params"]["encoder"])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_autoencoder_images_come_from_the_runs_compiled_generator(runs):
    """`autoencoder_images` (the notebook's reconstructions) compiles nothing new after a run:
    two batches of 32, the last one padded, of distinct, deterministic images."""
    from pushsort_jax.training import autoencoder

    config = TINY.autoencoder
    misses = autoencoder._autoencoder_program.cache_info().misses
    many = np.asarray(T.autoencoder_images(config, np.arange(40)))
    assert autoencoder._autoencoder_program.cache_info().misses == misses
    assert many.shape == (40, config.model.image_size, config.model.image_size, 3)
    assert many.min() >= 0 and many.max() <= 1 and np.abs(many[0] - many[1]).max() > 0.1
    np.testing.assert_array_equal(np.asarray(T.autoencoder_images(config, np.arange(40))), many)


def test_autoencoder_rerun_with_other_settings_names_the_field(runs):
    other = dataclasses.replace(TINY.autoencoder, learning_rate=1e-4, epochs=5)
    with pytest.raises(Pl.CheckpointError, match=r"config.json: mismatched checkpoint: train.learning_rate: "
                                                 r"checkpoint has 0.003, expected 0.0001"):
        T.train_autoencoder(other, runs.ae)


def _shards(directory):
    out = []
    for path in sorted(glob.glob(os.path.join(directory, "n*_s*.npz"))):
        with np.load(path) as f:
            out.append({k: f[k] for k in f.files})
    return out


def test_collect_extends_without_repeating_seeds(runs):
    offset = TINY.collect.seed_offset
    assert runs.collect_first["shards"] and runs.collect_second["shards"]
    assert runs.collect_third["shards"] == []  # nothing left to collect
    seeds = [list(s["seeds"]) for s in _shards(runs.data)]
    assert sorted(sum(seeds, [])) == list(range(offset, offset + 4))
    assert T.shard_seeds(runs.data, 6) == set(range(offset, offset + 4))
    assert not glob.glob(os.path.join(runs.data, "*.tmp*"))


def _episodes(directory) -> dict:
    """``{seed: {field: array}}``: each recorded episode of a data directory, whatever shard holds it."""
    out = {}
    for shard in _shards(directory):
        for e, seed in enumerate(shard["seeds"].tolist()):
            rows = shard["episode"] == e
            out[seed] = {k: shard[k][rows] for k in ("t", "object_poses", "pusher_pose", "q_values", "valid_mask", "action")}
            out[seed].update({k: shard[k][e] for k in ("success", "steps", "failure", "classes", "obstacle_poses",
                                                        "obstacle_half_extents")})
    return out


def test_a_collect_stopped_after_every_segment_resumes_to_the_same_episodes(runs):
    """Interrupting the lanes between segments, resuming them from their in-flight file and
    starting a trial in a lane another freed changes no episode (oracle: the same seeds
    collected without interruption, the third in a fresh batch of its own, array for array)."""
    calls = runs.cut_calls
    assert len(calls) >= 3 and not calls[-1][0] and all(stopped for stopped, _, _ in calls[:-1])
    assert all(files == ["inflight-n06.npz"] for _, files, _ in calls[:-1]) and calls[-1][1] == []
    steps = [s[0] for _, _, s in calls[:-1]]
    assert all(a != b for a, b in zip(steps, steps[1:]))  # every call ran a segment
    cut, whole = _episodes(runs.cut), _episodes(runs.data)
    offset = TINY.collect.seed_offset
    assert sorted(cut) == [offset, offset + 1, offset + 2]
    for seed in cut:
        assert cut[seed].keys() == whole[seed].keys()
        for key in cut[seed]:
            np.testing.assert_array_equal(cut[seed][key], whole[seed][key], err_msg=f"seed {seed}: {key}")


def test_a_data_set_grows_on_another_engine(runs):
    """The engine is no part of a data set's identity (each shard's meta names its own): the
    C engine's data set, extended on MJX, has nothing left to collect and raises nothing."""
    result = T.collect(dataclasses.replace(TINY.collect, trials=4, batch_trials=2, engine="mjx"), runs.data)
    assert result["shards"] == [] and result["engine"] == "mjx"
    assert {json.loads(str(s["meta"]))["engine"] for s in _shards(runs.data)} == {"mujoco"}


def test_collect_into_a_data_set_of_other_settings_names_the_field(runs):
    other = dataclasses.replace(TINY.collect, planner=M.MCTSConfig(max_iterations=32, num_leaves=8, rollout_depth=2))
    with pytest.raises(Pl.CheckpointError, match=r"collect.json: mismatched data set: planner.max_iterations: "
                                                 r"checkpoint has 64, expected 32"):
        T.collect(other, runs.data)


def test_recorded_transitions_chain_through_the_physics(runs):
    """Every record is a state the planner acted in: the executed action is a* (the highest
    Q of Eq. 10), a-priori valid, and pushing it in MuJoCo gives the next record."""
    shards = _shards(runs.data)
    assert sum(int(s["success"].sum()) for s in shards) >= 1
    meta = json.loads(str(shards[0]["meta"]))
    layout = P.world.Layout(tuple(meta["shapes"]), 1, tuple(meta["workspace"]), (0.01, 0.025))
    world = P.world.cached_world(layout)
    _, push_fn = engines.resolve_engine("mujoco")
    push = jax.jit(jax.vmap(functools.partial(push_fn, world)))
    for s in shards:
        count = len(s["t"])
        assert count == int(s["steps"][s["success"]].sum())
        if count == 0:
            continue
        rows = np.arange(count)
        q, action = s["q_values"], s["action"]
        np.testing.assert_allclose(q[rows, action], q.max(1))
        assert s["valid_mask"][rows, action].all()
        assert ((q >= 0) & (q <= 1)).all()
        e = s["episode"]
        arrays = P.SceneArrays(classes=jnp.asarray(s["classes"][e]), obstacle_poses=jnp.asarray(s["obstacle_poses"][e]),
                               obstacle_half_extents=jnp.asarray(s["obstacle_half_extents"][e]),
                               friction_scale=jnp.ones(s["classes"][e].shape))
        states = P.WorldState(object_poses=jnp.asarray(s["object_poses"]), pusher_pose=jnp.asarray(s["pusher_pose"]))
        nxt, info = push(arrays, states, jnp.asarray(action))
        assert np.asarray(info.valid).all()
        follows = (e[1:] == e[:-1]) & (s["t"][1:] == s["t"][:-1] + 1)
        assert follows.any()
        np.testing.assert_allclose(np.asarray(nxt.object_poses)[:-1][follows], s["object_poses"][1:][follows], atol=1e-5)
        np.testing.assert_allclose(np.asarray(nxt.pusher_pose)[:-1][follows], s["pusher_pose"][1:][follows], atol=1e-5)


def test_targets_normalise_q(runs):
    data = T.load_transitions(runs.data)
    p = data.targets()
    np.testing.assert_allclose(p.sum(1), 1.0, rtol=1e-6)
    np.testing.assert_allclose(p * data.q_values.sum(1, keepdims=True), data.q_values, rtol=1e-5, atol=1e-7)
    assert (data.classes >= 0).all()  # a single cube count: no padding


def test_policy_learns_resumes_and_round_trips(runs):
    first, second = runs.policy_first, runs.policy_second
    assert (first["start_epoch"], first["epochs_done"]) == (1, 2)
    assert (second["start_epoch"], second["epochs_done"]) == (3, 4)
    history = second["history"]
    assert [row["epoch"] for row in history] == [1, 2, 3, 4]
    assert history[-1]["train_loss"] < history[0]["train_loss"]
    assert os.path.exists(os.path.join(runs.policy, "loss.png"))
    rollout, params = Pl.load_policy(runs.policy, expect=TINY.policy.model)
    assert rollout == Pl.LearnedRollout(TINY.policy.model)
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(second["params"])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # best.msgpack holds the epoch of least validation cross-entropy over both calls (the
    # resumed call starts from the first call's best), as float32: the last epoch's weights
    # exactly when that epoch is the best.
    best_epoch = min(history, key=lambda row: row["val_loss"])["epoch"]
    assert second["best_epoch"] == best_epoch and second["best"] == os.path.join(runs.policy, "best.msgpack")
    best_rollout, best_params = Pl.load_policy(second["best"], expect=TINY.policy.model)
    assert best_rollout == rollout
    with open(second["best"], "rb") as f:
        source = flax.serialization.msgpack_restore(f.read())["source"]
    assert source["epoch"] == best_epoch
    assert source["val_loss"] == pytest.approx(history[best_epoch - 1]["val_loss"])
    if best_epoch == 4:
        for a, b in zip(jax.tree.leaves(best_params), jax.tree.leaves(params)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # The encoder in the policy checkpoint is the frozen autoencoder's.
    _, encoder = T.load_encoder(runs.ae)
    for a, b in zip(jax.tree.leaves(params.encoder), jax.tree.leaves(encoder)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_policy_beats_the_uniform_policy_on_held_out_states(runs, tmp_path):
    """On the recorded states relabelled with targets that are a function of the state (all of
    Q on the lowest-index valid action), the tiny policy's validation cross-entropy falls below
    the uniform policy's, ln |valid actions|, on states it never trained on.

    The rows and layout are the recorded set's: the run compiles nothing new."""
    from pushsort_jax.training import policy_stage

    data = str(tmp_path / "data")
    os.makedirs(data)
    for path, shard in zip(sorted(glob.glob(os.path.join(runs.data, "n*_s*.npz"))), _shards(runs.data)):
        kept = np.maximum(shard["q_values"], 0).sum(1) > 0  # the recorded set's rows: no new shapes
        first = np.argmax(shard["valid_mask"], axis=1)
        shard["q_values"] = np.where(kept[:, None], np.eye(P.NUM_ACTIONS)[first], 0.0).astype(np.float32)
        # One episode per transition, so that the split holds out states, not only whole episodes.
        e = shard["episode"]
        for name in ("seeds", "success", "steps", "failure", "classes", "obstacle_poses", "obstacle_half_extents"):
            shard[name] = shard[name][e]
        shard["episode"] = np.arange(len(e), dtype=e.dtype)
        np.savez(os.path.join(data, os.path.basename(path)), **shard)
    misses = policy_stage._policy_program.cache_info().misses
    result = T.train_policy(dataclasses.replace(TINY.policy, epochs=POLICY_EPOCHS), data, runs.ae, str(tmp_path / "p"))
    assert policy_stage._policy_program.cache_info().misses == misses
    # The baseline is ln |V| on the held-out rows (oracle: the valid masks themselves).
    loaded = T.load_transitions(data)
    _, val = policy_stage.split_episodes(loaded.episode, TINY.policy.val_fraction, TINY.policy.seed)
    assert len(val) >= 2 and result["val_transitions"] == len(val)
    last = result["history"][-1]
    assert last["baseline_val_loss"] == pytest.approx(np.log(loaded.valid_mask[val].sum(1)).mean(), rel=1e-5)
    # One-hot targets: their entropy, the floor, is 0; a random valid action is Q's best once in |V|.
    assert last["floor_val_loss"] == pytest.approx(0.0, abs=1e-6)
    assert last["chance_val_agreement"] == pytest.approx((1.0 / loaded.valid_mask[val].sum(1)).mean(), rel=1e-5)
    assert last["val_loss"] < last["baseline_val_loss"], result["history"]


POLICY_EPOCHS = 20


def test_policy_on_an_encoder_of_another_image_size_names_the_field(runs, tmp_path):
    model = dataclasses.replace(TINY.policy.model, autoencoder=Pl.AutoencoderConfig(image_size=32, latent_size=16, widths=(8,)))
    with pytest.raises(Pl.CheckpointError, match=r"ae/config.json: mismatched checkpoint: image_size: checkpoint has 64, "
                                                 r"expected 32"):
        T.train_policy(dataclasses.replace(TINY.policy, model=model), runs.data, runs.ae, str(tmp_path / "p"))


def test_learned_policy_plans_in_the_closed_loop(runs):
    """`load_policy` output drives the rollouts of a vmapped batch of episodes."""
    rollout, params = Pl.load_policy(runs.policy)
    shards = _shards(runs.data)
    meta = json.loads(str(shards[0]["meta"]))
    world = P.world.cached_world(P.world.Layout(tuple(meta["shapes"]), 1, tuple(meta["workspace"]), (0.01, 0.025)))
    _, push_fn = engines.resolve_engine("mujoco")
    problem = E.Problem(world=world, num_classes=2, eps=0.05, plan_push=push_fn)
    config = E.PlannerConfig(planner=M.MCTSConfig(max_iterations=8, num_leaves=4, rollout_depth=2), max_steps=2,
                             rollout_policy=rollout)
    # The initial states of two recorded episodes.
    starts = [(s, np.nonzero(s["t"] == 0)[0]) for s in shards]
    rows = [(s, i) for s, idx in starts for i in idx][:2]
    stack = lambda xs: jnp.asarray(np.stack(xs))
    arrays = P.SceneArrays(classes=stack([s["classes"][s["episode"][i]] for s, i in rows]),
                           obstacle_poses=stack([s["obstacle_poses"][s["episode"][i]] for s, i in rows]),
                           obstacle_half_extents=stack([s["obstacle_half_extents"][s["episode"][i]] for s, i in rows]),
                           friction_scale=jnp.ones((len(rows), world.num_objects)))
    states = P.WorldState(object_poses=stack([s["object_poses"][i] for s, i in rows]),
                          pusher_pose=stack([s["pusher_pose"][i] for s, i in rows]))
    keys = jax.random.split(jax.random.key(0), len(rows))
    run = jax.jit(jax.vmap(functools.partial(E.run_episode, problem, config), in_axes=(0, 0, 0, None, None)))
    out = run(arrays, states, keys, None, params)
    steps = np.asarray(out.step)
    assert (steps >= 1).any()
    q = np.asarray(out.q_values)
    assert ((q >= 0) & (q <= 1)).all() and np.isfinite(q).all()
    for b in range(len(steps)):
        assert (np.asarray(out.actions)[b, :steps[b]] >= 0).all()
    # The policy is what chose the rollout actions: one that ranks the actions in a fixed order
    # (the lowest-index valid one always) plans otherwise than uniform rollouts of the same keys
    # (zero logits, as `mcts.uniform_rollout_policy`'s). The weights are an argument: the three
    # batches run in the one compiled loop.
    ranked = jax.device_get(run(arrays, states, keys, None, ranking_policy(params)))
    uniform = jax.device_get(run(arrays, states, keys, None, fixed_logits_policy(params, np.zeros(P.NUM_ACTIONS))))
    assert not np.array_equal(np.asarray(ranked.q_values), np.asarray(uniform.q_values))
    assert not np.array_equal(np.asarray(ranked.q_values), q)  # and the weights are what it reads


# ----------------------------------------------------------------------------------------
# The CLI


@pytest.mark.parametrize("argv, flag", [
    (["autoencoder", "--epochs", "0"], "--epochs"),
    (["autoencoder", "--lr", "-1"], "--lr"),
    (["collect", "--trials", "x"], "--trials"),
    (["collect", "--engine", "bullet"], "--engine"),
    (["policy", "--batch-size", "0", "--data", "d", "--encoder", "e"], "--batch-size"),
    (["autoencoder", "--preset", "huge"], "--preset"),
    (["autoencoder", "--time-budget", "0"], "--time-budget"),
])
def test_bad_flags_get_one_line_errors_naming_the_flag(argv, flag, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        train_cli.main(["train", *argv, "--out", str(tmp_path)])
    assert exit_info.value.code == 2
    error = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(error) == 1 and flag in error[0]


def test_cli_reports_a_missing_encoder_in_one_line(runs, tmp_path, capsys):
    missing = str(tmp_path / "no_encoder")
    code = train_cli.main(["train", "policy", "--preset", "tiny", "--data", runs.data, "--encoder", missing,
                           "--out", str(tmp_path / "p")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and missing in err[0] and "no such checkpoint directory" in err[0]


def test_cli_resume_of_a_finished_run_does_nothing(runs, capsys):
    code = train_cli.main(["train", "autoencoder", "--preset", "tiny", "--epochs", "3", "--out", runs.ae])
    out = capsys.readouterr().out
    assert code == 0 and "already holds 3 epochs" in out


def test_train_all_chains_the_three_stages_and_stops_when_the_budget_runs_out(tmp_path, monkeypatch, capsys):
    """`pushsort train all` is wiring only (the stages are tested for real above): order, dirs, early stop."""
    from pushsort_jax import cli

    calls = []
    stop = {"collect": False}
    monkeypatch.setattr(T, "train_autoencoder", lambda c, out, time_budget=None: calls.append(("ae", out)) or
                        dict(stopped_early=False, epochs_done=c.epochs))
    monkeypatch.setattr(T, "collect", lambda c, out, time_budget=None: calls.append(("collect", out)) or
                        dict(stopped_early=stop["collect"]))
    monkeypatch.setattr(T, "train_policy", lambda c, data, enc, out, time_budget=None: calls.append(("policy", data, enc, out))
                        or dict(epochs_done=c.epochs))
    root = str(tmp_path)
    assert cli.main(["train", "all", "--preset", "tiny", "--out", root]) == 0
    assert calls == [("ae", f"{root}/ae"), ("collect", f"{root}/data"), ("policy", f"{root}/data", f"{root}/ae", f"{root}/policy")]
    assert f"pushsort solve --policy {root}/policy" in capsys.readouterr().out
    calls.clear()
    stop["collect"] = True
    assert cli.main(["train", "all", "--preset", "tiny", "--out", root, "--time-budget", "5"]) == 0
    assert [c[0] for c in calls] == ["ae", "collect"]
    assert "ran out in the collect stage" in capsys.readouterr().out


def test_the_linear_probe_study_fits_its_training_states_between_its_yardsticks(runs):
    """studies/policy_data/linear_probe.py: the targets' entropy is the floor (oracle: uniform
    targets over k valid actions have entropy ln k, one-hot ones 0), and on the tiny run the
    probe fits its training states below the uniform policy and no lower than that floor."""
    from pushsort_jax.studies.policy_data import linear_probe

    targets = np.array([[0.5, 0.5, 0.0], [0.0, 1.0, 0.0], [1 / 3, 1 / 3, 1 / 3]])
    valid = np.array([[True, True, False], [True, True, True], [True, True, True]])
    np.testing.assert_allclose(linear_probe.entropy(targets, valid), [np.log(2), 0.0, np.log(3)], rtol=1e-6)
    out = linear_probe.main(["--data", runs.data, "--encoder", runs.ae, "--preset", "tiny", "--folds", "2",
                             "--holdout", "1", "--l2", "0", "--steps", "200", "--lr", "1e-2"])
    (row,) = out["rows"]
    data = T.load_transitions(runs.data)
    episodes = np.unique(data.episode)
    assert out["episodes"] == len(episodes)
    assert row["train_ce"] < row["train_uniform"], row  # the probe learned its training states
    # The held-out yardsticks, recomputed from the same folds (the study's seed 0, 2 folds of 1 episode):
    # ln |V|, the targets' entropy and a random valid action's chance of being one of Q's best.
    rng = np.random.default_rng(0)
    folds = [set(rng.choice(episodes, 1, replace=False).tolist()) for _ in range(2)]
    targets, valid = data.targets(), data.valid_mask
    uniform, floor, chance = [], [], []
    for held in folds:
        t, v = targets[np.isin(data.episode, list(held))], valid[np.isin(data.episode, list(held))]
        uniform.append(np.log(v.sum(-1)).mean())
        floor.append(np.mean([-sum(p * np.log(p) for p in ti[vi] if p > 0) for ti, vi in zip(t, v)]))
        chance.append(np.mean([(ti[vi] >= ti[vi].max() - 1e-6).sum() / vi.sum() for ti, vi in zip(t, v)]))
    np.testing.assert_allclose([row["val_uniform"], row["val_floor"], row["val_chance"]],
                               [np.mean(uniform), np.mean(floor), np.mean(chance)], rtol=1e-5)
    assert np.isfinite(row["val_ce"]) and row["val_floor"] - 1e-6 <= row["val_ce"], row


def test_collect_on_an_engine_pair_executes_each_push_in_the_second(tmp_path):
    """``engine="mujoco+box2d"`` (`engines.resolve_pair`): the search plans in MuJoCo C and every chosen
    push executes in Box2D, so a recorded state is Box2D's push of the state before it; on the pushes
    where the two engines part, it is not C's. The shard names the pair."""
    from pushsort_jax import scene as scene_lib, world as world_lib
    from pushsort_jax.engines import box2d, mujoco_c
    from pushsort_jax.training import data as D

    config = dataclasses.replace(TINY.collect, trials=1, batch_trials=1, segment_actions=8, max_steps=8,
                                 solved_only=False, engine="mujoco+box2d")
    result = T.collect(config, str(tmp_path))
    (shard,) = _shards(str(tmp_path))
    assert result["engine"] == json.loads(str(shard["meta"]))["engine"] == "mujoco+box2d"
    spec = scene_lib.sample_scene(D._scene_distribution(config, 6), seed=int(shard["seeds"][0]))
    world = world_lib.cached_world(world_lib.Layout.of(spec))
    arrays = world_lib.scene_arrays(spec)
    parted = 0
    for row in range(len(shard["t"]) - 1):
        assert shard["t"][row + 1] == shard["t"][row] + 1
        before = world_lib.WorldState(object_poses=jnp.asarray(shard["object_poses"][row]),
                                      pusher_pose=jnp.asarray(shard["pusher_pose"][row]))
        action = jnp.int32(shard["action"][row])
        recorded = shard["object_poses"][row + 1]
        np.testing.assert_allclose(box2d.push(world, arrays, before, action)[0].object_poses, recorded, atol=1e-5)
        parted += not np.allclose(mujoco_c.push(world, arrays, before, action)[0].object_poses, recorded, atol=1e-4)
    assert parted  # some push of the episode moved objects, and C would have moved them otherwise
