"""Stage 3: the ResNet-18 policy on (x_R, f(I(x))) with the encoder frozen (Fig. 4)."""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import sys
import types

import jax
import jax.numpy as jnp
import numpy as np
import optax

from pushsort_jax import policy as policy_lib
from pushsort_jax import render as render_lib
from pushsort_jax import world as world_lib
from pushsort_jax.policy import CheckpointError, Checkpointer, PolicyConfig
from pushsort_jax.pytree import check_positive
from pushsort_jax.training.autoencoder import load_encoder
from pushsort_jax.training.data import TransitionData, load_transitions
from pushsort_jax.training.loop import _epoch_loop, _log, _progress
from pushsort_jax.training.presets import _RESUMABLE, KEY_IMPL, PolicyTrainConfig, _identity
from pushsort_jax.world import SceneArrays, WorldState


def masked_cross_entropy(logits: jax.Array, targets: jax.Array, valid: jax.Array) -> jax.Array:
    """``[B]`` cross-entropy of softmax(logits) over the valid actions towards ``targets``."""
    log_p = jax.nn.log_softmax(jnp.where(valid, logits, -1e9), axis=-1)
    return -jnp.sum(jnp.where(valid, targets * log_p, 0.0), axis=-1)


@functools.lru_cache(maxsize=4)
def _encode_program(config: PolicyConfig, layout: world_lib.Layout):
    def encode_chunk(encoder_params, arrays, states):
        images = jax.vmap(lambda a, s: render_lib.render_layout(layout, a, s, config.image_size))(arrays, states)
        return policy_lib.encode(config.autoencoder, encoder_params, images)

    return jax.jit(encode_chunk)


def encode_transitions(config: PolicyConfig, encoder_params, data: TransitionData, chunk: int = 256) -> np.ndarray:
    """x~ = f(I(x)) ``[T, L, L, C]`` of every recorded state (rendered, then encoded, in chunks)."""
    layout = render_lib.padded_layout(data.object_poses.shape[1], data.obstacle_poses.shape[1], data.workspace)
    encode_chunk = _encode_program(config, layout)
    out = []
    for start in range(0, len(data), chunk):
        rows = np.resize(np.arange(start, min(start + chunk, len(data))), chunk)  # fixed width: one compile
        arrays = SceneArrays(classes=jnp.asarray(data.classes[rows]), obstacle_poses=jnp.asarray(data.obstacle_poses[rows]),
                             obstacle_half_extents=jnp.asarray(data.obstacle_half_extents[rows]),
                             friction_scale=jnp.ones(data.classes[rows].shape))
        states = WorldState(object_poses=jnp.asarray(data.object_poses[rows]), pusher_pose=jnp.asarray(data.pusher_pose[rows]))
        out.append(np.asarray(encode_chunk(encoder_params, arrays, states))[: min(chunk, len(data) - start)])
    return np.concatenate(out)


