"""Training the learned rollout policy (Sec. V-D): autoencoder, planning data, ResNet-18.

Three stages, each a library function behind ``pushsort train ...`` (`train_cli.py`):

1. `train_autoencoder`: the convolutional autoencoder f of Fig. 3 with mean-squared
   reconstruction loss, on unlabelled images of random cube scenes (paper: 120k images of
   20-30 cubes). The scenes come from `sample_image_scene`, a JAX rejection sampler of the
   same kind of scene as `scene.sample_scene` (non-overlapping cubes of 2-4 classes in a
   central square, 0-3 obstacles of at most two cube areas, the pusher beside the clump),
   drawn on the device for each batch from a fixed key per image index: no image is stored,
   and image i is the same in every epoch and after a resume. The packing density is drawn
   from ``packing`` per image, so that spread-out (partly sorted) states are covered too.
2. `collect`: Algorithm 1 with the uniform rollout policy pi_roll^0 on 16, 20 and 24 cubes
   with one random obstacle, ``batch_trials`` trials per vmapped `episode.run_episode`. For
   every executed transition of every solved episode it records the state before the action
   (object poses, pusher pose x_R), the trial's classes and obstacles, the root's Q(A) of
   Eq. (10) and the a-priori valid actions. It stores poses, not images: I(x) is rendered at
   training time (`render.py` is cheap next to the networks, and a 256x256x3 image is ~200x
   the bytes of a 24-cube state). Each batch becomes one shard ``n{N}_s{first}-{last}.npz``,
   written atomically (temporary file, then `os.replace`); a rerun skips the seeds that
   shards already hold, so a larger ``trials`` extends a data set.
3. `train_policy`: ResNet-18 (`policy.ResNetPolicy`) on (x_R, f(I(x))) with the encoder
   frozen, cross-entropy towards P(a_i) = Q(a_i) / sum_a Q(a). The encoder codes x~ of all
   transitions are computed once per run. The softmax runs over the a-priori valid actions
   only, as in the search, which masks the others to -inf.

Every training run writes to ``--out``: ``config.json`` (architecture and hyperparameters),
orbax checkpoints after every epoch (`policy.Checkpointer`), ``history.json`` and a plot
``loss.png`` of the loss curves. A rerun of the same command resumes after the last complete
checkpoint; a larger ``epochs`` continues training; any other difference is an error naming
the field. Presets: `PRESETS` (``tiny`` runs on a CPU in seconds and is what CI runs;
``full`` is the paper's scale, for a GPU; see training/README.md).
"""

from __future__ import annotations

import dataclasses
import functools
import glob
import json
import math
import os
import sys
import time
import types
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from pushsort_jax import episode as episode_lib
from pushsort_jax import files
from pushsort_jax import mcts as mcts_lib
from pushsort_jax import policy as policy_lib
from pushsort_jax import render as render_lib
from pushsort_jax import scene as scene_lib
from pushsort_jax import world as world_lib
from pushsort_jax.policy import AutoencoderConfig, CheckpointError, Checkpointer, PolicyConfig
from pushsort_jax.pytree import stack
from pushsort_jax.world import SceneArrays, WorldState

SEED_OFFSET = 1_000_000
"""Training scenes use seeds from here up, so they never coincide with evaluation scenes."""

KEY_IMPL = "rbg"
"""PRNG of the weights' initialisation and of the autoencoder's images. XLA:CPU compiles the
threefry random ops of flax's initialisers several times slower (37 s against 6 s for the
tiny autoencoder, measured); RBG keys are deterministic on a backend, but the images of a
seed differ between CPU and GPU. The planner's keys stay threefry (`collect`)."""


# ----------------------------------------------------------------------------------------
# Configs and presets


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
      batch_trials: trials per vmapped `episode.run_episode` (and per shard).
      planner: the MCTS of the data-collecting planner.
      max_steps: step cap of an episode.
      lam: lambda of the reward.
      engine: physics engine name (`engines.resolve_engine`).
      solved_only: record only solved episodes' transitions (the paper); False records all.
      seed_offset: first scene seed (see `SEED_OFFSET`).
      scene_workers: processes that sample scenes (0: in this process; -1: one per CPU).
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

# Fields that may change between a run and its resumption.
_RESUMABLE = ("epochs",)
_EXTENDABLE = ("trials", "batch_trials", "object_counts", "scene_workers")


def _identity(config, exclude: Sequence[str]) -> dict:
    data = policy_lib.config_to_dict(config)
    return {k: v for k, v in data.items() if k not in exclude}


# ----------------------------------------------------------------------------------------
# Scenes for the autoencoder, sampled in JAX


