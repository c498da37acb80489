"""The learned rollout policy pi_roll of Sec. V-D: networks, the planner adapter, checkpoints.

Pipeline of one state x (Fig. 3, Fig. 4)::

    I(x) = render(x)                 f32[256, 256, 3]   (`render.py`)
    x~   = f(I(x))                   f32[32, 32, 3] in [0, 1], f = the autoencoder's encoder
    P    = softmax(ResNet-18(x~, x_R))   over the 10 actions

* `Encoder` / `Decoder`: a convolutional autoencoder (Fig. 3). The paper gives its input and
  code sizes only; here the encoder is ``log2(S / 32)`` stride-2 4x4 convolutions with ReLU
  (widths `AutoencoderConfig.widths`) and a 3x3 convolution to 3 channels with a sigmoid, so
  x~ lies in [0, 1]^{32x32x3}; the decoder mirrors it with transposed convolutions.
* `ResNetPolicy`: ResNet-18 of He et al. [35] (BasicBlocks, stages (2, 2, 2, 2), widths
  64-512, batch norm), here with the ImageNet stem (7x7/2 convolution and 3x3/2 max-pool) of
  the reference network whose 11.69M parameters the paper reports. The pusher pose x_R enters
  as ``(x / (w/2), y / (h/2), cos yaw, sin yaw)``, both as four constant input planes beside
  x~ (so convolutions can relate the heading, which the symmetric pusher rectangle in I(x)
  does not show, to the layout) and beside the pooled features before the linear classifier.
  The classifier has 10 outputs, not ImageNet's 1000, hence ~11.2M parameters
  (`count_parameters`; benchmarks/policy_speed.py).
* In the planner (`LearnedRollout`, `learned_rollout`) the policy is a
  `episode.RolloutPolicyFn`: for ONE state it renders, encodes and runs the ResNet in
  inference mode (batch norm with running averages), so the search's vmap over the K
  rollouts of a wave, and the vmap over trials on top, batch the networks with no
  cross-example coupling.
* Checkpoints (`Checkpointer`): a run directory holds ``config.json`` (what the arrays mean:
  kind, architecture, image size, action count) and ``checkpoints/<epoch>/`` written by
  orbax (atomic: a step directory appears only once complete). Every load checks the config
  and every array's shape against what the expected architecture implies, and fails with a
  `CheckpointError` naming the file and the mismatch.
* Exported policies (`export_policy`, ``pushsort train export``): ONE msgpack file of the
  weights a planner needs (`PolicyParams`, no optimiser state) in float16 (the default),
  bfloat16 or float32, with the architecture and a format version; `load_policy` reads it back as
  float32 with the same checks. A shipped policy is such a file in the package
  (`SHIPPED_POLICIES`: ``"learned"`` is ``pushsort_jax/policies/learned.msgpack``), so
  ``load_policy("learned")``, ``pushsort solve --policy learned`` and
  ``Method(..., policy="learned")`` find it in an installed wheel. This version ships none:
  the paper-scale training run needs a GPU host; `no_shipped_policy_message` says how to make one.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.resources
import json
import math
import os
from typing import Any, Sequence

import flax.linen as nn
import flax.serialization
import flax.traverse_util
import jax
import jax.numpy as jnp
import numpy as np

from pushsort_jax import files
from pushsort_jax import mcts as mcts_lib
from pushsort_jax import render as render_lib
from pushsort_jax import world as world_lib
from pushsort_jax.policies import SHIPPED_POLICIES
from pushsort_jax.pytree import pytree_dataclass
from pushsort_jax.world import Layout, SceneArrays, World, WorldState

CHECKPOINT_FORMAT = 1
"""Version of the run-directory layout written by `Checkpointer`."""

POSE_FEATURES = 4
"""x_R as ``(x / (w/2), y / (h/2), cos yaw, sin yaw)``."""

BATCH_NORM_MOMENTUM = 0.9
"""Training updates a running statistic as ``m * running + (1 - m) * batch``."""


# ----------------------------------------------------------------------------------------
# Configs


@dataclasses.dataclass(frozen=True)
class AutoencoderConfig:
    """The state encoder f: I(x) -> x~ (Sec. V-D, Fig. 3).

    Attributes:
      image_size: side S of I(x), ``[S, S, 3]`` (paper: 256).
      latent_size: side L of x~, ``[L, L, latent_channels]`` (paper: 32).
      latent_channels: channels of x~ (paper: 3).
      widths: channels of the stride-2 encoder stages; there must be ``log2(S / L)`` of them.
    """

    image_size: int = render_lib.IMAGE_SIZE
    latent_size: int = 32
    latent_channels: int = 3
    widths: tuple[int, ...] = (16, 32, 64)

    def __post_init__(self):
        object.__setattr__(self, "widths", tuple(int(w) for w in self.widths))
        for name in ("image_size", "latent_size", "latent_channels"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name}: must be a positive int, got {value!r}")
        ratio = self.image_size / self.latent_size
        stages = round(math.log2(ratio)) if ratio >= 1 else -1
        if stages < 0 or 2**stages * self.latent_size != self.image_size:
            raise ValueError(f"image_size: must be latent_size ({self.latent_size}) times a power of 2, got {self.image_size}")
        if len(self.widths) != stages or any(w < 1 for w in self.widths):
            raise ValueError(
                f"widths: image_size {self.image_size} -> latent_size {self.latent_size} needs {stages} positive "
                f"stage widths, got {self.widths}")


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """The rollout policy network (Sec. V-D, Fig. 4) and the encoder in front of it.

    Attributes:
      autoencoder: the encoder f whose code x~ is the network's input (frozen in training).
      num_actions: |A|, the network's outputs (the world's 10 actions).
      stage_sizes: BasicBlocks per stage; (2, 2, 2, 2) is ResNet-18.
      width: channels of the first stage (doubled at every later stage); 64 in ResNet-18.
      stem: ``"imagenet"`` (7x7/2 convolution + 3x3/2 max-pool, as in [35]) or ``"cifar"``
        (one 3x3/1 convolution, no pooling: 16x the compute on a 32x32 input).
    """

    autoencoder: AutoencoderConfig = AutoencoderConfig()
    num_actions: int = world_lib.NUM_ACTIONS
    stage_sizes: tuple[int, ...] = (2, 2, 2, 2)
    width: int = 64
    stem: str = "imagenet"

    def __post_init__(self):
        object.__setattr__(self, "stage_sizes", tuple(int(s) for s in self.stage_sizes))
        if isinstance(self.autoencoder, dict):
            object.__setattr__(self, "autoencoder", AutoencoderConfig(**self.autoencoder))
        if not isinstance(self.num_actions, int) or self.num_actions < 2:
            raise ValueError(f"num_actions: must be an int of at least 2, got {self.num_actions!r}")
        if not self.stage_sizes or any(s < 1 for s in self.stage_sizes):
            raise ValueError(f"stage_sizes: expected positive block counts, got {self.stage_sizes}")
        if not isinstance(self.width, int) or self.width < 1:
            raise ValueError(f"width: must be a positive int, got {self.width!r}")
        if self.stem not in STEMS:
            raise ValueError(f"stem: expected one of {sorted(STEMS)}, got {self.stem!r}")

    @property
    def image_size(self) -> int:
        return self.autoencoder.image_size


def config_to_dict(config) -> dict:
    """A JSON-ready dict of a (nested) config dataclass; tuples become lists."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def policy_config_from_dict(data: dict) -> PolicyConfig:
    # __post_init__ turns JSON lists back into tuples and the nested dict into an AutoencoderConfig.
    return PolicyConfig(**data)


