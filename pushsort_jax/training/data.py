"""Stage 2: planning data of pi_roll^0 (Algorithm 1) recorded as shards, and loading them."""

from __future__ import annotations

import dataclasses
import functools
import glob
import json
import os
import time
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pushsort_jax import episode as episode_lib
from pushsort_jax import files
from pushsort_jax import policy as policy_lib
from pushsort_jax import scene as scene_lib
from pushsort_jax import world as world_lib
from pushsort_jax.policy import CheckpointError
from pushsort_jax.pytree import pad_batch, stack
from pushsort_jax.training.loop import _log
from pushsort_jax.training.presets import _EXTENDABLE, CollectConfig, _identity
from pushsort_jax.world import WorldState


@functools.lru_cache(maxsize=8)
def _segment_programs(problem: episode_lib.Problem, config: episode_lib.PlannerConfig, actions: int):
    """The batch's jitted ``init(arrays, states, keys)`` and ``segment(arrays, carry)``: the
    trials' `episode.EpisodeState` after at most ``actions`` more actions each (vmapped here).
    The carry holds its PRNG key as raw ``u32`` data, so that it saves as a plain array."""
    def init(arrays, states, keys):
        carry = jax.vmap(functools.partial(episode_lib.init_episode, problem, config))(arrays, states, keys)
        return carry.replace(key=jax.random.key_data(carry.key))

    def segment(arrays, carry):
        carry = carry.replace(key=jax.random.wrap_key_data(carry.key))
        carry = jax.vmap(lambda a, c: episode_lib.continue_episode(problem, config, a, a, c, actions))(arrays, carry)
        return carry.replace(key=jax.random.key_data(carry.key))

    return jax.jit(init), jax.jit(segment)


def inflight_path(out: str, num_objects: int, seeds: Sequence[int]) -> str:
    """Where collect keeps the trials in flight of the batch of ``seeds`` (removed once its shard is written)."""
    return os.path.join(out, f"inflight-n{num_objects:02d}_s{seeds[0]:07d}-{seeds[-1]:07d}.npz")


def _load_inflight(path: str, meta: dict, template: episode_lib.EpisodeState):
    """The carry saved at ``path`` for the same data set, cube count and seeds, else None."""
    if not os.path.exists(path):
        return None
    try:
        with np.load(path) as z:
            saved = json.loads(str(z["meta"]))
            leaves = [z[f"leaf{i}"] for i in range(len(jax.tree.leaves(template)))]
    except (OSError, ValueError, KeyError) as err:
        _log(f"ignoring {path}: unreadable ({err}); its batch starts again")
        return None
    if saved != meta or any(x.shape != t.shape or x.dtype != t.dtype
                            for x, t in zip(leaves, jax.tree.leaves(template))):
        _log(f"ignoring {path}: saved by another data set, batch or engine state; its batch starts again")
        return None
    return jax.tree.unflatten(jax.tree.structure(template), [jnp.asarray(x) for x in leaves])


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
        # A manifest may hold a field that became extendable since it was written (the engine).
        mismatches = policy_lib.config_mismatches(
            identity, {k: v for k, v in stored.get("config", {}).items() if k not in _EXTENDABLE})
        if mismatches:
            raise CheckpointError(f"{manifest}: mismatched data set: " + "; ".join(mismatches)
                                  + " (collect into another --out)")
    else:
        files.write_json(manifest, dict(kind="collect", config=identity))
    # Trap test off: an expert episode runs on until it sorts, and every step of it is data.
    planner = episode_lib.PlannerConfig(planner=config.planner, lam=config.lam, max_steps=config.max_steps,
                                        use_trap_test=False)
    if config.segment_actions < 1:
        raise ValueError(f"segment_actions: must be at least 1, got {config.segment_actions}")
    written, totals = [], dict(transitions=0, episodes=0, solved=0)
    t_start, last_segment, segments_run = time.perf_counter(), 0.0, 0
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
            t0 = time.perf_counter()
            seeds = missing[start:start + config.batch_trials]
            specs = _sample_scenes(dist, seeds, config.scene_workers)
            # Pad the batch to a fixed width (one compiled program); padded rows are dropped.
            padded = pad_batch(specs, config.batch_trials)
            world = world_lib.cached_world(world_lib.Layout.of(specs[0]))
            problem = episode_lib.Problem(world=world, num_classes=config.num_classes, eps=specs[0].eps, plan_push=push_fn)
            arrays = stack([world_lib.scene_arrays(s) for s in padded])
            states = stack([world_lib.initial_state(s) for s in padded])
            keys = jax.vmap(lambda s: jax.random.fold_in(jax.random.key(s), num_objects))(
                jnp.asarray(pad_batch(seeds, config.batch_trials)))
            init, segment = _segment_programs(problem, planner, config.segment_actions)
            carry = init(arrays, states, keys)
            inflight = inflight_path(out, num_objects, seeds)
            meta = dict(config=identity, num_objects=num_objects, seeds=list(seeds), batch_trials=config.batch_trials,
                        engine=engine)
            restored = _load_inflight(inflight, meta, carry)
            if restored is not None:
                carry = restored
                _log(f"n={num_objects} seeds {seeds[0]}-{seeds[-1]}: continuing the batch in flight at step "
                     f"{int(np.max(np.asarray(carry.step)))}")
            # Segments until every trial is done; the first segment of a call always runs (a
            # budget shorter than one segment would otherwise never progress).
            batch_segments = 0
            while not bool(np.all(np.asarray(carry.done))):
                if segments_run and time_budget is not None and \
                        time.perf_counter() - t_start + last_segment > time_budget:
                    stopped = True
                    break
                batch_segments += 1
                t_seg = time.perf_counter()
                carry = jax.block_until_ready(segment(arrays, carry))
                host = jax.device_get(carry)
                files.write_npz(inflight, compress=True, meta=np.asarray(json.dumps(meta)),
                                **{f"leaf{i}": x for i, x in enumerate(jax.tree.leaves(host))})
                last_segment, segments_run = time.perf_counter() - t_seg, segments_run + 1
            if stopped:
                if batch_segments:
                    _log(f"n={num_objects} seeds {seeds[0]}-{seeds[-1]}: trials in flight saved to "
                         f"{os.path.basename(inflight)} at step {int(np.max(np.asarray(carry.step)))}")
                break
            result = jax.device_get(carry)
            shard = _transitions(config, world, result, arrays, len(seeds))
            shard["seeds"] = np.asarray(seeds, np.int64)
            shard["meta"] = np.asarray(json.dumps(dict(
                config=policy_lib.config_to_dict(config), num_objects=num_objects, shapes=list(world.layout.shapes),
                workspace=list(world.layout.workspace), engine=engine, versions=episode_lib.versions())))
            path = os.path.join(out, f"n{num_objects:02d}_s{seeds[0]:07d}-{seeds[-1]:07d}.npz")
            files.write_npz(path, **shard)
            if os.path.exists(inflight):
                os.remove(inflight)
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