def _boxes_overlap(centre_a, yaw_a, half_a, centre_b, yaw_b, half_b, gap) -> jax.Array:
    """Separating-axis test of two rotated rectangles: True unless some edge normal separates
    them by more than ``gap``. (Centres ``[2]``, yaws ``[]``, half extents ``[2]``.)"""
    def frame(yaw):
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        return jnp.array([[c, s], [-s, c]])  # rows: the rectangle's x and y axes

    fa, fb = frame(yaw_a), frame(yaw_b)
    axes = jnp.concatenate([fa, fb])  # [4, 2]
    reach_a = jnp.abs(axes @ fa.T) @ half_a  # half-width of a's projection on every axis
    reach_b = jnp.abs(axes @ fb.T) @ half_b
    return jnp.all(jnp.abs(axes @ (centre_b - centre_a)) <= reach_a + reach_b + gap)


def _first(ok: jax.Array) -> tuple[jax.Array, jax.Array]:
    return jnp.argmax(ok), jnp.any(ok)


def sample_image_scene(dist: ImageDistribution, key: jax.Array) -> tuple[SceneArrays, WorldState]:
    """One random cube scene, padded to ``dist.objects[1]`` objects and ``dist.obstacles[1]``
    obstacles (class -1 / half extents 0 mark empty slots, which `render` skips).

    The counts of cubes, classes and obstacles and the packing density are drawn per scene;
    cubes are placed one by one at the first of ``candidates`` uniform proposals in the
    central square that keeps 1 mm from every placed cube, obstacles (area 0.5-2 cube areas,
    aspect ratio 1-4, Sec. VI-A) 3 cm from cubes and each other, and the pusher (heading a
    multiple of 45 degrees) 1 cm from everything and, where a proposal allows, within 6 cm of
    a cube. A cube with no fitting proposal is left out. For ONE scene; vmap it.
    """
    n_slots, m_slots = dist.objects[1], dist.obstacles[1]
    w, h = dist.workspace
    cube = scene_lib.CUBE_SIZE
    r = dist.candidates
    # All random numbers in a few draws up front: threefry inlined in every scan body
    # would make the program several times slower to compile.
    k_counts, k_cubes, k_classes, k_obstacles, k_pusher = jax.random.split(key, 5)
    counts = jax.random.uniform(k_counts, (4,))
    n = dist.objects[0] + jnp.floor(counts[0] * (dist.objects[1] - dist.objects[0] + 1)).astype(jnp.int32)
    num_classes = dist.classes[0] + jnp.floor(counts[1] * (dist.classes[1] - dist.classes[0] + 1)).astype(jnp.int32)
    m = dist.obstacles[0] + jnp.floor(counts[2] * (dist.obstacles[1] - dist.obstacles[0] + 1)).astype(jnp.int32)
    packing = dist.packing[0] + counts[3] * (dist.packing[1] - dist.packing[0])
    margin = scene_lib.shape_radius("cube")
    side = jnp.minimum(jnp.sqrt(n * cube**2 / packing), min(w, h) - 2 * margin)
    half_cube = jnp.full(2, cube / 2)
    cube_draws = jax.random.uniform(k_cubes, (n_slots, r, 3))
    obstacle_draws = jax.random.uniform(k_obstacles, (m_slots, r, 6))
    pusher_draws = jax.random.uniform(k_pusher, (r, 3))

    def inside(centre, yaw, half, shrink):
        c, s = jnp.abs(jnp.cos(yaw)), jnp.abs(jnp.sin(yaw))
        reach = jnp.array([c * half[0] + s * half[1], s * half[0] + c * half[1]])
        return jnp.all(jnp.abs(centre) + reach <= (jnp.array([w, h]) - shrink) / 2)

    def clash(box, boxes, present, gap):
        hits = jax.vmap(lambda c, y, hf: _boxes_overlap(*box, c, y, hf, gap))(*boxes)
        return jnp.any(hits & present)

    cube_halves = jnp.broadcast_to(half_cube, (n_slots, 2))

    def place_cube(carry, inputs):
        centres, yaws, placed = carry
        i, u = inputs
        xy = (u[:, :2] - 0.5) * side
        yaw = (u[:, 2] * 2 - 1) * math.pi
        ok = jax.vmap(lambda c, y: inside(c, y, half_cube, 0.002)
                      & ~clash((c, y, half_cube), (centres, yaws, cube_halves), placed, 0.001))(xy, yaw)
        j, found = _first(ok)
        found = found & (i < n)
        carry = (centres.at[i].set(xy[j]), yaws.at[i].set(yaw[j]), placed.at[i].set(found))
        return carry, None

    (centres, yaws, placed), _ = jax.lax.scan(
        place_cube, (jnp.zeros((n_slots, 2)), jnp.zeros(n_slots), jnp.zeros(n_slots, bool)),
        (jnp.arange(n_slots), cube_draws))
    cubes = (centres, yaws, cube_halves)
    poses = jnp.concatenate([centres, yaws[:, None]], 1)
    classes = jax.random.permutation(k_classes, jnp.arange(n_slots) % num_classes)
    classes = jnp.where(placed, classes, -1).astype(jnp.int32)

    def place_obstacle(carry, inputs):
        o_centres, o_yaws, o_halves, present = carry
        index, u = inputs
        area = (0.5 + 1.5 * u[:, 0]) * cube**2
        aspect = 1.0 + 3.0 * u[:, 1]
        hx = jnp.sqrt(area * aspect) / 2
        half = jnp.stack([hx, area / (4 * hx)], 1)
        centre = (u[:, 2:4] - 0.5) * jnp.array([w - 0.06, h - 0.06])
        yaw = (u[:, 4] * 2 - 1) * math.pi
        ok = jax.vmap(lambda c, y, hf: inside(c, y, hf, 0.01) & ~clash((c, y, hf), cubes, placed, 0.03)
                      & ~clash((c, y, hf), (o_centres, o_yaws, o_halves), present, 0.03))(centre, yaw, half)
        j, found = _first(ok)
        found = found & (index < m)
        carry = (o_centres.at[index].set(centre[j]), o_yaws.at[index].set(yaw[j]),
                 o_halves.at[index].set(jnp.where(found, half[j], 0.0)), present.at[index].set(found))
        return carry, None

    (o_centres, o_yaws, o_halves, o_present), _ = jax.lax.scan(
        place_obstacle, (jnp.zeros((m_slots, 2)), jnp.zeros(m_slots), jnp.zeros((m_slots, 2)), jnp.zeros(m_slots, bool)),
        (jnp.arange(m_slots), obstacle_draws))
    obstacles = (o_centres, o_yaws, o_halves)

    xy = (pusher_draws[:, :2] - 0.5) * jnp.array([w - 0.08, h - 0.08])
    yaw = jnp.floor(pusher_draws[:, 2] * 8) * (math.pi / 4)
    pusher_half = jnp.asarray(scene_lib.PUSHER_HALF_EXTENTS)
    free = jax.vmap(lambda c, y: ~clash((c, y, pusher_half), cubes, placed, 0.01)
                    & ~clash((c, y, pusher_half), obstacles, o_present, 0.01))(xy, yaw)
    near = jax.vmap(lambda c, y: clash((c, y, pusher_half), cubes, placed, 0.06))(xy, yaw)
    j = jnp.argmax(2 * (free & near) + free)
    arrays = SceneArrays(classes=classes, obstacle_poses=jnp.concatenate([o_centres, o_yaws[:, None]], 1),
                         obstacle_half_extents=o_halves, friction_scale=jnp.ones(n_slots))
    state = WorldState(object_poses=poses, pusher_pose=jnp.concatenate([xy[j], yaw[j, None]]))
    return arrays, state