def autoencoder_config_from_dict(data: dict) -> AutoencoderConfig:
    return AutoencoderConfig(**data)


# ----------------------------------------------------------------------------------------
# Networks (flax.linen)


class Encoder(nn.Module):
    """f: ``[B, S, S, 3] -> [B, L, L, C]`` in [0, 1] (Fig. 3, left half)."""

    config: AutoencoderConfig

    @nn.compact
    def __call__(self, images: jax.Array) -> jax.Array:
        x = images
        for width in self.config.widths:
            x = nn.relu(nn.Conv(width, (4, 4), strides=(2, 2), padding="SAME")(x))
        return nn.sigmoid(nn.Conv(self.config.latent_channels, (3, 3), padding="SAME")(x))


class Decoder(nn.Module):
    """``[B, L, L, C] -> [B, S, S, 3]`` in [0, 1] (Fig. 3, right half), mirroring `Encoder`."""

    config: AutoencoderConfig

    @nn.compact
    def __call__(self, latents: jax.Array) -> jax.Array:
        widths = self.config.widths
        x = nn.relu(nn.Conv(widths[-1] if widths else 16, (3, 3), padding="SAME")(latents))
        for width in reversed(widths):
            x = nn.relu(nn.ConvTranspose(width, (4, 4), strides=(2, 2), padding="SAME")(x))
        return nn.sigmoid(nn.Conv(3, (3, 3), padding="SAME")(x))


