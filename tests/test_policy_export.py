"""Exported and shipped learned rollout policies (Sec. V-D): one file, reduced precision, by name.

A tiny policy (64 px images, two blocks of width 8) stands in for the paper's; its logits on
rendered states come from one module-level jitted function, compiled once for every dtype.
"""

import json
import math
import os
import shutil
import subprocess
import sys
import zipfile

import chex
import flax.serialization
import flax.traverse_util
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import pushsort_jax as P
from pushsort_jax import cli, evaluate, experiment, train_cli
from pushsort_jax import episode as E
from pushsort_jax import mcts as M
from pushsort_jax import policy as Pl
from pushsort_jax import scene as S
from pushsort_jax.evaluate import trials as trials_lib

from conftest import fixed_logits_policy, grid_scene, ranking_policy

TINY_AE = Pl.AutoencoderConfig(image_size=64, latent_size=16, widths=(8, 16))
TINY = Pl.PolicyConfig(autoencoder=TINY_AE, stage_sizes=(1, 1), width=8)
# Unit roundoff of each storage dtype: a weight comes back within this relative error.
ROUNDOFF = {"float32": 0.0, "bfloat16": 2.0**-8, "float16": 2.0**-11}

key = lambda seed: jax.random.key(seed, impl="rbg")  # RBG: XLA:CPU compiles threefry initialisers slowly


LAYOUT = P.world.Layout.of(grid_scene())


@jax.jit
@chex.assert_max_traces(n=1)
def batch_logits(params, arrays, states):
    """``[B, A]`` logits of pi_roll on B rendered states (render -> encode -> ResNet), one trial each."""
    return jax.vmap(lambda a, s: Pl.state_logits(TINY, params, LAYOUT, a, s))(arrays, states)


@pytest.fixture(scope="module")
def params():
    """Tiny weights whose every block and batch norm matters: non-zero residual scales, random statistics."""
    network, stats = jax.jit(Pl.init_policy_network, static_argnums=0)(TINY, key(3))
    rng = np.random.default_rng(4)
    stats = jax.tree_util.tree_map_with_path(
        lambda path, x: jnp.asarray(rng.uniform(0.5, 2.0, x.shape) if "var" in str(path[-1]) else rng.normal(size=x.shape),
                                    jnp.float32), stats)
    network = jax.tree_util.tree_map_with_path(lambda path, x: x + 0.5 if "scale" in str(path[-1]) else x, network)
    encoder = jax.jit(Pl.init_autoencoder, static_argnums=0)(TINY_AE, key(5))["encoder"]
    return Pl.PolicyParams(encoder=encoder, network=network, batch_stats=stats)


@pytest.fixture(scope="module")
def states():
    """16 states of 4 scenes (4 displaced copies each): per-state ``arrays`` and ``states``."""
    rng = np.random.default_rng(8)
    arrays, states = [], []
    for k in range(4):
        spec = grid_scene(seed=k)
        for _ in range(4):
            arrays.append(P.scene_arrays(spec))
            poses = spec.object_poses + rng.normal(0, [0.01, 0.01, 0.5], spec.object_poses.shape)
            pusher = np.asarray(spec.pusher.pose) + rng.normal(0, [0.02, 0.02, 1.0], 3)
            states.append(P.WorldState(object_poses=jnp.asarray(poses, jnp.float32),
                                       pusher_pose=jnp.asarray(pusher, jnp.float32)))
    stack = lambda trees: jax.tree.map(lambda *x: jnp.stack(x), *trees)
    return stack(arrays), stack(states)


@pytest.fixture(scope="module")
def exported(tmp_path_factory, params):
    """The tiny policy exported in every dtype: ``{dtype: path}``."""
    root = tmp_path_factory.mktemp("exported")
    return {dtype: Pl.export_policy((Pl.LearnedRollout(TINY), params), str(root / f"tiny_{dtype}.msgpack"),
                                    dtype=dtype)["path"] for dtype in Pl.EXPORT_DTYPES}


def read_raw(path):
    with open(path, "rb") as f:
        return flax.serialization.msgpack_restore(f.read())


def write_raw(path, payload):
    with open(path, "wb") as f:
        f.write(flax.serialization.msgpack_serialize(payload))


# ----------------------------------------------------------------------------------------
# Round trips