def image_layout(dist: ImageDistribution) -> world_lib.Layout:
    """The padded cube layout that draws every scene of ``dist``."""
    return render_lib.padded_layout(dist.objects[1], dist.obstacles[1], dist.workspace)


def sample_images(config: AutoencoderTrainConfig, data_key: jax.Array, indices: jax.Array) -> jax.Array:
    """Images ``[B, S, S, 3]`` number ``indices [B]`` of the autoencoder's data set (pure)."""
    layout = image_layout(config.images)

    def one(index):
        arrays, state = sample_image_scene(config.images, jax.random.fold_in(data_key, index))
        return render_lib.render_layout(layout, arrays, state, config.model.image_size)

    return jax.vmap(one)(indices)


# ----------------------------------------------------------------------------------------
# The epoch loop shared by both trainers


def _log(message: str) -> None:
    print(message, flush=True)


def _progress(epoch: int, epochs: int, done: int, total: int, loss: float) -> None:
    """An in-place progress bar, only on a terminal (a log file gets the per-epoch lines)."""
    if not sys.stdout.isatty():
        return
    filled = int(30 * done / max(total, 1))
    sys.stdout.write(f"\repoch {epoch}/{epochs} [{'#' * filled}{'.' * (30 - filled)}] {done}/{total} loss {loss:.5f}")
    sys.stdout.flush()
    if done == total:
        sys.stdout.write("\r" + " " * 80 + "\r")


def plot_history(path: str, history: list[dict], title: str, keys=("train_loss", "val_loss")) -> None:
    """Write the loss curves of ``history`` (one dict per epoch) as a PNG, atomically."""
    from pushsort_jax.show import figure

    fig = figure(5, 3.5)
    ax = fig.add_subplot()
    epochs = [row["epoch"] for row in history]
    for key in keys:
        values = [row.get(key) for row in history]
        if any(v is not None for v in values):
            ax.plot(epochs, values, marker="o", label=key.replace("_", " "))
    baseline = history[-1].get("baseline_val_loss") if history else None
    if baseline is not None:
        ax.axhline(baseline, ls="--", c="0.5", label="baseline (val)")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with files.atomic_open(path, "wb") as f:
        fig.savefig(f, format="png", dpi=100)