class Autoencoder(nn.Module):
    """The convolutional autoencoder of Fig. 3; params ``{"encoder": ..., "decoder": ...}``."""

    config: AutoencoderConfig

    def setup(self):
        self.encoder = Encoder(self.config)
        self.decoder = Decoder(self.config)

    def __call__(self, images: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Returns the reconstruction ``[B, S, S, 3]`` and the code x~ ``[B, L, L, C]``."""
        latents = self.encoder(images)
        return self.decoder(latents), latents


class BasicBlock(nn.Module):
    """ResNet's two-convolution residual block [35]."""

    filters: int
    strides: int
    train: bool

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        norm = functools.partial(nn.BatchNorm, use_running_average=not self.train, momentum=BATCH_NORM_MOMENTUM,
                                 epsilon=1e-5)
        residual = x
        y = nn.Conv(self.filters, (3, 3), (self.strides, self.strides), padding=((1, 1), (1, 1)), use_bias=False)(x)
        y = nn.relu(norm()(y))
        y = nn.Conv(self.filters, (3, 3), padding=((1, 1), (1, 1)), use_bias=False)(y)
        # Zero-initialised last scale: every block starts as the identity (Goyal et al.).
        y = norm(scale_init=nn.initializers.zeros)(y)
        if residual.shape != y.shape:
            residual = nn.Conv(self.filters, (1, 1), (self.strides, self.strides), use_bias=False)(residual)
            residual = norm()(residual)
        return nn.relu(residual + y)


def _imagenet_stem(x, width, norm):
    x = nn.Conv(width, (7, 7), (2, 2), padding=((3, 3), (3, 3)), use_bias=False)(x)
    x = nn.relu(norm()(x))
    return nn.max_pool(x, (3, 3), strides=(2, 2), padding=((1, 1), (1, 1)))


def _cifar_stem(x, width, norm):
    x = nn.Conv(width, (3, 3), padding=((1, 1), (1, 1)), use_bias=False)(x)
    return nn.relu(norm()(x))


STEMS = {"imagenet": _imagenet_stem, "cifar": _cifar_stem}


class ResNetPolicy(nn.Module):
    """pi_roll: ``(x~ [B, L, L, C], x_R features [B, 4]) -> logits [B, A]`` (Fig. 4)."""

    config: PolicyConfig

    @nn.compact
    def __call__(self, latents: jax.Array, pose: jax.Array, train: bool = False) -> jax.Array:
        cfg = self.config
        norm = functools.partial(nn.BatchNorm, use_running_average=not train, momentum=BATCH_NORM_MOMENTUM, epsilon=1e-5)
        planes = jnp.broadcast_to(pose[:, None, None, :], latents.shape[:3] + (pose.shape[-1],))
        x = jnp.concatenate([latents, planes], axis=-1)
        x = STEMS[cfg.stem](x, cfg.width, norm)
        for stage, blocks in enumerate(cfg.stage_sizes):
            for block in range(blocks):
                strides = 2 if stage > 0 and block == 0 else 1
                x = BasicBlock(cfg.width * 2**stage, strides, train)(x)
        features = jnp.concatenate([jnp.mean(x, axis=(1, 2)), pose], axis=-1)
        return nn.Dense(cfg.num_actions)(features)


@pytree_dataclass
class PolicyParams:
    """The weights `learned_rollout` needs (a pytree; pass it as ``policy_params``).

    Attributes:
      encoder: flax params of `Encoder` (frozen after autoencoder training).
      network: flax params of `ResNetPolicy`.
      batch_stats: the ResNet's batch-norm running means and variances.
    """

    encoder: Any
    network: Any
    batch_stats: Any


def init_autoencoder(config: AutoencoderConfig, key: jax.Array) -> dict:
    """Fresh autoencoder params ``{"encoder", "decoder"}``."""
    dummy = jnp.zeros((1, config.image_size, config.image_size, 3), jnp.float32)
    return Autoencoder(config).init(key, dummy)["params"]


def init_policy_network(config: PolicyConfig, key: jax.Array) -> tuple[dict, dict]:
    """Fresh ResNet params and batch stats."""
    ae = config.autoencoder
    latents = jnp.zeros((1, ae.latent_size, ae.latent_size, ae.latent_channels), jnp.float32)
    variables = ResNetPolicy(config).init(key, latents, jnp.zeros((1, POSE_FEATURES)), train=False)
    return variables["params"], variables["batch_stats"]


def encode(config: AutoencoderConfig, encoder_params, images: jax.Array) -> jax.Array:
    """x~ = f(I) for a batch ``[B, S, S, 3] -> [B, L, L, C]``."""
    return Encoder(config).apply({"params": encoder_params}, images)


def network_logits(config: PolicyConfig, params: PolicyParams, latents: jax.Array, pose: jax.Array) -> jax.Array:
    """The ResNet in inference mode: ``[B, L, L, C], [B, 4] -> [B, A]`` logits."""
    return ResNetPolicy(config).apply({"params": params.network, "batch_stats": params.batch_stats},
                                      latents, pose, train=False)


def pose_features(pose: jax.Array, workspace: tuple[float, float]) -> jax.Array:
    """x_R ``[..., 3]`` as ``[..., 4]``: position scaled to [-1, 1] by the workspace, heading as cos, sin."""
    w, h = workspace
    return jnp.stack([pose[..., 0] / (w / 2), pose[..., 1] / (h / 2), jnp.cos(pose[..., 2]), jnp.sin(pose[..., 2])], -1)


def state_logits(config: PolicyConfig, params: PolicyParams, layout: Layout, arrays: SceneArrays,
                 state: WorldState) -> jax.Array:
    """Logits ``f32[A]`` of pi_roll for ONE state: render I(x), encode, ResNet (Sec. V-D)."""
    image = render_lib.render_layout(layout, arrays, state, config.image_size)
    latents = encode(config.autoencoder, params.encoder, image[None])
    pose = pose_features(state.pusher_pose, layout.workspace)[None]
    return network_logits(config, params, latents, pose)[0]


def count_parameters(tree) -> int:
    """Number of scalars in a pytree of arrays (or of ShapeDtypeStructs)."""
    return int(sum(math.prod(leaf.shape) for leaf in jax.tree.leaves(tree)))


def abstract_policy_params(config: PolicyConfig) -> PolicyParams:
    """`PolicyParams` of ShapeDtypeStructs for ``config``, computed without allocating."""
    def build(key):
        network, stats = init_policy_network(config, key)
        encoder = init_autoencoder(config.autoencoder, key)["encoder"]
        return PolicyParams(encoder=encoder, network=network, batch_stats=stats)

    return jax.eval_shape(build, jax.random.key(0))


# ----------------------------------------------------------------------------------------
# The policy in the planner


@dataclasses.dataclass(frozen=True)
class LearnedRollout:
    """The `episode.RolloutPolicyFn` of the learned policy; frozen, so a static config field.

    ``LearnedRollout(config)(params, world, arrays)`` is the `mcts.RolloutPolicy` of one
    trial. Use it as ``PlannerConfig(rollout_policy=LearnedRollout(config))`` and pass the
    `PolicyParams` as ``policy_params``; `load_policy` returns both.
    """

    config: PolicyConfig = PolicyConfig()

    def __call__(self, params: PolicyParams, world: World, arrays: SceneArrays) -> mcts_lib.RolloutPolicy:
        if params is None:
            raise ValueError("policy_params: the learned rollout policy needs its weights (see policy.load_policy)")
        if world.layout.shapes and self.config.num_actions != world_lib.NUM_ACTIONS:
            raise ValueError(f"num_actions: the policy has {self.config.num_actions} outputs, the world "
                             f"{world_lib.NUM_ACTIONS} actions")

        def rollout_policy(key: jax.Array, state: WorldState, valid_mask: jax.Array) -> jax.Array:
            del key, valid_mask  # deterministic network; the search masks invalid actions
            return state_logits(self.config, params, world.layout, arrays, state)

        return rollout_policy


learned_rollout = LearnedRollout()
"""``learned_rollout(params, world, arrays)``: the paper-sized learned pi_roll (256 -> 32, ResNet-18)."""


def best_valid_action(rollout_policy: mcts_lib.RolloutPolicy, key: jax.Array, state, valid_mask: jax.Array) -> jax.Array:
    """``i32[]`` argmax of a rollout policy's logits over the valid actions; -1 if none is valid.

    For ONE state; ties go to the lowest index (the Greedy-policy baseline of Sec. VI-C,
    `baselines.GreedyPolicy`, breaks them at random). Not `mcts.greedy_action`, the search's a*.
    """
    logits = rollout_policy(key, state, valid_mask)
    best = jnp.argmax(jnp.where(valid_mask, logits, -jnp.inf)).astype(jnp.int32)
    return jnp.where(jnp.any(valid_mask), best, -1)


def greedy_policy_action(params: PolicyParams, world: World, arrays: SceneArrays, state: WorldState,
                         config: PolicyConfig = PolicyConfig()) -> jax.Array:
    """``i32[]`` the learned policy's most probable action among the a-priori valid ones."""
    policy = LearnedRollout(config)(params, world, arrays)
    return best_valid_action(policy, jax.random.key(0), state, world_lib.action_mask(world, arrays, state))


# ----------------------------------------------------------------------------------------
# Checkpoints


class CheckpointError(ValueError):
    """A checkpoint is missing, truncated or does not match what the caller expects."""


def _flat(tree) -> dict:
    """``{"a/b/c": leaf}`` of a pytree's flax state dict, empty containers kept as markers."""
    return flax.traverse_util.flatten_dict(flax.serialization.to_state_dict(tree), keep_empty_nodes=True, sep="/")


def _is_empty(leaf) -> bool:
    return leaf is flax.traverse_util.empty_node


def config_mismatches(expected: dict, found: dict, prefix: str = "") -> list[str]:
    """Fields in which two config dicts differ, as ``"name: checkpoint has X, expected Y"``."""
    out = []
    for name in sorted(set(expected) | set(found)):
        e, f = expected.get(name, "<absent>"), found.get(name, "<absent>")
        if isinstance(e, dict) and isinstance(f, dict):
            out += config_mismatches(e, f, f"{prefix}{name}.")
        elif e != f:
            out.append(f"{prefix}{name}: checkpoint has {f!r}, expected {e!r}")
    return out


def _fill(where: str, target, arrays: dict, only: Sequence[str] | None = None):
    """``target`` with its leaves replaced by ``arrays`` (``{"a/b/c": array}``), each cast to
    the leaf's dtype; `CheckpointError` naming ``where`` and the first array that is missing,
    unexpected or of another shape than the architecture of ``target`` needs. ``only``: the
    top-level keys of ``target`` to fill (the others are neither read nor checked)."""
    flat_target = _flat(target)
    selected = lambda name: only is None or name.split("/")[0] in only
    filled = {}
    for name, leaf in flat_target.items():
        if _is_empty(leaf) or not selected(name):
            continue
        if name not in arrays:
            raise CheckpointError(f"{where}: mismatched checkpoint: array {name} is missing "
                                  f"(saved by a different architecture?)")
        value = np.asarray(arrays[name])
        if tuple(value.shape) != tuple(leaf.shape):
            raise CheckpointError(f"{where}: mismatched checkpoint: array {name} has shape {tuple(value.shape)}, "
                                  f"the expected architecture needs {tuple(leaf.shape)}")
        filled[name] = jnp.asarray(value, dtype=leaf.dtype)
    extra = {name for name in arrays if selected(name)} - set(flat_target)
    if extra:
        raise CheckpointError(f"{where}: mismatched checkpoint: unexpected arrays {sorted(extra)[:3]} "
                              f"(saved by a different architecture?)")
    state_dict = flax.traverse_util.unflatten_dict(
        {tuple(k.split("/")): v for k, v in {**flat_target, **filled}.items()})
    return flax.serialization.from_state_dict(target, state_dict)


class Checkpointer:
    """A training run directory: ``config.json`` plus orbax checkpoints, one step per epoch.

    Args:
      directory: the run directory (created on the first `save`).
      kind: what the run trains (``"autoencoder"`` or ``"policy"``), stored and checked.
      config: the run's identity as a JSON-ready dict; an existing directory must hold the
        same (`CheckpointError` otherwise, naming every differing field).
      max_to_keep: checkpoints kept (older ones are deleted after a newer one is complete).
    """

    def __init__(self, directory: str, kind: str, config: dict | None = None, max_to_keep: int = 2):
        self.directory = os.path.abspath(directory)
        self.kind = kind
        self.config = config
        self.max_to_keep = max_to_keep
        self._manager = None

    @property
    def config_path(self) -> str:
        return os.path.join(self.directory, "config.json")

    @property
    def checkpoint_dir(self) -> str:
        return os.path.join(self.directory, "checkpoints")

    def read_config(self) -> dict:
        """The stored ``config.json``; `CheckpointError` if it is missing, unreadable or of another kind."""
        if not os.path.isdir(self.directory):
            raise CheckpointError(f"{self.directory}: no such checkpoint directory")
        if not os.path.exists(self.config_path):
            raise CheckpointError(f"{self.config_path}: missing; {self.directory} is not a pushsort {self.kind} run")
        try:
            with open(self.config_path) as f:
                stored = json.load(f)
        except (OSError, ValueError) as err:
            raise CheckpointError(f"{self.config_path}: unreadable or truncated ({err})") from None
        if not isinstance(stored, dict) or stored.get("kind") != self.kind:
            kind = stored.get("kind") if isinstance(stored, dict) else None
            raise CheckpointError(f"{self.config_path}: holds a {kind!r} run, expected {self.kind!r}")
        if stored.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(f"{self.config_path}: format {stored.get('format')!r}, this code reads {CHECKPOINT_FORMAT}")
        return stored["config"]

    def check_config(self) -> None:
        """Against an existing directory: its config must equal ours (`CheckpointError` otherwise)."""
        stored = self.read_config()
        mismatches = config_mismatches(self.config, stored)
        if mismatches:
            raise CheckpointError(f"{self.config_path}: mismatched checkpoint: " + "; ".join(mismatches))

    def exists(self) -> bool:
        return os.path.exists(self.config_path)

    def manager(self):
        if self._manager is None:
            import orbax.checkpoint as ocp

            self._manager = ocp.CheckpointManager(
                self.checkpoint_dir, options=ocp.CheckpointManagerOptions(max_to_keep=self.max_to_keep, create=True))
        return self._manager

    def latest_epoch(self) -> int | None:
        """The last complete checkpoint's epoch, or None."""
        if not os.path.isdir(self.checkpoint_dir):
            return None
        return self.manager().latest_step()

    def save(self, epoch: int, state, meta: dict) -> None:
        """Write the checkpoint of ``epoch`` (state pytree + JSON meta) and wait until it is complete."""
        import orbax.checkpoint as ocp

        os.makedirs(self.directory, exist_ok=True)
        if not self.exists():
            files.write_json(self.config_path, dict(kind=self.kind, format=CHECKPOINT_FORMAT, config=self.config))
        arrays = {tuple(k.split("/")): np.asarray(v) for k, v in _flat(state).items() if not _is_empty(v)}
        nested = flax.traverse_util.unflatten_dict(arrays)
        self.manager().save(epoch, args=ocp.args.Composite(state=ocp.args.StandardSave(nested),
                                                           meta=ocp.args.JsonSave(meta)))
        self.manager().wait_until_finished()

    def restore(self, target, epoch: int | None = None, only: Sequence[str] | None = None):
        """Restore ``(state, meta)`` of ``epoch`` (default: latest) shaped like ``target``.

        ``target`` is a pytree of arrays or ShapeDtypeStructs; every leaf must be present in
        the checkpoint with the same shape (dtype is cast), else `CheckpointError` names the
        checkpoint's path and the leaf. ``only``: top-level keys of ``target`` to restore
        (the others, e.g. an optimiser state, are not read).
        """
        import orbax.checkpoint as ocp

        if epoch is None:
            epoch = self.latest_epoch()
        if epoch is None:
            raise CheckpointError(f"{self.checkpoint_dir}: holds no complete checkpoint")
        step_dir = os.path.join(self.checkpoint_dir, str(epoch))
        try:
            restored = self.manager().restore(epoch, args=ocp.args.Composite(state=ocp.args.StandardRestore(),
                                                                            meta=ocp.args.JsonRestore()))
            arrays = flax.traverse_util.flatten_dict(dict(restored["state"]), sep="/")
            meta = restored["meta"]
        except Exception as err:  # orbax raises many types for damaged files
            reason = str(err).splitlines()[0][:300] if str(err) else type(err).__name__
            raise CheckpointError(f"{step_dir}: unreadable or truncated checkpoint ({type(err).__name__}: {reason})") from None
        return _fill(step_dir, target, arrays, only), meta

    def close(self):
        if self._manager is not None:
            self._manager.close()
            self._manager = None


def policy_checkpoint_target(config: PolicyConfig, with_optimizer=None) -> dict:
    """The state tree a policy run saves: ``{"encoder", "network", "batch_stats"[, "opt_state"]}``."""
    params = abstract_policy_params(config)
    tree = dict(encoder=params.encoder, network=params.network, batch_stats=params.batch_stats)
    if with_optimizer is not None:
        tree["opt_state"] = with_optimizer
    return tree


def _check_config(where: str, config: PolicyConfig, expect: PolicyConfig | None) -> None:
    """The stored architecture against the world's action count and against ``expect``;
    `CheckpointError` naming ``where`` and every differing field."""
    if config.num_actions != world_lib.NUM_ACTIONS:
        raise CheckpointError(f"{where}: mismatched checkpoint: num_actions is {config.num_actions}, "
                              f"the world has {world_lib.NUM_ACTIONS} actions")
    if expect is not None:
        mismatches = config_mismatches(config_to_dict(expect), config_to_dict(config))
        if mismatches:
            raise CheckpointError(f"{where}: mismatched checkpoint: " + "; ".join(mismatches))


def _parse_config(where: str, data) -> PolicyConfig:
    try:
        return policy_config_from_dict(data)
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"{where}: not a valid policy config ({err})") from None