@pytest.mark.parametrize("dtype", list(Pl.EXPORT_DTYPES))
def test_round_trip_rounds_every_weight_once_and_keeps_the_logits(dtype, exported, params, states):
    rollout, loaded = Pl.load_policy(exported[dtype])
    assert rollout == Pl.LearnedRollout(TINY)
    assert jax.tree.structure(loaded) == jax.tree.structure(params)
    storage = Pl.EXPORT_DTYPES[dtype]
    # Oracle: numpy's round-to-nearest into the storage dtype, widened back to float32.
    for got, original in zip(jax.tree.leaves(loaded), jax.tree.leaves(params)):
        assert got.dtype == jnp.float32
        np.testing.assert_array_equal(np.asarray(got), np.asarray(original).astype(storage).astype(np.float32))
    reference = np.asarray(batch_logits(params, *states))
    logits = np.asarray(batch_logits(loaded, *states))
    assert np.isfinite(reference).all() and np.ptp(reference, axis=-1).min() > 1e-3
    if dtype == "float32":
        np.testing.assert_array_equal(logits, reference)
    else:
        # A network of relative weight error u: logit error a small multiple of u times their scale.
        scale = np.abs(reference).max()
        assert np.abs(logits - reference).max() <= 16 * ROUNDOFF[dtype] * scale
        assert np.abs(logits - reference).max() > 0  # the rounding did happen


def test_file_holds_the_planners_weights_only_in_its_dtype(exported, params):
    for dtype, path in exported.items():
        raw = read_raw(path)
        assert raw["kind"] == Pl.EXPORT_KIND and raw["format"] == Pl.EXPORT_FORMAT and raw["dtype"] == dtype
        assert Pl.policy_config_from_dict(raw["config"]) == TINY
        assert set(raw["params"]) == set(Pl.POLICY_PARTS)
        leaves = jax.tree.leaves(raw["params"])
        assert {leaf.dtype for leaf in leaves} == {Pl.EXPORT_DTYPES[dtype]}
        assert Pl.count_parameters(leaves) == Pl.count_parameters(params)
    # bfloat16 and float16 halve the file: it is the arrays, not the header.
    sizes = {dtype: os.path.getsize(path) for dtype, path in exported.items()}
    assert sizes["bfloat16"] < 0.55 * sizes["float32"] and sizes["float16"] < 0.55 * sizes["float32"]


def _write_run_with_optimizer(directory, params):
    """A policy run directory as `training.train_policy` writes it: weights and AdamW state."""
    opt_state = optax.adamw(1e-3).init(params.network)
    store = Pl.Checkpointer(str(directory), "policy", dict(model=Pl.config_to_dict(TINY)))
    store.save(3, dict(encoder=params.encoder, network=params.network, batch_stats=params.batch_stats,
                       opt_state=opt_state), dict(epoch=3, history=[dict(epoch=3, val_loss=1.25)]))
    store.close()
    return str(directory), opt_state


def test_cli_exports_a_run_without_its_optimizer_state(tmp_path, params, capsys):
    run, opt_state = _write_run_with_optimizer(tmp_path / "run", params)
    assert Pl.count_parameters(opt_state) > Pl.count_parameters(params.network)  # Adam: two moments per weight
    out = str(tmp_path / "ship" / "learned.msgpack")
    assert train_cli.main(["train", "export", "--run", run, "--out", out]) == 0
    printed = capsys.readouterr().out
    assert f"wrote {out}" in printed and "float16" in printed and "epoch 3" in printed
    raw = read_raw(out)
    assert set(raw["params"]) == set(Pl.POLICY_PARTS)
    names = flax.traverse_util.flatten_dict(raw["params"], sep="/")
    assert not [n for n in names if "opt" in n or n.endswith(("/mu", "/nu"))]
    assert Pl.count_parameters(list(names.values())) == Pl.count_parameters(params)
    assert raw["source"]["epoch"] == 3 and raw["source"]["last_epoch"]["val_loss"] == 1.25
    _, loaded = Pl.load_policy(out)
    for got, original in zip(jax.tree.leaves(loaded), jax.tree.leaves(params)):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(original).astype(np.float16).astype(np.float32))
    # An exported file exports again, at another dtype.
    again = str(tmp_path / "again.msgpack")
    assert train_cli.main(["train", "export", "--run", out, "--out", again, "--dtype", "float32"]) == 0
    for got, original in zip(jax.tree.leaves(Pl.load_policy(again)[1]), jax.tree.leaves(loaded)):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(original))