def _epoch_loop(store: Checkpointer, state: dict, epochs: int, run_epoch: Callable, title: str,
                time_budget: float | None, extra: dict | None = None) -> dict:
    """Resume from ``store``'s last checkpoint, then run ``run_epoch(epoch, state) -> (state,
    row)`` for the remaining epochs, checkpointing, logging and plotting after each.

    Returns a summary: ``history``, ``start_epoch`` (the first epoch run now), ``epochs_done``,
    ``stopped_early`` (time budget), ``out`` and the final ``state``.
    """
    history: list[dict] = []
    start = 1
    if store.exists():
        store.check_config()
        latest = store.latest_epoch()
        if latest is not None:
            state, meta = store.restore(state)
            history = list(meta.get("history", []))
            start = latest + 1
            _log(f"resuming {store.directory} from its epoch-{latest} checkpoint; starting at epoch {start}")
    t_start = time.perf_counter()
    stopped = False
    last = start - 1
    for epoch in range(start, epochs + 1):
        t0 = time.perf_counter()
        state, row = run_epoch(epoch, state)
        row = dict(epoch=epoch, seconds=round(time.perf_counter() - t0, 3), **row)
        history.append(row)
        store.save(epoch, state, dict(epoch=epoch, history=history, **(extra or {})))
        files.write_json(os.path.join(store.directory, "history.json"), history)
        plot_history(os.path.join(store.directory, "loss.png"), history, title)
        metrics = "  ".join(f"{k.replace('_', ' ')} {v:.5f}" for k, v in row.items()
                            if k not in ("epoch", "seconds") and isinstance(v, float))
        _log(f"epoch {epoch}/{epochs}  {metrics}  {row['seconds']:.1f}s  (checkpoint {epoch} saved)")
        last = epoch
        elapsed = time.perf_counter() - t_start
        if time_budget is not None and epoch < epochs and elapsed + row["seconds"] > time_budget:
            _log(f"stopping after epoch {epoch}: the time budget of {time_budget:.0f}s would run out; "
                 "rerun the same command to continue")
            stopped = True
            break
    if start > epochs:
        _log(f"{store.directory} already holds {start - 1} epochs (asked for {epochs}); nothing to do")
    store.close()
    return dict(history=history, start_epoch=start, epochs_done=last, stopped_early=stopped, out=store.directory,
                state=state)


# ----------------------------------------------------------------------------------------
# Stage 1: the autoencoder


def _check_positive(config, names):
    for name in names:
        value = getattr(config, name)
        if not value > 0:
            raise ValueError(f"{name}: must be positive, got {value}")


@functools.lru_cache(maxsize=4)
def _autoencoder_program(config: AutoencoderTrainConfig):
    """The jitted functions of an autoencoder run (cached: a resumed run in the same process,
    e.g. a test, reuses the compiled programs). ``config.epochs`` is not used."""
    model = policy_lib.Autoencoder(config.model)
    tx = optax.adam(config.learning_rate)
    root = jax.random.key(config.seed, impl=KEY_IMPL)
    init_key, data_key = jax.random.fold_in(root, 0), jax.random.fold_in(root, 1)

    def loss_fn(params, images):
        recon, _ = model.apply({"params": params}, images)
        return jnp.mean((recon - images) ** 2)

    def train_step(state, images):
        loss, grads = jax.value_and_grad(loss_fn)(state["params"], images)
        updates, opt_state = tx.update(grads, state["opt_state"], state["params"])
        return dict(params=optax.apply_updates(state["params"], updates), opt_state=opt_state), loss

    floor = jnp.asarray(render_lib.FLOOR_COLOR)

    def val_step(params, images):
        return loss_fn(params, images), jnp.mean((images - floor) ** 2)

    init = jax.jit(lambda: policy_lib.init_autoencoder(config.model, init_key))
    # One compiled image generator serves training and validation batches.
    image_batch = jax.jit(functools.partial(sample_images, config, data_key))
    return types.SimpleNamespace(tx=tx, init=init, image_batch=image_batch, train_step=jax.jit(train_step),
                                 val_step=jax.jit(val_step))