def _load_run(path: str, expect: PolicyConfig | None) -> tuple[PolicyConfig, PolicyParams, dict]:
    """A training run directory: its config, the last checkpoint's weights, and where they came from."""
    store = Checkpointer(path, "policy")
    stored = store.read_config()
    config = _parse_config(store.config_path, stored.get("model") if isinstance(stored, dict) else None)
    _check_config(store.config_path, config, expect)
    try:
        state, meta = store.restore(policy_checkpoint_target(config), only=POLICY_PARTS)
    finally:
        store.close()
    meta = meta if isinstance(meta, dict) else {}
    # Provenance for an export: which run and epoch, and that epoch's losses (history.json's last row).
    source = dict(run=store.directory, epoch=meta.get("epoch"), last_epoch=(meta.get("history") or [None])[-1])
    return config, PolicyParams(**{part: state[part] for part in POLICY_PARTS}), source


def load_policy(name_or_path: str | os.PathLike,
                expect: PolicyConfig | None = None) -> tuple[LearnedRollout, PolicyParams]:
    """Load a learned rollout policy pi_roll (Sec. V-D) by shipped name, exported file or run directory.

    ``name_or_path`` is one of (`resolve_policy`):

    * a shipped name, ``"learned"``: the package's ``pushsort_jax/policies/learned.msgpack``
      (`SHIPPED_POLICIES`). Where this version ships no trained policy (today), a
      `CheckpointError` says so and gives the commands that train and export one;
    * a file written by `export_policy` (``pushsort train export``), whatever its storage
      dtype: the weights come back as float32, the dtype the networks compute in;
    * a training run directory (``pushsort train policy --out PATH``): its last checkpoint.

    Returns ``(rollout_policy, params)``: use them as ``PlannerConfig(rollout_policy=...)``
    and ``run_episode(..., policy_params=params)``. ``expect``, if given, is the architecture
    the caller needs (image size, action count, ...); any difference is a `CheckpointError`
    naming the file and the field. The action count is always checked against the world's
    `world.NUM_ACTIONS`, and every array's shape against the stored architecture.
    """
    config, params, _ = _read_policy(name_or_path, expect)
    return LearnedRollout(config), params


