"""The networks of the learned rollout policy pi_roll (Sec. V-D, Fig. 3, Fig. 4): the autoencoder
that codes a rendered state, the ResNet-18 policy over the 10 actions, their configs and weights.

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
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from pushsort_jax import render as render_lib
from pushsort_jax import world as world_lib
from pushsort_jax.pytree import pytree_dataclass
from pushsort_jax.world import Layout, SceneArrays, WorldState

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
        # Centred on the blank floor: the floor is zero, the objects are what the code must carry.
        x = images - jnp.asarray(render_lib.FLOOR_COLOR)
        for width in self.config.widths:
            x = nn.relu(nn.Conv(width, (4, 4), strides=(2, 2), padding="SAME")(x))
        return nn.sigmoid(nn.Conv(self.config.latent_channels, (3, 3), padding="SAME")(x))


class Decoder(nn.Module):
    """``[B, L, L, C] -> [B, S, S, 3]``, colours in about [0, 1] (Fig. 3, right half), mirroring `Encoder`."""

    config: AutoencoderConfig

    @nn.compact
    def __call__(self, latents: jax.Array) -> jax.Array:
        widths = self.config.widths
        x = nn.relu(nn.Conv(widths[-1] if widths else 16, (3, 3), padding="SAME")(latents))
        for width in reversed(widths):
            x = nn.relu(nn.ConvTranspose(width, (4, 4), strides=(2, 2), padding="SAME")(x))
        # The blank floor plus a linear correction, not a sigmoid: most target pixels are the
        # white floor (1.0), which a sigmoid reaches only when saturated, where its gradient
        # vanishes; trained with MSE at the paper's scale, the sigmoid decoder collapsed to a
        # blank floor (validation MSE equal to the baseline's). This one starts at the baseline.
        return jnp.asarray(render_lib.FLOOR_COLOR) + nn.Conv(3, (3, 3), padding="SAME")(x)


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


POLICY_PARTS = ("encoder", "network", "batch_stats")
"""What the planner needs of a policy run: the optimiser state stays in the run directory."""
