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
from pushsort_jax.evaluate.inflight import _save_inflight, read_lanes
from pushsort_jax.policy import CheckpointError
from pushsort_jax.pytree import stack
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


def inflight_path(out: str, num_objects: int) -> str:
    """Where collect keeps the trials in flight of one cube count (removed once all are written)."""
    return os.path.join(out, f"inflight-n{num_objects:02d}.npz")


def _load_inflight(path: str, meta: dict, template: episode_lib.EpisodeState):
    """``(carry, lane_seeds)`` saved at ``path`` for the same data set, cube count and lanes, else None."""
    read = read_lanes(path, meta, template)  # the meta holds batch_trials: the lanes are as many
    if read is None:
        return None
    _, lane_seeds, leaves = read
    return jax.tree.unflatten(jax.tree.structure(template), [jnp.asarray(x) for x in leaves]), lane_seeds


@functools.lru_cache(maxsize=8)
def _mask_fn(world: world_lib.World):
    return jax.jit(jax.vmap(functools.partial(world_lib.action_mask, world)))


def _scene_distribution(config: CollectConfig, num_objects: int) -> scene_lib.SceneDistribution:
    return scene_lib.SceneDistribution(num_objects=num_objects, num_classes=config.num_classes,
                                       num_obstacles=config.num_obstacles)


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
    stopped_early=...)``. Shard arrays (E episodes that ended in one segment, T recorded transitions):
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
    if config.segment_actions < 1:
        raise ValueError(f"segment_actions: must be at least 1, got {config.segment_actions}")
    engine, push_fn, execute_push = engines.resolve_pair(config.engine)  # a pair PLAN+EXECUTE too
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
    written, totals = [], dict(transitions=0, episodes=0, solved=0)
    clock = _Clock(time_budget, time.perf_counter())
    _log(f"collect: cubes {list(config.object_counts)}, {config.num_obstacles} obstacle(s), {config.trials} trials each, "
         f"{config.batch_trials} per batch, engine {engine}, n_max {config.planner.max_iterations}, "
         f"K {config.planner.num_leaves}, d_max {config.planner.rollout_depth}, device {jax.devices()[0].platform}")
    stopped = False
    for num_objects in config.object_counts:
        stopped = _collect_cube_count(config, out, num_objects, planner, engine, (push_fn, execute_push), identity, clock,
                                      written, totals)
        if stopped:
            _log("stopping: the time budget would run out; rerun the same command to continue")
            break
    return dict(shards=written, stopped_early=stopped, engine=engine, **totals)


@dataclasses.dataclass
class _Clock:
    """The time budget of one `collect` call, checked before each segment."""

    budget: float | None
    start: float
    last_segment: float = 0.0
    segments: int = 0

    def out_of_time(self) -> bool:
        # The first segment of a call always runs: a budget shorter than one segment would
        # otherwise never progress.
        return (self.segments > 0 and self.budget is not None
                and time.perf_counter() - self.start + self.last_segment > self.budget)