# ----------------------------------------------------------------------------------------
# Exported and shipped policies


EXPORT_FORMAT = 1
"""Version of the file layout written by `export_policy`; `load_policy` reads this one only."""

EXPORT_KIND = "pushsort_jax policy"
"""The ``kind`` field of an exported file, so that another msgpack file is named as such."""

EXPORT_DTYPES = {"float32": np.dtype(np.float32), "bfloat16": np.dtype(jnp.bfloat16), "float16": np.dtype(np.float16)}
"""Storage dtypes of `export_policy`; loaded weights are float32 whatever the file holds."""

POLICY_PARTS = ("encoder", "network", "batch_stats")
"""What the planner needs of a policy run: the optimiser state stays in the run directory."""

SHIPPED_PACKAGE = "pushsort_jax.policies"
"""Where shipped policies live; its `SHIPPED_POLICIES` maps names `load_policy` resolves to its files."""


def shipped_policy_dir() -> str:
    """The directory of the installed `SHIPPED_PACKAGE`, where shipped policies live."""
    return os.fspath(importlib.resources.files(SHIPPED_PACKAGE))


def no_shipped_policy_message(name: str, path: str) -> str:
    """Why ``name`` cannot be loaded, and the commands that would make it loadable."""
    import pushsort_jax

    source_path = f"pushsort_jax/policies/{SHIPPED_POLICIES[name]}"
    return (f"{name!r}: no trained policy ships with pushsort_jax {pushsort_jax.__version__} (there is no {path}). "
            f"Train one (the paper's scale: hours on a GPU host, see training/README.md) with "
            f"`pushsort train all --preset full --out runs/full`, then plan with the run directory "
            f"(--policy runs/full/policy) or export it into the package, from the repository root: "
            f"`pushsort train export --run runs/full/policy --out {source_path}`")


