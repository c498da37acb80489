"""The configs of the three training stages and their presets (`PRESETS`)."""

from __future__ import annotations

import dataclasses
from typing import Sequence

from pushsort_jax import episode as episode_lib
from pushsort_jax import mcts as mcts_lib
from pushsort_jax import policy as policy_lib
from pushsort_jax.policy import AutoencoderConfig, PolicyConfig


SEED_OFFSET = 1_000_000
"""Training scenes use seeds from here up, so they never coincide with evaluation scenes."""

KEY_IMPL = "rbg"
"""PRNG of the weights' initialisation and of the autoencoder's images. XLA:CPU compiles the
threefry random ops of flax's initialisers several times slower (37 s against 6 s for the
tiny autoencoder, measured); RBG keys are deterministic on a backend, but the images of a
seed differ between CPU and GPU. The planner's keys stay threefry (`collect`)."""


@dataclasses.dataclass(frozen=True)
class ImageDistribution:
    """Random cube scenes for the autoencoder's images (`sample_image_scene`).

    Attributes:
      objects: ``(low, high)`` number of cubes, inclusive (paper: 20-30).
      classes: ``(low, high)`` number of classes, inclusive.
      obstacles: ``(low, high)`` number of obstacles, inclusive.
      packing: ``(low, high)`` fraction of the central square covered by cubes, drawn per image.
      workspace: ``(width, height)`` in metres.
      candidates: proposals per object; an object none of whose proposals fits is left out.
    """

    objects: tuple[int, int] = (20, 30)
    classes: tuple[int, int] = (2, 4)
    obstacles: tuple[int, int] = (0, 3)
    packing: tuple[float, float] = (0.2, 0.45)
    workspace: tuple[float, float] = (0.5, 0.5)
    candidates: int = 64

    def __post_init__(self):
        for name, minimum in (("objects", 1), ("classes", 1), ("obstacles", 0)):
            low, high = getattr(self, name)
            if not minimum <= low <= high:
                raise ValueError(f"{name}: expected {minimum} <= low <= high, got {(low, high)}")
        if not 0 < self.packing[0] <= self.packing[1] < 0.9:
            raise ValueError(f"packing: expected 0 < low <= high < 0.9, got {self.packing}")
        if self.candidates < 1:
            raise ValueError(f"candidates: must be at least 1, got {self.candidates}")


@dataclasses.dataclass(frozen=True)
class AutoencoderTrainConfig:
    """Stage 1: the autoencoder f (Fig. 3).

    Attributes:
      model: the architecture (image size S, code size L).
      images: the scene distribution of the unlabelled images.
      num_images: training images per epoch (paper: 120k).
      val_images: held-out images (index range after the training images).
      batch_size: images per step; an epoch is ``num_images // batch_size`` steps.
      learning_rate: Adam's step size.
      epochs: epochs to train in total (a rerun with more continues).
      seed: seeds the initial weights, the image keys and the shuffling.
    """

    model: AutoencoderConfig = AutoencoderConfig()
    images: ImageDistribution = ImageDistribution()
    num_images: int = 120_000
    val_images: int = 2048
    batch_size: int = 64
    learning_rate: float = 1e-3
    epochs: int = 10
    seed: int = 0