def train_autoencoder(config: AutoencoderTrainConfig, out: str, time_budget: float | None = None) -> dict:
    """Train f (Fig. 3) with MSE reconstruction loss; resumable. Returns `_epoch_loop`'s summary.

    Each epoch runs ``num_images // batch_size`` Adam steps over a fresh permutation of the
    image indices, then the validation MSE over ``val_images`` held-out images. The first
    line also reports the validation MSE of a blank-floor image (the trivial baseline).
    """
    _check_positive(config, ("num_images", "val_images", "batch_size", "learning_rate", "epochs"))
    if config.num_images < config.batch_size:
        raise ValueError(f"num_images: must be at least batch_size ({config.batch_size}), got {config.num_images}")
    store = Checkpointer(out, "autoencoder", dict(model=policy_lib.config_to_dict(config.model),
                                                  train=_identity(config, _RESUMABLE + ("model",))))
    if store.exists():
        store.check_config()  # before compiling anything
    program = _autoencoder_program(dataclasses.replace(config, epochs=1))
    params = program.init()
    state = dict(params=params, opt_state=program.tx.init(params))
    image_batch, train_step, val_step = program.image_batch, program.train_step, program.val_step

    steps = config.num_images // config.batch_size
    val_batches = [np.arange(config.num_images + s, config.num_images + min(s + config.batch_size, config.val_images))
                   for s in range(0, config.val_images, config.batch_size)]
    # Equal-sized validation batches: the last one wraps around (weights keep the mean exact).
    val_weights = [len(b) for b in val_batches]
    val_batches = [np.resize(b, config.batch_size) for b in val_batches]

    def run_epoch(epoch, state):
        order = np.random.default_rng([config.seed, epoch]).permutation(config.num_images)
        losses = []
        for s in range(steps):
            state, loss = train_step(state, image_batch(jnp.asarray(order[s * config.batch_size:(s + 1) * config.batch_size])))
            losses.append(loss)
            if sys.stdout.isatty():
                _progress(epoch, config.epochs, s + 1, steps, float(loss))
        val, blank = 0.0, 0.0
        for batch, weight in zip(val_batches, val_weights):
            v, b = val_step(state["params"], image_batch(jnp.asarray(batch)))
            val, blank = val + float(v) * weight, blank + float(b) * weight
        return state, dict(train_loss=float(jnp.mean(jnp.stack(losses))), val_loss=val / config.val_images,
                           baseline_val_loss=blank / config.val_images)

    _log(f"autoencoder: {config.num_images} images of {config.images.objects[0]}-{config.images.objects[1]} cubes, "
         f"{config.model.image_size}x{config.model.image_size} -> {config.model.latent_size}x{config.model.latent_size}"
         f"x{config.model.latent_channels}, {policy_lib.count_parameters(params)} parameters, "
         f"device {jax.devices()[0].platform}")
    return _epoch_loop(store, state, config.epochs, run_epoch, "autoencoder: reconstruction MSE", time_budget)


def load_encoder(path: str, expect: AutoencoderConfig | None = None) -> tuple[AutoencoderConfig, dict]:
    """``(config, encoder params)`` of an autoencoder run directory; `CheckpointError` naming
    ``config.json`` and the field if ``expect`` differs (e.g. the image size)."""
    store = Checkpointer(path, "autoencoder")
    stored = store.read_config()
    try:
        config = policy_lib.autoencoder_config_from_dict(stored["model"])
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"{store.config_path}: not a valid autoencoder config ({err})") from None
    if expect is not None:
        mismatches = policy_lib.config_mismatches(policy_lib.config_to_dict(expect), policy_lib.config_to_dict(config))
        if mismatches:
            raise CheckpointError(f"{store.config_path}: mismatched checkpoint: " + "; ".join(mismatches))
    target = dict(params=jax.eval_shape(functools.partial(policy_lib.init_autoencoder, config), jax.random.key(0)))
    try:
        state, _ = store.restore(target, only=("params",))
    finally:
        store.close()
    return config, state["params"]["encoder"]


# ----------------------------------------------------------------------------------------
# Stage 2: planning data


@functools.lru_cache(maxsize=8)
def _runner(problem: episode_lib.Problem, config: episode_lib.PlannerConfig):
    return jax.jit(jax.vmap(functools.partial(episode_lib.run_episode, problem, config)))


@functools.lru_cache(maxsize=8)
def _mask_fn(world: world_lib.World):
    return jax.jit(jax.vmap(functools.partial(world_lib.action_mask, world)))


def _scene_distribution(config: CollectConfig, num_objects: int) -> scene_lib.SceneDistribution:
    return scene_lib.SceneDistribution(num_objects=num_objects, num_classes=config.num_classes,
                                       num_obstacles=config.num_obstacles)


def _cpu_only():
    jax.config.update("jax_platforms", "cpu")


def _sample(args):
    dist, seed = args
    return scene_lib.sample_scene(dist, seed=seed)


def _sample_scenes(dist: scene_lib.SceneDistribution, seeds: Sequence[int], workers: int) -> list:
    if workers == 0 or len(seeds) < 2:
        return [scene_lib.sample_scene(dist, seed=s) for s in seeds]
    import concurrent.futures
    import multiprocessing

    workers = os.cpu_count() if workers < 0 else workers
    with concurrent.futures.ProcessPoolExecutor(min(workers, len(seeds)), mp_context=multiprocessing.get_context("spawn"),
                                                initializer=_cpu_only) as pool:
        return list(pool.map(_sample, [(dist, s) for s in seeds]))