def resolve_policy(name_or_path: str | os.PathLike) -> tuple[str, str]:
    """``(kind, path)`` of what `load_policy` would read: kind ``"file"`` (an exported or
    shipped file) or ``"run"`` (a training run directory). Reads nothing but the file system's
    entries, so callers check a policy before they compile a planner.

    A shipped name wins over a directory of the same name in the working directory, so that
    ``"learned"`` in a config means the same weights wherever it runs (say ``./learned`` for
    the directory). Raises `CheckpointError` if nothing of the name exists.
    """
    name = os.fspath(name_or_path)
    if name in SHIPPED_POLICIES:
        path = os.path.join(shipped_policy_dir(), SHIPPED_POLICIES[name])
        if not os.path.isfile(path):
            raise CheckpointError(no_shipped_policy_message(name, path))
        return "file", path
    if os.path.isdir(name):
        return "run", name
    if os.path.isfile(name):
        return "file", name
    raise CheckpointError(f"{name}: no such checkpoint directory, exported policy file or shipped policy "
                          f"name ({', '.join(sorted(SHIPPED_POLICIES))})")


def _read_policy(name_or_path, expect: PolicyConfig | None) -> tuple[PolicyConfig, PolicyParams, dict]:
    kind, path = resolve_policy(name_or_path)
    return _POLICY_READERS[kind](path, expect)