@dataclasses.dataclass(frozen=True)
class CollectConfig:
    """Stage 2: planning experience of pi_roll^0 (Sec. V-D).

    Attributes:
      object_counts: cube counts, one layout each (paper: 16, 20, 24).
      num_classes: |C| (2).
      num_obstacles: random obstacles per scene (paper: one).
      trials: trials per cube count in total: scene seeds ``seed_offset .. seed_offset +
        trials - 1``; a rerun runs only the seeds no shard holds yet.
      batch_trials: lanes: trials planned at once, vmapped (a lane takes the next seed when its trial ends).
      planner: the MCTS of the data-collecting planner.
      max_steps: step cap of an episode.
      lam: lambda of the reward.
      engine: physics engine name, or a pair ``PLAN+EXECUTE`` (`engines.resolve_pair`): the search's
        engine, then the one that executes the chosen push (``warp+mujoco`` on a GPU).
      solved_only: record only solved episodes' transitions (the paper); False records all.
      seed_offset: first scene seed (see `SEED_OFFSET`).
      scene_workers: processes that sample scenes (0: in this process; -1: one per CPU).
      segment_actions: actions per jitted segment of the lanes (`episode.continue_episode`):
        after each, ended trials are written and their lanes refilled, the lanes are saved
        (``inflight-n<N>.npz``) and the time budget is checked, so an interrupted run loses at
        most one segment and a rerun continues it. The segment length changes no result.
    """

    object_counts: tuple[int, ...] = (16, 20, 24)
    num_classes: int = 2
    num_obstacles: int = 1
    trials: int = 300
    batch_trials: int = 16
    planner: mcts_lib.MCTSConfig = mcts_lib.MCTSConfig(max_iterations=500, num_leaves=8, rollout_depth=3)
    max_steps: int = 150
    lam: float = episode_lib.DEFAULT_LAMBDA
    engine: str = "mujoco"
    solved_only: bool = True
    seed_offset: int = SEED_OFFSET
    scene_workers: int = -1
    segment_actions: int = 8


@dataclasses.dataclass(frozen=True)
class PolicyTrainConfig:
    """Stage 3: the ResNet-18 policy with the encoder frozen (Fig. 4).

    Attributes:
      model: the policy architecture; ``model.autoencoder`` must match the encoder run's.
      batch_size: transitions per step.
      learning_rate: AdamW's step size.
      weight_decay: AdamW's decoupled weight decay.
      epochs: epochs in total (a rerun with more continues).
      val_fraction: fraction of episodes held out (whole episodes, so no state of a held-out
        episode is seen in training).
      seed: seeds the weights, the split and the shuffling.
    """

    model: PolicyConfig = PolicyConfig()
    batch_size: int = 128
    learning_rate: float = 1e-3
    weight_decay: float = 1e-4
    epochs: int = 30
    val_fraction: float = 0.1
    seed: int = 0


@dataclasses.dataclass(frozen=True)
class Preset:
    """One configuration of all three stages."""

    autoencoder: AutoencoderTrainConfig
    collect: CollectConfig
    policy: PolicyTrainConfig


_TINY_AE = AutoencoderConfig(image_size=64, latent_size=16, latent_channels=3, widths=(8, 16))
PRESETS: dict[str, Preset] = {
    "tiny": Preset(
        autoencoder=AutoencoderTrainConfig(
            model=_TINY_AE, images=ImageDistribution(objects=(6, 10), obstacles=(0, 2), candidates=16),
            num_images=256, val_images=64, batch_size=32, learning_rate=3e-3, epochs=3),
        collect=CollectConfig(
            object_counts=(6,), trials=4, batch_trials=4,
            planner=mcts_lib.MCTSConfig(max_iterations=64, num_leaves=8, rollout_depth=2), max_steps=30,
            scene_workers=0),
        policy=PolicyTrainConfig(
            model=PolicyConfig(autoencoder=_TINY_AE, stage_sizes=(1, 1), width=8),
            batch_size=16, learning_rate=3e-3, epochs=4, val_fraction=0.25),
    ),
    "full": Preset(
        autoencoder=AutoencoderTrainConfig(),
        collect=CollectConfig(),
        policy=PolicyTrainConfig(),
    ),
}

# Fields that may change between a run and its resumption. A data set may grow on another engine
# (the C engine on a CPU, then MuJoCo Warp on a GPU): each shard's meta names the engine that
# simulated it, and a batch in flight resumes only on its own.
_RESUMABLE = ("epochs",)
_EXTENDABLE = ("trials", "batch_trials", "object_counts", "scene_workers", "segment_actions", "engine")


def _identity(config, exclude: Sequence[str]) -> dict:
    data = policy_lib.config_to_dict(config)
    return {k: v for k, v in data.items() if k not in exclude}