def shard_seeds(directory: str, num_objects: int) -> set[int]:
    """Scene seeds that the shards of ``directory`` hold for ``num_objects`` cubes."""
    seeds: set[int] = set()
    for path in glob.glob(os.path.join(directory, f"n{num_objects:02d}_s*.npz")):
        with np.load(path) as shard:
            seeds.update(int(s) for s in shard["seeds"])
    return seeds


def collect(config: CollectConfig, out: str, time_budget: float | None = None) -> dict:
    """Run Algorithm 1 with pi_roll^0 and record its transitions as shards (see module docstring).

    Returns ``dict(shards=[paths written], transitions=..., episodes=..., solved=...,
    stopped_early=...)``. Shard arrays (E episodes of the batch, T recorded transitions):
    ``seeds [E]``, ``success [E]``, ``steps [E]``, ``failure [E]``, ``classes [E, N]``,
    ``obstacle_poses [E, M, 3]``, ``obstacle_half_extents [E, M, 2]``; ``episode [T]`` (row
    in the E axis), ``t [T]`` (step index), ``object_poses [T, N, 3]``, ``pusher_pose [T, 3]``,
    ``q_values [T, A]`` (Eq. 10's root exploitation terms), ``valid_mask [T, A]``,
    ``action [T]``; ``meta`` (JSON: the config, N, workspace, versions).
    """
    from pushsort_jax import engines

    if config.trials < 1 or config.batch_trials < 1:
        raise ValueError(f"trials and batch_trials: must be at least 1, got {config.trials}, {config.batch_trials}")
    if not config.object_counts:
        raise ValueError("object_counts: need at least one cube count")
    engine, push_fn = engines.resolve_engine(config.engine)
    os.makedirs(out, exist_ok=True)
    identity = _identity(config, _EXTENDABLE)
    manifest = os.path.join(out, "collect.json")
    if os.path.exists(manifest):
        with open(manifest) as f:
            stored = json.load(f)
        mismatches = policy_lib.config_mismatches(identity, stored.get("config", {}))
        if mismatches:
            raise CheckpointError(f"{manifest}: mismatched data set: " + "; ".join(mismatches)
                                  + " (collect into another --out)")
    else:
        files.write_json(manifest, dict(kind="collect", config=identity))
    planner = episode_lib.PlannerConfig(planner=config.planner, lam=config.lam, max_steps=config.max_steps)
    written, totals = [], dict(transitions=0, episodes=0, solved=0)
    t_start, last_batch = time.perf_counter(), 0.0
    stopped = False
    _log(f"collect: cubes {list(config.object_counts)}, {config.num_obstacles} obstacle(s), {config.trials} trials each, "
         f"{config.batch_trials} per batch, engine {engine}, n_max {config.planner.max_iterations}, "
         f"K {config.planner.num_leaves}, d_max {config.planner.rollout_depth}, device {jax.devices()[0].platform}")
    for num_objects in config.object_counts:
        dist = _scene_distribution(config, num_objects)
        wanted = range(config.seed_offset, config.seed_offset + config.trials)
        done = shard_seeds(out, num_objects)
        missing = [s for s in wanted if s not in done]
        if not missing:
            _log(f"n={num_objects}: all {config.trials} trials already collected")
        for start in range(0, len(missing), config.batch_trials):
            if time_budget is not None and time.perf_counter() - t_start + last_batch > time_budget:
                stopped = True
                break
            t0 = time.perf_counter()
            seeds = missing[start:start + config.batch_trials]
            specs = _sample_scenes(dist, seeds, config.scene_workers)
            # Pad the batch to a fixed width (one compiled program); padded rows are dropped.
            padded = specs + [specs[-1]] * (config.batch_trials - len(specs))
            world = world_lib.cached_world(world_lib.Layout.of(specs[0]))
            problem = episode_lib.Problem(world=world, num_classes=config.num_classes, eps=specs[0].eps, plan_push=push_fn)
            arrays = stack([world_lib.scene_arrays(s) for s in padded])
            states = stack([world_lib.initial_state(s) for s in padded])
            keys = jax.vmap(lambda s: jax.random.fold_in(jax.random.key(s), num_objects))(
                jnp.asarray([s for s in seeds] + [seeds[-1]] * (len(padded) - len(seeds))))
            result = jax.device_get(_runner(problem, planner)(arrays, states, keys))
            shard = _transitions(config, world, result, arrays, len(seeds))
            shard["seeds"] = np.asarray(seeds, np.int64)
            shard["meta"] = np.asarray(json.dumps(dict(
                config=policy_lib.config_to_dict(config), num_objects=num_objects, shapes=list(world.layout.shapes),
                workspace=list(world.layout.workspace), engine=engine, versions=episode_lib.versions())))
            path = os.path.join(out, f"n{num_objects:02d}_s{seeds[0]:07d}-{seeds[-1]:07d}.npz")
            files.write_npz(path, **shard)
            written.append(path)
            last_batch = time.perf_counter() - t0
            solved = int(shard["success"].sum())
            totals["transitions"] += len(shard["t"])
            totals["episodes"] += len(seeds)
            totals["solved"] += solved
            _log(f"n={num_objects} seeds {seeds[0]}-{seeds[-1]}: solved {solved}/{len(seeds)}, "
                 f"{len(shard['t'])} transitions, {last_batch:.1f}s -> {os.path.basename(path)}")
        if stopped:
            _log("stopping: the time budget would run out; rerun the same command to continue")
            break
    return dict(shards=written, stopped_early=stopped, engine=engine, **totals)