def _load_file(path: str, expect: PolicyConfig | None) -> tuple[PolicyConfig, PolicyParams, dict]:
    """An exported file: its config, its weights as float32, and the ``source`` it records."""
    try:
        with open(path, "rb") as f:
            stored = flax.serialization.msgpack_restore(f.read())
    except Exception as err:  # msgpack raises several types for damaged bytes
        raise CheckpointError(f"{path}: unreadable or truncated policy file ({type(err).__name__})") from None
    if not isinstance(stored, dict) or stored.get("kind") != EXPORT_KIND:
        raise CheckpointError(f"{path}: not a policy file (policy.export_policy, `pushsort train export`)")
    if stored.get("format") != EXPORT_FORMAT:
        raise CheckpointError(f"{path}: format {stored.get('format')!r}, this code reads {EXPORT_FORMAT}")
    dtype = stored.get("dtype")
    if dtype not in EXPORT_DTYPES:
        raise CheckpointError(f"{path}: dtype {dtype!r}, expected one of {sorted(EXPORT_DTYPES)}")
    config = _parse_config(path, stored.get("config"))
    _check_config(path, config, expect)
    params = stored.get("params")
    if not isinstance(params, dict):
        raise CheckpointError(f"{path}: holds no params")
    arrays = flax.traverse_util.flatten_dict(params, sep="/")
    for name, value in arrays.items():
        if not isinstance(value, np.ndarray) or value.dtype != EXPORT_DTYPES[dtype]:
            found = value.dtype if isinstance(value, np.ndarray) else type(value).__name__
            raise CheckpointError(f"{path}: array {name} is {found}, the file says {dtype}")
    # The target is float32: every stored dtype widens to it exactly.
    state = _fill(path, policy_checkpoint_target(config), arrays, only=POLICY_PARTS)
    extra = sorted(set(params) - set(POLICY_PARTS))
    if extra:
        raise CheckpointError(f"{path}: unexpected parts {extra}, a policy file holds {list(POLICY_PARTS)}")
    return config, PolicyParams(**{part: state[part] for part in POLICY_PARTS}), stored.get("source") or {}