@pytest.mark.parametrize("argv, flag", [
    (["--dtype", "int8"], "--dtype"),
    (["--run", "/no/such/run"], "--run"),
])
def test_cli_export_errors_are_one_line_naming_the_flag(argv, flag, tmp_path, exported, capsys):
    args = dict(zip(["--run", "--out"], [exported["float32"], str(tmp_path / "x.msgpack")]))
    args.update(dict(zip(argv[::2], argv[1::2])))
    code = train_cli.main(["train", "export", *[item for pair in args.items() for item in pair]])
    assert code == 2
    error = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(error) == 1 and flag in error[0], error
    assert not os.path.exists(tmp_path / "x.msgpack")


def test_float16_overflow_is_named_not_exported(params, tmp_path):
    network = jax.tree_util.tree_map_with_path(
        lambda path, x: x.at[0].set(1e5) if jax.tree_util.keystr(path) == "['Dense_0']['bias']" else x, params.network)
    big = Pl.PolicyParams(encoder=params.encoder, network=network, batch_stats=params.batch_stats)
    path = str(tmp_path / "big.msgpack")
    with pytest.raises(ValueError, match=r"dtype: array network/Dense_0/bias reaches 1e\+05, beyond float16"):
        Pl.export_policy((Pl.LearnedRollout(TINY), big), path, dtype="float16")
    assert not os.path.exists(path)
    Pl.export_policy((Pl.LearnedRollout(TINY), big), path, dtype="bfloat16")  # bfloat16 has float32's range


# ----------------------------------------------------------------------------------------
# Mismatches: one CheckpointError naming the file and the field


def _tampered(exported, tmp_path, change):
    raw = read_raw(exported["bfloat16"])
    change(raw)
    path = str(tmp_path / "tampered.msgpack")
    write_raw(path, raw)
    return path


def test_wrong_image_size_is_named(exported):
    expect = Pl.PolicyConfig(autoencoder=Pl.AutoencoderConfig(image_size=128, latent_size=16, widths=(8, 16, 16)),
                             stage_sizes=(1, 1), width=8)
    with pytest.raises(Pl.CheckpointError, match=r"tiny_bfloat16.msgpack: mismatched checkpoint: "
                                                 r"autoencoder.image_size: checkpoint has 64, expected 128"):
        Pl.load_policy(exported["bfloat16"], expect=expect)


def test_wrong_action_count_is_named(exported, tmp_path):
    path = _tampered(exported, tmp_path, lambda raw: raw["config"].update(num_actions=8))
    with pytest.raises(Pl.CheckpointError, match=r"tampered.msgpack: mismatched checkpoint: num_actions is 8, "
                                                 r"the world has 10 actions"):
        Pl.load_policy(path)


def test_wrong_architecture_is_named(exported, tmp_path):
    with pytest.raises(Pl.CheckpointError, match=r"mismatched checkpoint: width: checkpoint has 8, expected 16"):
        Pl.load_policy(exported["bfloat16"], expect=Pl.PolicyConfig(autoencoder=TINY_AE, stage_sizes=(1, 1), width=16))
    # The config claims a wider network than the arrays hold: the array and both shapes are named.
    path = _tampered(exported, tmp_path, lambda raw: raw["config"].update(width=16))
    with pytest.raises(Pl.CheckpointError, match=r"tampered.msgpack: mismatched checkpoint: array network/\S+ has "
                                                 r"shape \(.*\), the expected architecture needs"):
        Pl.load_policy(path)


def test_optimizer_state_in_a_file_is_refused(exported, tmp_path):
    path = _tampered(exported, tmp_path, lambda raw: raw["params"].update(opt_state={"mu": np.zeros(3, jnp.bfloat16)}))
    with pytest.raises(Pl.CheckpointError, match=r"unexpected parts \['opt_state'\]"):
        Pl.load_policy(path)