def _transitions(config: CollectConfig, world, result, arrays, num_real: int) -> dict:
    """The recorded transitions of one batch's `EpisodeState` (host arrays)."""
    success = np.asarray(result.success)[:num_real]
    steps = np.asarray(result.step)[:num_real]
    keep = success if config.solved_only else np.ones_like(success)
    rows = [(e, t) for e in range(num_real) if keep[e] for t in range(int(steps[e]))]
    episode = np.asarray([e for e, _ in rows], np.int32)
    step = np.asarray([t for _, t in rows], np.int32)
    object_poses = np.asarray(result.object_poses)[episode, step]
    pusher_pose = np.asarray(result.pusher_poses)[episode, step]
    arrays_np = jax.tree.map(np.asarray, arrays)
    if rows:
        per_row = jax.tree.map(lambda a: jnp.asarray(a[episode]), arrays)
        masks = np.asarray(_mask_fn(world)(per_row, WorldState(object_poses=jnp.asarray(object_poses),
                                                               pusher_pose=jnp.asarray(pusher_pose))))
    else:
        masks = np.zeros((0, world_lib.NUM_ACTIONS), bool)
    return dict(
        success=success, steps=steps, failure=np.asarray(result.failure)[:num_real],
        classes=arrays_np.classes[:num_real], obstacle_poses=arrays_np.obstacle_poses[:num_real],
        obstacle_half_extents=arrays_np.obstacle_half_extents[:num_real],
        episode=episode, t=step, object_poses=object_poses.reshape(len(rows), world.num_objects, 3),
        pusher_pose=pusher_pose.reshape(len(rows), 3),
        q_values=np.asarray(result.q_values)[episode, step].reshape(len(rows), world_lib.NUM_ACTIONS),
        valid_mask=masks, action=np.asarray(result.actions)[episode, step].reshape(len(rows)),
    )


@dataclasses.dataclass(frozen=True)
class TransitionData:
    """Recorded transitions of a data directory, padded to common sizes (host numpy).

    Attributes:
      object_poses: ``[T, N, 3]`` (N = the most cubes of any shard; padding rows are zero).
      pusher_pose: ``[T, 3]`` x_R.
      classes: ``[T, N]`` (-1 = padding, not drawn).
      obstacle_poses: ``[T, M, 3]``; obstacle_half_extents: ``[T, M, 2]`` (0 = padding).
      q_values: ``[T, A]`` Q(A) of Eq. (10); valid_mask: ``[T, A]`` a-priori valid actions.
      episode: ``[T]`` a global episode id (for splits by episode).
      num_objects: ``[T]`` the cube count of the transition's scene.
      workspace: ``(w, h)`` shared by all shards.
    """

    object_poses: np.ndarray
    pusher_pose: np.ndarray
    classes: np.ndarray
    obstacle_poses: np.ndarray
    obstacle_half_extents: np.ndarray
    q_values: np.ndarray
    valid_mask: np.ndarray
    episode: np.ndarray
    num_objects: np.ndarray
    workspace: tuple[float, float]

    def __len__(self) -> int:
        return len(self.episode)

    def targets(self) -> np.ndarray:
        """``[T, A]`` P(a_i) = Q(a_i) / sum_a Q(a) (Sec. V-D)."""
        q = np.maximum(self.q_values, 0.0)
        return q / np.maximum(q.sum(1, keepdims=True), 1e-12)