_POLICY_READERS = {"run": _load_run, "file": _load_file}


def _rounded(name: str, value, dtype: np.dtype) -> np.ndarray:
    """``value`` in the storage ``dtype``; ValueError naming the array where that is not finite."""
    value = np.asarray(value, np.float32)
    if not np.isfinite(value).all():
        raise ValueError(f"policy: array {name} holds NaN or inf (a diverged run?); nothing exported")
    with np.errstate(over="ignore"):  # detected next, with the array's name
        stored = value.astype(dtype)
    if not np.isfinite(stored.astype(np.float32)).all():  # float16 stops at 65504
        raise ValueError(f"dtype: array {name} reaches {np.abs(value).max():.4g}, beyond {dtype.name}; "
                         "export as bfloat16 or float32")
    return stored


def export_policy(policy, path: str, dtype: str = "float16") -> dict:
    """Write a learned rollout policy's weights to ONE file, the form in which a policy ships (Sec. V-D).

    The file (flax msgpack: arrays and plain values, no pickle) holds the encoder f, the
    ResNet's params and its batch-norm statistics (`PolicyParams`), all in ``dtype``, and
    beside them the architecture (`PolicyConfig`: image size, action count, widths, blocks,
    stem), the `EXPORT_FORMAT` and where the weights came from. A run's optimiser state is
    not read: it is needed to resume training only (twice the weights for Adam).

    Args:
      policy: what `load_policy` takes (a run directory, an exported file, a shipped name),
        or the ``(LearnedRollout, PolicyParams)`` pair it returns.
      path: the file to write (atomically); ``.msgpack`` by convention, and
        ``pushsort_jax/policies/learned.msgpack`` of a source checkout to ship it as ``"learned"``.
      dtype: ``"float16"`` (half of float32's bytes; at most 65504: a larger weight is a
        ValueError naming the array), ``"bfloat16"`` (the same bytes with float32's range,
        3 fewer mantissa bits) or ``"float32"`` (lossless). float16 is the default: on the
        paper-sized network its logits moved 10x less than bfloat16's (max 0.018 against
        0.18; argmax 64 of 64 states against 63; studies/policy_export/policy_export.py).

    Returns ``dict(path, dtype, bytes, parameters, config, source)``.
    """
    if dtype not in EXPORT_DTYPES:
        raise ValueError(f"dtype: expected one of {', '.join(EXPORT_DTYPES)}, got {dtype!r}")
    if isinstance(policy, tuple):
        rollout, params = policy
        if not isinstance(rollout, LearnedRollout) or not isinstance(params, PolicyParams):
            raise ValueError("policy: expected load_policy's (LearnedRollout, PolicyParams) pair, a path or a name")
        config, source = rollout.config, {}
    else:
        config, params, source = _read_policy(policy, None)
    weights = _flat({part: getattr(params, part) for part in POLICY_PARTS})
    if isinstance(policy, tuple):  # the same checks a load makes, so that a file never disagrees with its config
        _fill("policy", policy_checkpoint_target(config), weights)
    storage = EXPORT_DTYPES[dtype]
    arrays = {name: _rounded(name, value, storage) for name, value in weights.items() if not _is_empty(value)}
    import pushsort_jax

    payload = dict(kind=EXPORT_KIND, format=EXPORT_FORMAT, dtype=dtype, config=config_to_dict(config),
                   version=pushsort_jax.__version__, source=json.loads(json.dumps(source)),
                   params=flax.traverse_util.unflatten_dict(arrays, sep="/"))
    directory = os.path.dirname(os.path.abspath(path))
    files.make_dir(directory, field="path")
    with files.atomic_open(path, "wb") as f:
        f.write(flax.serialization.msgpack_serialize(payload))
    return dict(path=path, dtype=dtype, bytes=os.path.getsize(path), parameters=count_parameters(list(arrays.values())),
                config=payload["config"], source=payload["source"])