def split_episodes(episodes: np.ndarray, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Row indices ``(train, val)``, holding out whole episodes (at least one if there are two)."""
    ids = np.unique(episodes)
    rng = np.random.default_rng([seed, 7])
    rng.shuffle(ids)
    count = int(round(val_fraction * len(ids)))
    count = max(count, 1) if len(ids) >= 2 and val_fraction > 0 else count
    val_ids = set(ids[:count].tolist())
    is_val = np.array([e in val_ids for e in episodes], bool)
    return np.nonzero(~is_val)[0], np.nonzero(is_val)[0]


@functools.lru_cache(maxsize=4)
def _policy_program(config: PolicyTrainConfig):
    """The jitted functions of a policy run (cached like `_autoencoder_program`)."""
    model = policy_lib.ResNetPolicy(config.model)
    tx = optax.adamw(config.learning_rate, weight_decay=config.weight_decay)
    init_key = jax.random.fold_in(jax.random.key(config.seed, impl=KEY_IMPL), 0)

    def loss_fn(network, stats, batch, weights):
        logits, updates = model.apply({"params": network, "batch_stats": stats}, batch["latents"], batch["poses"],
                                      train=True, mutable=["batch_stats"])
        ce = masked_cross_entropy(logits, batch["targets"], batch["valid"])
        return jnp.sum(ce * weights) / jnp.sum(weights), updates["batch_stats"]

    def train_step(state, tensors, rows, weights):
        batch = jax.tree.map(lambda x: x[rows], tensors)
        (loss, stats), grads = jax.value_and_grad(loss_fn, has_aux=True)(state["network"], state["batch_stats"], batch, weights)
        updates, opt_state = tx.update(grads, state["opt_state"], state["network"])
        return dict(state, network=optax.apply_updates(state["network"], updates), batch_stats=stats,
                    opt_state=opt_state), loss

    def eval_step(state, tensors, rows):
        batch = jax.tree.map(lambda x: x[rows], tensors)
        params = _policy_params(state)
        logits = policy_lib.network_logits(config.model, params, batch["latents"], batch["poses"])
        ce = masked_cross_entropy(logits, batch["targets"], batch["valid"])
        uniform = masked_cross_entropy(jnp.zeros_like(logits), batch["targets"], batch["valid"])
        masked = jnp.where(batch["valid"], logits, -jnp.inf)
        # Agreement: the policy's favourite is one of Q's best actions (ties are common).
        chosen = jnp.take_along_axis(batch["targets"], jnp.argmax(masked, -1)[:, None], axis=-1)[:, 0]
        best = batch["valid"] & (batch["targets"] >= jnp.max(batch["targets"], -1, keepdims=True) - 1e-6)
        agree = chosen >= jnp.max(batch["targets"], -1) - 1e-6
        # The two other yardsticks: the entropy of the targets, the least cross-entropy any
        # policy can reach (its gap to the uniform's is all there is to learn), and the
        # agreement of a uniformly random choice among the valid actions.
        floor = -jnp.sum(jnp.where(batch["valid"] & (batch["targets"] > 0),
                                   batch["targets"] * jnp.log(jnp.where(batch["targets"] > 0, batch["targets"], 1.0)), 0.0), -1)
        chance = jnp.sum(best, -1) / jnp.maximum(jnp.sum(batch["valid"], -1), 1)
        return ce, uniform, agree, floor, chance

    init = jax.jit(lambda: policy_lib.init_policy_network(config.model, init_key))
    return types.SimpleNamespace(tx=tx, init=init, train_step=jax.jit(train_step), eval_step=jax.jit(eval_step))


def train_policy(config: PolicyTrainConfig, data_dir: str, encoder_dir: str, out: str,
                 time_budget: float | None = None) -> dict:
    """Train the ResNet policy on recorded transitions with the encoder frozen; resumable.

    The run directory's checkpoints hold the encoder too, so `policy.load_policy(out)` needs
    nothing else. Per epoch: the mean training cross-entropy, the validation cross-entropy,
    the validation agreement of the policy's and Q's argmax, and as yardsticks the validation
    cross-entropy of the uniform policy over the valid actions (``baseline_val_loss``), the
    targets' entropy (``floor_val_loss``, the least any policy reaches) and the agreement of a
    uniformly random valid action (``chance_val_agreement``). The epoch of least validation
    cross-entropy is exported to `best_policy_path` (the result's ``best`` and ``best_epoch``).
    """
    check_positive(config, "batch_size", "epochs", integer=True)
    check_positive(config, "learning_rate")
    if not 0 <= config.val_fraction < 1:
        raise ValueError(f"val_fraction: must be in [0, 1), got {config.val_fraction}")
    if config.model.num_actions != world_lib.NUM_ACTIONS:
        raise ValueError(f"num_actions: the world has {world_lib.NUM_ACTIONS} actions, got {config.model.num_actions}")
    store = Checkpointer(out, "policy", dict(
        model=policy_lib.config_to_dict(config.model), train=_identity(config, _RESUMABLE + ("model",)),
        data=os.path.abspath(data_dir), encoder=os.path.abspath(encoder_dir)))
    if store.exists():
        store.check_config()  # before loading and encoding the data
    _, encoder_params = load_encoder(encoder_dir, expect=config.model.autoencoder)
    data = load_transitions(data_dir)
    if len(data) == 0:
        raise CheckpointError(f"{data_dir}: holds no transitions with sum Q > 0 (no solved episodes yet?)")
    train_rows, val_rows = split_episodes(data.episode, config.val_fraction, config.seed)
    _log(f"policy: {len(data)} transitions of {len(np.unique(data.episode))} episodes "
         f"({len(train_rows)} train, {len(val_rows)} val), encoding I(x) at {config.model.image_size}px ...")
    latents = jnp.asarray(encode_transitions(config.model, encoder_params, data))
    poses = policy_lib.pose_features(jnp.asarray(data.pusher_pose), data.workspace)
    targets, valid = jnp.asarray(data.targets()), jnp.asarray(data.valid_mask)

    program = _policy_program(dataclasses.replace(config, epochs=1))
    network, stats = program.init()
    state = dict(encoder=encoder_params, network=network, batch_stats=stats, opt_state=program.tx.init(network))
    _log(f"policy network: {policy_lib.count_parameters(network)} parameters, device {jax.devices()[0].platform}")
    # The data set travels as an argument: a closed-over array would be baked into the program.
    tensors = dict(latents=latents, poses=poses, targets=targets, valid=valid)
    train_step, eval_step = program.train_step, program.eval_step

    def batches(rows, shuffle_seed=None):
        rows = np.asarray(rows)
        if shuffle_seed is not None:
            rows = np.random.default_rng(shuffle_seed).permutation(rows)
        b = config.batch_size
        for start in range(0, len(rows), b):
            chunk = rows[start:start + b]
            weights = np.zeros(b, np.float32)
            weights[:len(chunk)] = 1.0
            yield jnp.asarray(np.resize(chunk, b)), jnp.asarray(weights), len(chunk)

    def evaluate(state, rows):
        if len(rows) == 0:
            return (None,) * 5
        sums = np.zeros(5)
        for batch, _, count in batches(rows):
            sums += [np.asarray(x)[:count].sum() for x in eval_step(state, tensors, batch)]
        return tuple(float(v) for v in sums / len(rows))

    def run_epoch(epoch, state):
        losses, weights_seen = [], 0
        total = math.ceil(len(train_rows) / config.batch_size)
        for k, (batch, weights, count) in enumerate(batches(train_rows, [config.seed, epoch])):
            state, loss = train_step(state, tensors, batch, weights)
            losses.append(loss * count)
            weights_seen += count
            if sys.stdout.isatty():
                _progress(epoch, config.epochs, k + 1, total, float(loss))
        val, uniform, agree, floor, chance = evaluate(state, val_rows)
        row = dict(train_loss=float(sum(losses) / weights_seen), val_loss=val, val_agreement=agree,
                   baseline_val_loss=uniform, floor_val_loss=floor, chance_val_agreement=chance)
        if val is not None and val < best["val_loss"]:
            # Written before the epoch's checkpoint: a run killed between the two redoes the
            # epoch (its shuffle is seeded by the epoch) and writes the same file again.
            best.update(epoch=epoch, val_loss=val)
            policy_lib.export_policy((policy_lib.LearnedRollout(config.model), _policy_params(state)), best_path,
                                     dtype="float32",
                                     source=dict(run=os.path.abspath(out), epoch=epoch, val_loss=val,
                                                 selected_by="least val_loss"))
        return state, {k: v for k, v in row.items() if v is not None}

    best_path = best_policy_path(out)
    best = _best_so_far(best_path, config.model)

    summary = _epoch_loop(store, state, config.epochs, run_epoch, "policy: cross-entropy to Q(A)/sum Q", time_budget,
                          extra=dict(transitions=len(data)))
    return dict(summary, params=_policy_params(summary["state"]), transitions=len(data), train_transitions=len(train_rows),
                val_transitions=len(val_rows), best_epoch=best["epoch"],
                best=best_path if best["epoch"] is not None else None)


def best_policy_path(out: str) -> str:
    """The exported policy (float32, `policy.export_policy`) of a run's epoch of least validation
    cross-entropy, rewritten whenever an epoch improves on it: the weights to ship when later
    epochs overfit (the last checkpoint is what `policy.load_policy(out)` reads)."""
    return os.path.join(out, BEST_POLICY_FILE)


BEST_POLICY_FILE = "best.msgpack"


def _best_so_far(best_path: str, model: PolicyConfig) -> dict:
    """``dict(epoch, val_loss)`` that a resumed run's `best_policy_path` file records of itself
    (so what the run returns always describes that file), else none yet."""
    if not os.path.exists(best_path):
        return dict(epoch=None, val_loss=math.inf)
    source = policy_lib._read_policy(best_path, model)[2]
    return dict(epoch=source["epoch"], val_loss=source["val_loss"])


def _policy_params(state: dict) -> policy_lib.PolicyParams:
    """The weights a planner needs of a policy run's state (the optimiser state left out)."""
    return policy_lib.PolicyParams(**{part: state[part] for part in policy_lib.POLICY_PARTS})