def test_damaged_or_foreign_files_are_named(exported, tmp_path):
    truncated = str(tmp_path / "truncated.msgpack")
    with open(exported["bfloat16"], "rb") as f:
        data = f.read()
    with open(truncated, "wb") as f:
        f.write(data[: len(data) // 2])
    with pytest.raises(Pl.CheckpointError, match="truncated.msgpack: unreadable or truncated policy file"):
        Pl.load_policy(truncated)
    foreign = str(tmp_path / "foreign.msgpack")
    write_raw(foreign, {"weights": np.zeros(3, np.float32)})
    with pytest.raises(Pl.CheckpointError, match="foreign.msgpack: not a policy file"):
        Pl.load_policy(foreign)
    future = _tampered(exported, tmp_path, lambda raw: raw.update(format=Pl.EXPORT_FORMAT + 1))
    with pytest.raises(Pl.CheckpointError, match=f"format {Pl.EXPORT_FORMAT + 1}, this code reads {Pl.EXPORT_FORMAT}"):
        Pl.load_policy(future)


# ----------------------------------------------------------------------------------------
# Shipped names


def _policies_dir(monkeypatch, directory, learned=None) -> str:
    """Swap the package's policies directory for ``directory``, holding a copy of ``learned`` as
    "learned" (None: no file). Returns the directory."""
    directory.mkdir()
    if learned is not None:
        shutil.copy(learned, directory / "learned.msgpack")
    monkeypatch.setattr(Pl, "shipped_policy_dir", lambda: str(directory))
    return str(directory)


@pytest.fixture
def none_shipped(monkeypatch, tmp_path):
    """A package whose policies directory holds no file (a checkout before one was trained)."""
    return _policies_dir(monkeypatch, tmp_path / "no_policies")


def test_learned_without_a_shipped_file_says_how_to_make_one(none_shipped):
    with pytest.raises(Pl.CheckpointError) as error:
        Pl.load_policy("learned")
    message = str(error.value)
    assert message.startswith("'learned': no trained policy ships with pushsort_jax")
    assert "pushsort train all --preset full --out runs/full" in message
    assert "pushsort train export --run runs/full/policy --out pushsort_jax/policies/learned.msgpack" in message


def test_learned_without_a_shipped_file_stops_solve_and_eval_before_planning(none_shipped, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["solve", "--objects", "4", "--policy", "learned", "--engine", "mujoco", "--out", str(tmp_path / "s")])
    assert exit_info.value.code == 2
    error = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(error) == 1 and "--policy: 'learned': no trained policy ships" in error[0], error
    method = experiment.Method("Ours-learned", E.PlannerConfig(planner=M.MCTSConfig(max_iterations=4)), policy="learned")
    with pytest.raises(Pl.CheckpointError, match="no trained policy ships"):
        trials_lib.method_config(method)
    exp = experiment.Experiment("learned", "no policy ships", tasks=(experiment.Task("4 objs", S.SceneDistribution(
        num_objects=4, num_classes=2)),), methods=(method,), trials=1)
    with pytest.raises(ValueError, match="method 'Ours-learned': policy: 'learned': no trained policy ships"):
        evaluate.run(exp, str(tmp_path / "e"), engine="mujoco", progress=False)


def test_the_package_ships_a_trained_policy_of_the_papers_architecture():
    """pushsort_jax/policies/learned.msgpack: the paper's network (256 px images, ResNet-18, 10
    actions) in float16 under 25 MB, trained (it records the training run's best epoch and its
    validation loss, under the uniform policy's), with finite weights."""
    kind, path = Pl.resolve_policy("learned")
    assert kind == "file" and os.path.getsize(path) <= 25e6
    config, params, source = Pl._read_policy("learned", Pl.PolicyConfig())
    assert config == Pl.PolicyConfig()
    with open(path, "rb") as f:
        stored = flax.serialization.msgpack_restore(f.read())
    dtypes = {np.asarray(x).dtype for x in flax.traverse_util.flatten_dict(stored["params"]).values()}
    assert dtypes == {np.dtype("float16")}, dtypes
    assert source["selected_by"] == "least val_loss" and source["val_loss"] < math.log(config.num_actions)
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(params))


@pytest.fixture
def shipped(monkeypatch, tmp_path, exported):
    """The tiny float16 export, shipped as "learned" (the package directory swapped for a temporary one)."""
    return os.path.join(_policies_dir(monkeypatch, tmp_path / "policies", exported["float16"]), "learned.msgpack")


def test_shipped_name_wins_over_a_directory_of_that_name(shipped, tmp_path, monkeypatch):
    (tmp_path / "learned").mkdir()
    monkeypatch.chdir(tmp_path)
    assert Pl.resolve_policy("learned") == ("file", shipped)
    assert Pl.resolve_policy("./learned") == ("run", "./learned")


def test_solve_plans_with_the_shipped_policy(shipped, params, tmp_path, capsys, monkeypatch):
    """``pushsort solve --policy learned``: resolution, float16 file, float32 weights, a few MCTS
    iterations; the shipped weights are what chose the rollout actions."""
    carries, solve = [], E.solve

    def recording_solve(*args, **kwargs):
        result, carry = solve(*args, **kwargs)
        carries.append(carry)
        return result, carry

    monkeypatch.setattr(E, "solve", recording_solve)

    def run(name):
        return cli.main(["solve", "--objects", "5", "--iterations", "8", "--leaves", "4", "--depth", "2",
                         "--max-steps", "2", "--engine", "mujoco", "--policy", "learned", "--out", str(tmp_path / name)])

    code = run("solve")
    result = json.loads((tmp_path / "solve" / "result.json").read_text())
    assert code == (0 if result["success"] else 1)
    assert "rollout policy learned" in capsys.readouterr().out
    assert result["config"]["rollout_policy"]["__type__"] == "LearnedRollout"
    assert result["config"]["rollout_policy"]["config"]["width"] == TINY.width
    assert 1 <= result["steps"] <= 2 and np.isfinite(result["final_reward"])
    # The same scene and keys with other shipped weights (float16-exact): one that always ranks
    # the lowest-index valid action first, and one of zero logits, i.e. uniform rollouts. The
    # ranking plans otherwise than both; the loop compiled once for all three files.
    misses = E._solve_programs.cache_info().misses
    for name, weights in (("ranked", ranking_policy(params)), ("uniform", fixed_logits_policy(params, np.zeros(10)))):
        Pl.export_policy((Pl.LearnedRollout(TINY), weights), shipped, dtype="float16")
        run(name)
    assert E._solve_programs.cache_info().misses == misses
    learned, ranked, uniform = (np.asarray(c.q_values) for c in carries)
    assert np.isfinite(ranked).all() and not np.array_equal(ranked, uniform)
    assert not np.array_equal(ranked, learned)  # and the file's weights are what the planner reads


# ----------------------------------------------------------------------------------------
# Packaging


def test_wheel_ships_a_policy_file_put_in_the_package(tmp_path, exported):
    """pyproject.toml declares pushsort_jax/policies/*.msgpack as package data (setuptools drops undeclared files)."""
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(os.path.join(repo, name), src / name)
    for name in ("pushsort_jax", "configs", "studies"):  # the studies' results do not ship: not copied
        shutil.copytree(os.path.join(repo, name), src / name, ignore=shutil.ignore_patterns(
            "__pycache__", "*.msgpack", "eval_*", "failures_*", "*.json", "*.jsonl", "*.png", "*.npz"))
    shutil.copy(exported["bfloat16"], src / "pushsort_jax" / "policies" / "learned.msgpack")
    script = "import sys; from setuptools import build_meta; print(build_meta.build_wheel(sys.argv[1]))"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run([sys.executable, "-c", script, str(tmp_path / "dist")], cwd=src, env=env,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    wheel = tmp_path / "dist" / proc.stdout.strip().splitlines()[-1]
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        assert {"pushsort_jax/policies/__init__.py", "pushsort_jax/policies/learned.msgpack"} <= names
        assert archive.read("pushsort_jax/policies/learned.msgpack") == open(exported["bfloat16"], "rb").read()


def test_config_hash_covers_the_policy_files_bytes(exported, tmp_path):
    """A method planning with "learned" or a file gets new results when the weights change."""
    path = tmp_path / "policy.msgpack"
    task = experiment.Task("4 objs", S.SceneDistribution(num_objects=4, num_classes=2))

    def digest(policy):
        method = experiment.Method("Ours-learned", E.PlannerConfig(), policy=policy)
        return experiment.Experiment("h", "hash", tasks=(task,), methods=(method,), trials=1).digest("mujoco")

    shutil.copy(exported["float16"], path)
    first = digest(str(path))
    assert digest(str(path)) == first
    shutil.copy(exported["float32"], path)  # same path and config, other bytes
    assert digest(str(path)) != first
    # Without a policy file the payload has no weights entry: configs keep their old hash.
    assert "policy_weights" not in json.dumps(experiment._policy_file_hashes(
        (experiment.Method("Ours", E.PlannerConfig()),)))