def _collect_cube_count(config: CollectConfig, out: str, num_objects: int, planner: episode_lib.PlannerConfig,
                        engine: str, pushes, identity: dict, clock: _Clock, written: list, totals: dict) -> bool:
    """The trials of one cube count on ``batch_trials`` lanes; True if the time budget stopped it.

    The lanes run segment by segment (`episode.continue_episode`). After each segment the
    trials that ended are written as a shard, their lanes take the next seeds, and the lanes
    are saved (`inflight_path`): a trial that ends early frees its lane for the next instead of
    idling until the batch's slowest ends, and a stopped or killed run loses at most the
    segment in flight. A trial's episode is its own whatever lane it runs in and whoever runs
    beside it (vmapped lanes; its PRNG key comes from its seed)."""
    dist = _scene_distribution(config, num_objects)
    done = shard_seeds(out, num_objects)
    queue = [s for s in range(config.seed_offset, config.seed_offset + config.trials) if s not in done]
    if not queue:
        _log(f"n={num_objects}: all {config.trials} trials already collected")
        return False
    width = config.batch_trials
    padding = scene_lib.sample_scene(dist, seed=queue[0])  # the layout of this cube count; idle lanes' scene
    world = world_lib.cached_world(world_lib.Layout.of(padding))
    # ``pushes``: (the search's, the executed one's; None: the search's), as `engines.resolve_pair` gives them.
    problem = episode_lib.Problem(world=world, num_classes=config.num_classes, eps=padding.eps, plan_push=pushes[0],
                                  execute_push=pushes[1])
    init, segment = _segment_programs(problem, planner, config.segment_actions)

    def lane_inputs(specs, seeds):
        keys = jax.vmap(lambda s: jax.random.fold_in(jax.random.key(s), num_objects))(jnp.asarray(seeds))
        return (stack([world_lib.scene_arrays(s) for s in specs]), stack([world_lib.initial_state(s) for s in specs]), keys)

    def idle_done(carry, lane_seeds):
        return carry.replace(done=carry.done | jnp.asarray(lane_seeds < 0))

    lane_seeds = np.full(width, -1, np.int64)
    lane_specs = [padding] * width
    arrays, states, keys = lane_inputs(lane_specs, np.maximum(lane_seeds, 0))
    carry = init(arrays, states, keys)
    inflight = inflight_path(out, num_objects)
    meta = dict(config=identity, num_objects=num_objects, batch_trials=width, engine=engine)
    restored = _load_inflight(inflight, meta, carry)
    if restored is not None:
        carry, saved_seeds = restored
        # A lane whose trial a shard already holds (a run killed between the two writes) is idle.
        lane_seeds = np.where(np.isin(saved_seeds, list(done)) | ~np.isin(saved_seeds, queue), -1, saved_seeds)
        busy = np.nonzero(lane_seeds >= 0)[0]
        for lane, spec in zip(busy, scene_lib.sample_scenes(dist, lane_seeds[busy].tolist(), config.scene_workers)):
            lane_specs[lane] = spec
        arrays = lane_inputs(lane_specs, np.maximum(lane_seeds, 0))[0]
        queue = [s for s in queue if s not in set(lane_seeds.tolist())]
        _log(f"n={num_objects}: continuing {len(busy)} trials in flight (step {int(np.max(np.asarray(carry.step)))})")
    carry = idle_done(carry, lane_seeds)
    while True:
        idle = np.nonzero(lane_seeds < 0)[0][:len(queue)]
        if len(idle):
            seeds, queue = queue[:len(idle)], queue[len(idle):]
            for lane, spec in zip(idle, scene_lib.sample_scenes(dist, seeds, config.scene_workers)):
                lane_specs[lane] = spec
            lane_seeds[idle] = seeds
            fresh = lane_inputs(lane_specs, np.maximum(lane_seeds, 0))
            new = np.zeros(width, bool)
            new[idle] = True
            take = lambda a, b: jnp.where(jnp.asarray(new).reshape((width,) + (1,) * (a.ndim - 1)), a, b)  # noqa: E731
            carry = jax.tree.map(take, init(*fresh), carry)
            arrays = fresh[0]
            carry = idle_done(carry, lane_seeds)
        if not np.any(lane_seeds >= 0):
            break
        if clock.out_of_time():
            _log(f"n={num_objects}: {int(np.sum(lane_seeds >= 0))} trials in flight saved to {os.path.basename(inflight)}")
            return True
        t0 = time.perf_counter()
        carry = jax.block_until_ready(segment(arrays, carry))
        host = jax.device_get(carry)
        clock.last_segment, clock.segments = time.perf_counter() - t0, clock.segments + 1
        ended = np.nonzero((lane_seeds >= 0) & np.asarray(host.done))[0]
        if len(ended):
            ended = ended[np.argsort(lane_seeds[ended])]
            pick = lambda x: np.asarray(x)[ended]  # noqa: E731
            _write_shard(config, out, world, engine, num_objects, jax.tree.map(pick, host), jax.tree.map(pick, arrays),
                         lane_seeds[ended], written, totals)
            lane_seeds[ended] = -1
        _save_inflight(inflight, meta, lane_seeds, host)
    if os.path.exists(inflight):
        os.remove(inflight)
    return False


def _write_shard(config, out, world, engine, num_objects, result, arrays, seeds, written, totals) -> None:
    """The transitions of the ended trials ``seeds`` (their rows of the lanes' state) as one shard."""
    shard = _transitions(config, world, result, arrays, len(seeds))
    shard["seeds"] = np.asarray(seeds, np.int64)
    shard["meta"] = np.asarray(json.dumps(dict(
        config=policy_lib.config_to_dict(config), num_objects=num_objects, shapes=list(world.layout.shapes),
        workspace=list(world.layout.workspace), engine=engine, versions=episode_lib.versions())))
    path = os.path.join(out, f"n{num_objects:02d}_s{seeds[0]:07d}-{seeds[-1]:07d}.npz")
    files.write_npz(path, **shard)
    written.append(path)
    solved = int(shard["success"].sum())
    totals["transitions"] += len(shard["t"])
    totals["episodes"] += len(seeds)
    totals["solved"] += solved
    _log(f"n={num_objects} seeds {', '.join(str(s) for s in seeds)}: solved {solved}/{len(seeds)}, "
         f"{len(shard['t'])} transitions -> {os.path.basename(path)}")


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
