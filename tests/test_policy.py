"""The policy networks, the planner adapter and checkpoints (Sec. V-D, Fig. 3-4)."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pushsort_jax as P
from pushsort_jax import files
from pushsort_jax import policy as Pl

from conftest import grid_scene

TINY_AE = Pl.AutoencoderConfig(image_size=64, latent_size=16, widths=(8, 16))
TINY = Pl.PolicyConfig(autoencoder=TINY_AE, stage_sizes=(1, 1), width=8)

# torchvision's resnet18() (3 input channels, 1000 classes): the paper's 11.69M.
REFERENCE_RESNET18_PARAMETERS = 11_689_512

# Compiled once per module (eager flax runs op by op); RBG keys, since XLA:CPU compiles
# threefry initialisers several times slower (see training.KEY_IMPL).
key = lambda seed: jax.random.key(seed, impl="rbg")
init_autoencoder = jax.jit(Pl.init_autoencoder, static_argnums=0)
init_policy_network = jax.jit(Pl.init_policy_network, static_argnums=0)


def test_resnet18_has_the_reference_parameter_count():
    """Our ResNet-18 is the reference one plus x_R: 4 input planes and 4 classifier inputs."""
    with_1000_classes = Pl.abstract_policy_params(Pl.PolicyConfig(num_actions=1000))
    pose_extras = 7 * 7 * Pl.POSE_FEATURES * 64 + Pl.POSE_FEATURES * 1000
    assert Pl.count_parameters(with_1000_classes.network) - pose_extras == REFERENCE_RESNET18_PARAMETERS
    paper = Pl.abstract_policy_params(Pl.PolicyConfig())
    assert Pl.count_parameters(paper.network) == REFERENCE_RESNET18_PARAMETERS - 1000 * 513 + 10 * 517 + 7 * 7 * 4 * 64


def test_encoder_maps_256_images_to_32x32x3():
    config = Pl.AutoencoderConfig()
    params = jax.eval_shape(lambda k: Pl.init_autoencoder(config, k), jax.random.key(0))
    recon, code = jax.eval_shape(lambda p, x: Pl.Autoencoder(config).apply({"params": p}, x), params,
                                 jax.ShapeDtypeStruct((2, 256, 256, 3), jnp.float32))
    assert code.shape == (2, 32, 32, 3) and recon.shape == (2, 256, 256, 3)


@pytest.mark.parametrize("kwargs, field", [
    (dict(image_size=100), "image_size"), (dict(widths=(8,)), "widths"), (dict(latent_size=0), "latent_size")])
def test_autoencoder_config_errors_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        Pl.AutoencoderConfig(**{**dict(image_size=64, latent_size=16, widths=(8, 16)), **kwargs})


@pytest.mark.parametrize("kwargs, field", [(dict(stem="vgg"), "stem"), (dict(num_actions=1), "num_actions"),
                                           (dict(stage_sizes=()), "stage_sizes")])
def test_policy_config_errors_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        Pl.PolicyConfig(**kwargs)


@pytest.fixture(scope="module")
def params():
    """Tiny policy weights with non-trivial batch-norm statistics."""
    network, stats = init_policy_network(TINY, key(3))
    rng = np.random.default_rng(4)
    stats = jax.tree_util.tree_map_with_path(
        lambda path, x: jnp.asarray(rng.uniform(0.5, 2.0, x.shape) if "var" in str(path[-1]) else rng.normal(size=x.shape),
                                    jnp.float32), stats)
    # Non-zero residual scales, so every block contributes.
    network = jax.tree_util.tree_map_with_path(
        lambda path, x: x + 0.5 if "scale" in str(path[-1]) else x, network)
    encoder = init_autoencoder(TINY_AE, key(5))["encoder"]
    return Pl.PolicyParams(encoder=encoder, network=network, batch_stats=stats)


def test_batch_norm_runs_on_running_averages(params):
    """Inference logits of a batch are the per-example logits: no coupling across the batch."""
    rng = np.random.default_rng(6)
    latents = jnp.asarray(rng.uniform(size=(5, 16, 16, 3)), jnp.float32)
    poses = jnp.asarray(rng.normal(size=(5, Pl.POSE_FEATURES)), jnp.float32)
    batch = jax.jit(lambda l, p: Pl.network_logits(TINY, params, l, p))(latents, poses)
    one = jax.jit(lambda l, p: Pl.network_logits(TINY, params, l[None], p[None])[0])
    single = np.stack([np.asarray(one(latents[k], poses[k])) for k in range(5)])
    np.testing.assert_allclose(np.asarray(batch), single, atol=1e-5)
    train_mode, _ = jax.jit(lambda l, p: Pl.ResNetPolicy(TINY).apply(
        {"params": params.network, "batch_stats": params.batch_stats}, l, p, train=True, mutable=["batch_stats"]))(
        latents, poses)
    assert float(jnp.max(jnp.abs(train_mode - batch))) > 1e-3


@pytest.fixture(scope="module")
def world():
    return P.make_world(grid_scene())


def _trial_batch(count, lanes):
    """``count`` trials (classes, obstacles) of ``lanes`` displaced states each."""
    arrays, states = [], []
    rng = np.random.default_rng(8)
    for k in range(count):
        spec = grid_scene(seed=k)
        arrays.append(P.scene_arrays(spec))
        poses = spec.object_poses[None] + rng.normal(0, 0.005, (lanes,) + spec.object_poses.shape)
        pusher = np.asarray(spec.pusher.pose)[None] + rng.normal(0, [0.01, 0.01, 1.0], (lanes, 3))
        pusher[0] = (-0.22, 0.1, 0.0)  # at the left wall, facing +x: backward pushes are blocked
        states.append(P.WorldState(object_poses=jnp.asarray(poses, jnp.float32), pusher_pose=jnp.asarray(pusher, jnp.float32)))
    stack = lambda trees: jax.tree.map(lambda *x: jnp.stack(x), *trees)
    return stack(arrays), stack(states)


def test_learned_rollout_batches_over_lanes_and_trials(params, world):
    """vmap over trials of vmap over K lanes (as the search does) equals one state at a time."""
    arrays, states = _trial_batch(2, 3)
    keys = jax.random.split(key(9), 6).reshape(2, 3)
    mask = jnp.ones((2, 3, P.NUM_ACTIONS), bool)

    def trial(a, s, k, m):
        policy = Pl.LearnedRollout(TINY)(params, world, a)
        greedy = jax.vmap(lambda state: Pl.greedy_policy_action(params, world, a, state, TINY))(s)
        valid = jax.vmap(lambda state: P.action_mask(world, a, state))(s)
        return jax.vmap(policy)(k, s, m), greedy, valid

    batched, greedy, valid = (np.asarray(x) for x in jax.jit(jax.vmap(trial))(arrays, states, keys, mask))
    # The Greedy-policy action is the best a-priori valid action of the learned logits.
    np.testing.assert_array_equal(greedy, np.where(valid.any(-1), np.argmax(np.where(valid, batched, -np.inf), -1), -1))
    assert not valid.all()  # some pusher poses face the obstacle or a wall: the mask matters
    assert batched.shape == (2, 3, P.NUM_ACTIONS)
    one = jax.jit(lambda a, s: Pl.state_logits(TINY, params, world.layout, a, s))
    for t in range(2):
        a = jax.tree.map(lambda x: x[t], arrays)
        for lane in range(3):
            s = jax.tree.map(lambda x: x[t, lane], states)
            np.testing.assert_allclose(batched[t, lane], np.asarray(one(a, s)), atol=1e-4)
    # The policy sees the pusher: different x_R, different logits.
    assert np.abs(batched[0, 0] - batched[0, 1]).max() > 1e-4


def test_best_valid_action_is_the_argmax_over_valid_actions():
    logits = jnp.array([0.0, 5.0, 1.0, 4.0, 0, 0, 0, 0, 0, 0])
    policy = lambda key, state, mask: logits
    key = jax.random.key(0)
    mask = jnp.ones(10, bool)
    assert int(Pl.best_valid_action(policy, key, None, mask)) == 1
    assert int(Pl.best_valid_action(policy, key, None, mask.at[1].set(False))) == 3
    assert int(Pl.best_valid_action(policy, key, None, jnp.zeros(10, bool))) == -1


def test_learned_rollout_needs_weights(world):
    with pytest.raises(ValueError, match="policy_params"):
        Pl.learned_rollout(None, world, P.scene_arrays(grid_scene()))


# ----------------------------------------------------------------------------------------
# Checkpoints


def _write_policy_run(directory, config, params, epoch=1):
    store = Pl.Checkpointer(str(directory), "policy", dict(model=Pl.config_to_dict(config)))
    store.save(epoch, dict(encoder=params.encoder, network=params.network, batch_stats=params.batch_stats),
               dict(epoch=epoch, history=[]))
    store.close()
    return str(directory)


@pytest.fixture(scope="module")
def policy_run(tmp_path_factory, params):
    return _write_policy_run(tmp_path_factory.mktemp("policy"), TINY, params)


def test_load_policy_round_trips(policy_run, params):
    rollout, loaded = Pl.load_policy(policy_run)
    assert rollout == Pl.LearnedRollout(TINY)
    for a, b in zip(jax.tree.leaves(loaded), jax.tree.leaves(params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert jax.tree.structure(loaded) == jax.tree.structure(params)


def test_missing_checkpoint_names_the_path(tmp_path):
    with pytest.raises(Pl.CheckpointError, match="no such checkpoint directory"):
        Pl.load_policy(str(tmp_path / "nowhere"))
    with pytest.raises(Pl.CheckpointError, match="config.json: missing"):
        Pl.load_policy(str(tmp_path))


def test_checkpoint_without_steps_is_reported(tmp_path):
    os.makedirs(tmp_path / "checkpoints")
    files.write_json(str(tmp_path / "config.json"),
                         dict(kind="policy", format=Pl.CHECKPOINT_FORMAT, config=dict(model=Pl.config_to_dict(TINY))))
    with pytest.raises(Pl.CheckpointError, match="holds no complete checkpoint"):
        Pl.load_policy(str(tmp_path))


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # orbax's event loop, after the error
def test_truncated_checkpoint_names_the_file(tmp_path, params):
    run = _write_policy_run(tmp_path / "run", TINY, params)
    data_files = [os.path.join(d, f) for d, _, files in os.walk(os.path.join(run, "checkpoints", "1", "state"))
                  for f in files if "/d" in d]
    assert data_files
    for path in data_files:
        with open(path, "r+b") as f:
            f.truncate(max(os.path.getsize(path) // 3, 1))
    with pytest.raises(Pl.CheckpointError, match=r"checkpoints/1: unreadable or truncated"):
        Pl.load_policy(run)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_truncated_config_names_the_file(tmp_path, params):
    run = _write_policy_run(tmp_path / "run", TINY, params)
    with open(os.path.join(run, "config.json"), "r+") as f:
        f.truncate(20)
    with pytest.raises(Pl.CheckpointError, match="config.json: unreadable or truncated"):
        Pl.load_policy(run)


def test_mismatched_image_size_is_named(policy_run):
    expect = Pl.PolicyConfig(autoencoder=Pl.AutoencoderConfig(image_size=128, latent_size=16, widths=(8, 16, 16)),
                             stage_sizes=(1, 1), width=8)
    with pytest.raises(Pl.CheckpointError, match=r"config.json: mismatched checkpoint: .*autoencoder.image_size: "
                                                 r"checkpoint has 64, expected 128"):
        Pl.load_policy(policy_run, expect=expect)


def test_mismatched_action_count_is_named(tmp_path, params):
    run = _write_policy_run(tmp_path / "run", TINY, params)
    path = os.path.join(run, "config.json")
    with open(path) as f:
        stored = json.load(f)
    stored["config"]["model"]["num_actions"] = 8
    files.write_json(path, stored)
    with pytest.raises(Pl.CheckpointError, match="config.json: mismatched checkpoint: num_actions is 8, the world has 10"):
        Pl.load_policy(run)


def test_mismatched_architecture_is_named(tmp_path, params):
    """config.json claims a wider network than the arrays hold: the array and shapes are named."""
    run = _write_policy_run(tmp_path / "run", TINY, params)
    path = os.path.join(run, "config.json")
    with open(path) as f:
        stored = json.load(f)
    stored["config"]["model"]["width"] = 16
    files.write_json(path, stored)
    with pytest.raises(Pl.CheckpointError, match=r"checkpoints/1: mismatched checkpoint: array network/\S+ has shape"):
        Pl.load_policy(run)


def test_autoencoder_run_is_not_a_policy(tmp_path):
    store = Pl.Checkpointer(str(tmp_path), "autoencoder", dict(model=Pl.config_to_dict(TINY_AE)))
    store.save(1, dict(w=jnp.ones(2)), {})
    store.close()
    with pytest.raises(Pl.CheckpointError, match="holds a 'autoencoder' run, expected 'policy'"):
        Pl.load_policy(str(tmp_path))