def load_transitions(directory: str) -> TransitionData:
    """All transitions of the shards in ``directory`` (only those with sum Q > 0)."""
    paths = sorted(glob.glob(os.path.join(directory, "n*_s*.npz")))
    if not paths:
        raise CheckpointError(f"{directory}: holds no data shards (n*_s*.npz); run `pushsort train collect` first")
    shards = []
    for path in paths:
        try:
            with np.load(path) as f:
                shards.append((path, {k: f[k] for k in f.files}))
        except Exception as err:
            raise CheckpointError(f"{path}: unreadable or truncated shard ({type(err).__name__}: {err})") from None
    metas = [json.loads(str(s["meta"])) for _, s in shards]
    workspaces = {tuple(m["workspace"]) for m in metas}
    if len(workspaces) != 1:
        raise CheckpointError(f"{directory}: shards of different workspaces {sorted(workspaces)}")
    for (path, _), meta in zip(shards, metas):
        if set(meta["shapes"]) != {"cube"}:
            raise CheckpointError(f"{path}: holds non-cube objects; the padded renderer draws cubes only")
    n = max(s["object_poses"].shape[1] for _, s in shards)
    m = max(s["obstacle_poses"].shape[1] for _, s in shards)
    cols = {k: [] for k in ("object_poses", "pusher_pose", "classes", "obstacle_poses", "obstacle_half_extents",
                            "q_values", "valid_mask", "episode", "num_objects")}
    episode_base = 0
    for _, s in shards:
        e, count, n_s, m_s = s["episode"], len(s["episode"]), s["object_poses"].shape[1], s["obstacle_poses"].shape[1]
        cols["object_poses"].append(np.pad(s["object_poses"], ((0, 0), (0, n - n_s), (0, 0))))
        cols["pusher_pose"].append(s["pusher_pose"])
        cols["classes"].append(np.pad(s["classes"][e], ((0, 0), (0, n - n_s)), constant_values=-1))
        cols["obstacle_poses"].append(np.pad(s["obstacle_poses"][e], ((0, 0), (0, m - m_s), (0, 0))))
        cols["obstacle_half_extents"].append(np.pad(s["obstacle_half_extents"][e], ((0, 0), (0, m - m_s), (0, 0))))
        cols["q_values"].append(s["q_values"])
        cols["valid_mask"].append(s["valid_mask"])
        cols["episode"].append(e + episode_base)
        cols["num_objects"].append(np.full(count, n_s))
        episode_base += len(s["seeds"])
    data = {k: np.concatenate(v) for k, v in cols.items()}
    keep = np.maximum(data["q_values"], 0).sum(1) > 0
    data = {k: v[keep] for k, v in data.items()}
    return TransitionData(workspace=workspaces.pop(), **data)


# ----------------------------------------------------------------------------------------
# Stage 3: the policy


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
        params = policy_lib.PolicyParams(encoder=state["encoder"], network=state["network"], batch_stats=state["batch_stats"])
        logits = policy_lib.network_logits(config.model, params, batch["latents"], batch["poses"])
        ce = masked_cross_entropy(logits, batch["targets"], batch["valid"])
        uniform = masked_cross_entropy(jnp.zeros_like(logits), batch["targets"], batch["valid"])
        masked = jnp.where(batch["valid"], logits, -jnp.inf)
        # Agreement: the policy's favourite is one of Q's best actions (ties are common).
        chosen = jnp.take_along_axis(batch["targets"], jnp.argmax(masked, -1)[:, None], axis=-1)[:, 0]
        agree = chosen >= jnp.max(batch["targets"], -1) - 1e-6
        return ce, uniform, agree

    init = jax.jit(lambda: policy_lib.init_policy_network(config.model, init_key))
    return types.SimpleNamespace(tx=tx, init=init, train_step=jax.jit(train_step), eval_step=jax.jit(eval_step))


def train_policy(config: PolicyTrainConfig, data_dir: str, encoder_dir: str, out: str,
                 time_budget: float | None = None) -> dict:
    """Train the ResNet policy on recorded transitions with the encoder frozen; resumable.

    The run directory's checkpoints hold the encoder too, so `policy.load_policy(out)` needs
    nothing else. Per epoch: the mean training cross-entropy, the validation cross-entropy,
    the validation agreement of the policy's and Q's argmax, and (as baseline) the
    validation cross-entropy of the uniform policy over the valid actions.
    """
    _check_positive(config, ("batch_size", "learning_rate", "epochs"))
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
            return None, None, None
        sums = np.zeros(3)
        for batch, _, count in batches(rows):
            ce, uniform, agree = (np.asarray(x)[:count] for x in eval_step(state, tensors, batch))
            sums += (ce.sum(), uniform.sum(), agree.sum())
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
        val, uniform, agree = evaluate(state, val_rows)
        row = dict(train_loss=float(sum(losses) / weights_seen), val_loss=val, val_agreement=agree,
                   baseline_val_loss=uniform)
        return state, {k: v for k, v in row.items() if v is not None}

    summary = _epoch_loop(store, state, config.epochs, run_epoch, "policy: cross-entropy to Q(A)/sum Q", time_budget,
                          extra=dict(transitions=len(data)))
    final = summary["state"]
    params = policy_lib.PolicyParams(encoder=final["encoder"], network=final["network"], batch_stats=final["batch_stats"])
    return dict(summary, params=params, transitions=len(data), train_transitions=len(train_rows),
                val_transitions=len(val_rows))
