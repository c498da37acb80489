"""Batched, sharded, resumable evaluation of an `experiment.Experiment` (Sec. VI).

For every (task, method) cell, trials run in batches: one compiled program per cell,
``jit(shard_map(vmap(run_episode)))``, with the trial axis sharded over every device JAX
sees (`trial_mesh`, a ``NamedSharding`` on the ``"trials"`` axis). Each device runs its own
slice of the batch; on several processes (``jax.distributed``) the mesh spans all of them
and each process feeds and reads only its addressable shards.

Lanes, not batches: a cell keeps ``batch_size`` lanes busy. The trials of the lanes advance by
segments of at most ``segment_actions`` actions (`episode.continue_episode`, vmapped and sharded
like the whole episode); after each segment the finished trials are written and their lanes are
refilled with the next seeds, so a batch never waits for its slowest trial (a lock-stepped batch
of 16 trials with one at the 300-step cap would run 300 actions for all 16). Cutting episodes
into segments changes no result: `run_batch` (whole episodes) gives the same trials.

Results are one JSON line per finished trial in ``OUT/results.jsonl`` (``results.p<k>.jsonl``
for process k of several), appended and fsynced as trials finish. After every segment the
trials in flight are saved to ``OUT/inflight-<cell>.npz`` (``inflight-<cell>.p<k>.npz``; one file
per (task, method) cell, so a run of other cells leaves them be), atomically. A killed
or time-budgeted run resumes: trials on file are skipped, trials in flight continue from
their last segment, a torn last line is cut off, and nothing is written twice.
``OUT/experiment.json`` pins the config hash; a directory holding another config's results
is refused before any work starts. `summarize` merges every process's lines.

Timing: the lanes run in lock step (one vmapped loop), so ``planning_seconds_per_action`` of a
trial is the mean, over its actions, of its segment's wall time divided by the segment's loop
iterations: the time to plan and execute one action *for all lanes at once*.
``trial_seconds`` is the wall time of the segments it lived through.
"""

from __future__ import annotations

import dataclasses
import functools
import glob
import hashlib
import json
import math
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from pushsort_jax import engines as engines_lib
from pushsort_jax import files
from pushsort_jax import episode as episode_lib
from pushsort_jax import world as world_lib
from pushsort_jax.experiment import Experiment, Method, Task, to_jsonable
from pushsort_jax.pytree import stack
from pushsort_jax.scene import sample_scene

TRIAL_AXIS = "trials"
RESULTS_GLOB = "results*.jsonl"


# ----------------------------------------------------------------------------------------
# The batched program


def trial_mesh(devices=None) -> Mesh:
    """A 1-D mesh over ``devices`` (default: every device of every process) on ``"trials"``."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), (TRIAL_AXIS,))


def batched_episodes(problem: episode_lib.Problem, config: episode_lib.PlannerConfig, mesh: Mesh):
    """``(arrays, states, key_data u32[B, 2], execute_arrays, policy_params) -> EpisodeState[B]``.

    `episode.run_episode` for one trial, vmapped over the local trials of each device and
    sharded over the mesh: the one visible place where trials are batched.
    """

    def local(arrays, states, key_data, execute_arrays, params):
        keys = jax.random.wrap_key_data(key_data)
        run = functools.partial(episode_lib.run_episode, problem, config)
        return jax.vmap(run, in_axes=(0, 0, 0, 0, None))(arrays, states, keys, execute_arrays, params)

    trials = PartitionSpec(TRIAL_AXIS)
    sharded = jax.shard_map(local, mesh=mesh, in_specs=(trials, trials, trials, trials, PartitionSpec()),
                            out_specs=trials, check_vma=False)
    return jax.jit(sharded)


@functools.lru_cache(maxsize=32)
def _program(problem: episode_lib.Problem, config: episode_lib.PlannerConfig, mesh: Mesh):
    return batched_episodes(problem, config, mesh)


def batched_init(problem: episode_lib.Problem, config: episode_lib.PlannerConfig, mesh: Mesh):
    """``(arrays, states, key_data u32[B, 2]) -> EpisodeState[B]`` at the initial states.

    The carry's ``key`` leaves as key data (u32[B, 2]), so that it can be saved and restored.
    """

    def local(arrays, states, key_data):
        init = functools.partial(episode_lib.init_episode, problem, config)
        out = jax.vmap(init)(arrays, states, jax.random.wrap_key_data(key_data))
        return out.replace(key=jax.random.key_data(out.key))

    trials = PartitionSpec(TRIAL_AXIS)
    return jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(trials, trials, trials), out_specs=trials,
                                 check_vma=False))


def batched_segments(problem: episode_lib.Problem, config: episode_lib.PlannerConfig, mesh: Mesh,
                     max_actions: int):
    """``(arrays, execute_arrays, carry, policy_params) -> carry``: every lane's trial advanced by at
    most ``max_actions`` actions (`episode.continue_episode`), vmapped and sharded like
    `batched_episodes`; keys in the carry are key data both ways."""

    def local(arrays, execute_arrays, carry, params):
        advance = functools.partial(episode_lib.continue_episode, problem, config, max_actions=max_actions,
                                    policy_params=params)
        carry = carry.replace(key=jax.random.wrap_key_data(carry.key))
        out = jax.vmap(advance)(arrays, execute_arrays, carry)
        return out.replace(key=jax.random.key_data(out.key))

    trials = PartitionSpec(TRIAL_AXIS)
    return jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(trials, trials, trials, PartitionSpec()),
                                 out_specs=trials, check_vma=False))


@functools.lru_cache(maxsize=8)
def _refill(mesh: Mesh):
    """``(fresh, carry, take bool[B], idle bool[B]) -> carry``: lanes in ``take`` start their new
    trial (``fresh``); ``idle`` lanes are marked done, so they plan nothing new."""

    def refill(fresh, carry, take, idle):
        def pick(new, old):
            return jnp.where(take.reshape(take.shape + (1,) * (new.ndim - 1)), new, old)

        out = jax.tree.map(pick, fresh, carry)
        return out.replace(done=out.done | idle)

    return jax.jit(refill, out_shardings=NamedSharding(mesh, PartitionSpec(TRIAL_AXIS)))


# Compiled programs of a cell, by (problem, config, mesh, segment_actions and the inputs' shapes):
# a resumed or repeated run in the same process compiles nothing again.
_COMPILED: dict = {}


def _signature(tree) -> tuple:
    return jax.tree.structure(tree), tuple((x.shape, str(x.dtype)) for x in jax.tree.leaves(tree))


def _compiled(problem, config, mesh, segment_actions, arrays, states, keys, execute, params):
    """(init executable, segment executable, the carry's shapes, compile seconds) of a cell; cached."""
    key = (problem, config, mesh, segment_actions, _signature((arrays, states, keys, execute)), _signature(params))
    if key not in _COMPILED:
        t0 = time.perf_counter()
        init_fn = batched_init(problem, config, mesh)
        init = init_fn.lower(arrays, states, keys).compile()
        lanes = NamedSharding(mesh, PartitionSpec(TRIAL_AXIS))
        carry = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=lanes),
                             jax.eval_shape(init_fn, arrays, states, keys))
        segment = batched_segments(problem, config, mesh, segment_actions).lower(arrays, execute, carry, params).compile()
        _COMPILED[key] = (init, segment, carry, time.perf_counter() - t0)
    return _COMPILED[key]


def _global(tree, mesh: Mesh, spec: PartitionSpec):
    """Host numpy leaves (identical on every process) as global arrays on ``mesh``."""
    sharding = NamedSharding(mesh, spec)

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree.map(put, tree)


def _local_lanes(tree):
    """``(global lane indices, tree)``: the lanes of ``tree`` this process holds, as numpy, in
    lane order (one device-to-host copy per leaf and shard)."""
    leaves, treedef = jax.tree.flatten(tree)
    index, host = None, []
    for x in leaves:
        parts = {shard.index[0].start or 0: shard.data for shard in x.addressable_shards}
        starts = sorted(parts)
        index = np.concatenate([np.arange(s, s + parts[s].shape[0]) for s in starts])
        host.append(np.concatenate([np.asarray(parts[s]) for s in starts]))
    return index, jax.tree.unflatten(treedef, host)


def _from_local(index: np.ndarray, data: np.ndarray, global_lanes: int, sharding: NamedSharding) -> jax.Array:
    """The inverse of `_local_lanes` for one leaf: a global array from this process's lanes."""
    position = {int(i): j for j, i in enumerate(index)}

    def shard(idx):
        lanes = range(global_lanes)[idx[0]]
        return data[[position[i] for i in lanes]]

    return jax.make_array_from_callback((global_lanes,) + data.shape[1:], sharding, shard)


def _gather(x) -> np.ndarray:
    """A (small) global array or host value, in full, on every process."""
    if jax.process_count() == 1:
        return np.asarray(x)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(x, tiled=True))


def inflight_path(out_dir: str, task: str, method: str) -> str:
    """Where the trials in flight of one (task, method) cell are saved (this process's lanes)."""
    cell = hashlib.sha1(f"{task}\0{method}".encode()).hexdigest()[:12]
    process = "" if jax.process_count() == 1 else f".p{jax.process_index()}"
    return os.path.join(out_dir, f"inflight-{cell}{process}.npz")


def _save_inflight(path: str, meta: dict, index: np.ndarray, host: episode_lib.EpisodeState) -> None:
    """This process's lanes (`_local_lanes`) and the lanes' bookkeeping, written atomically."""
    arrays = {f"leaf{i}": x for i, x in enumerate(jax.tree.leaves(host))}
    files.write_npz(path, meta=np.asarray(json.dumps(meta)), index=index, **arrays)


def _load_inflight(path: str, meta: dict, template: episode_lib.EpisodeState, mesh: Mesh):
    """``(carry, saved meta)`` saved by `_save_inflight` for the same cell and lanes, else None.

    ``meta`` holds the keys that must match (cell, config hash, lanes, devices, processes);
    ``template`` is the carry's structure (`jax.ShapeDtypeStruct` leaves).
    """
    if not os.path.exists(path):
        return None
    try:
        with np.load(path) as z:
            saved = json.loads(str(z["meta"]))
            index = z["index"]
            data = [z[f"leaf{i}"] for i in range(len(jax.tree.leaves(template)))]
    except (OSError, ValueError, KeyError) as err:
        print(f"ignoring {path}: unreadable ({err}); its trials start again", file=sys.stderr)
        return None
    differ = {k: (saved.get(k), v) for k, v in meta.items() if saved.get(k) != v}
    if differ:
        print(f"ignoring {path}: saved with " + ", ".join(f"{k} {a!r}, not {b!r}" for k, (a, b) in differ.items())
              + "; its trials start again", file=sys.stderr)
        return None
    leaves, treedef = jax.tree.flatten(template)
    for x, leaf in zip(data, leaves):
        if x.shape[1:] != leaf.shape[1:] or x.dtype != leaf.dtype:
            print(f"ignoring {path}: saved with another state layout; its trials start again", file=sys.stderr)
            return None
    sharding = NamedSharding(mesh, PartitionSpec(TRIAL_AXIS))
    batch = leaves[0].shape[0]
    return jax.tree.unflatten(treedef, [_from_local(index, x, batch, sharding) for x in data]), saved


# ----------------------------------------------------------------------------------------
# Trials


def friction_scale(seed: int, num_objects: int, noise: float) -> np.ndarray:
    """1 + p z per object (Table III), redrawn while below 0.05; ones when p = 0."""
    if noise == 0:
        return np.ones(num_objects, np.float32)
    rng = np.random.default_rng([seed, 7477])
    out = 1.0 + noise * rng.standard_normal(num_objects)
    while np.any(out < 0.05):
        bad = out < 0.05
        out[bad] = 1.0 + noise * rng.standard_normal(int(bad.sum()))
    return out.astype(np.float32)


@dataclasses.dataclass
class _TaskScenes:
    """Scenes of one task, sampled once and shared by its methods (paired comparisons)."""

    world: world_lib.World
    specs: dict[int, object]

    @classmethod
    def build(cls, task: Task, seeds, physics) -> "_TaskScenes":
        specs = {}
        for seed in seeds:
            try:
                specs[seed] = sample_scene(task.scene, seed=seed)
            except ValueError as err:
                raise ValueError(f"task {task.name!r}, seed {seed}: {err}") from None
        first = next(iter(specs.values()))
        world = world_lib.cached_world(world_lib.Layout.of(first), physics)
        for seed, spec in specs.items():
            if world_lib.Layout.of(spec) != world.layout:
                raise ValueError(f"task {task.name!r}: scene of seed {seed} has another layout than seed "
                                 f"{next(iter(specs))} (object shapes or obstacle count differ)")
        return cls(world=world, specs=specs)

    def batch_arrays(self, seeds: list[int], friction_noise: float = 0.0):
        """Host arrays of a batch: (arrays, states, key data, execute arrays)."""
        specs = [self.specs[s] for s in seeds]
        arrays = [world_lib.scene_arrays(s) for s in specs]
        execute = [world_lib.scene_arrays(s, friction_scale(seed, s.num_objects, friction_noise))
                   for s, seed in zip(specs, seeds)]
        states = [world_lib.initial_state(s) for s in specs]
        keys = np.stack([np.asarray(jax.random.key_data(jax.random.key(seed))) for seed in seeds])
        return stack(arrays, np), stack(states, np), keys, stack(execute, np)


def method_config(method: Method) -> tuple:
    """The method's closed-loop config and its policy params: with the learned rollout policy
    of ``method.policy`` loaded (`policy.load_policy`) if it names one, else as it is and None."""
    if method.policy is None:
        return method.planner, None
    from pushsort_jax import policy as policy_lib

    rollout_policy, params = policy_lib.load_policy(method.policy)
    return dataclasses.replace(method.planner, rollout_policy=rollout_policy), params


def run_batch(specs, config: episode_lib.PlannerConfig, *, seeds=None, engine: str = "auto",
              physics: world_lib.PhysicsConfig = world_lib.PhysicsConfig(), policy_params=None,
              friction_noise: float = 0.0, devices=None) -> episode_lib.EpisodeState:
    """Closed-loop episodes of one batch of scenes (same layout) as ONE sharded program.

    The notebook-sized entry point: ``specs`` (a list of `SceneSpec`), a planner config, and
    per-trial PRNG seeds (default 0..B-1). Returns the batched `episode.EpisodeState` as host
    numpy arrays (``out.success[b]``, ``out.step[b]``, ``out.rewards[b, t]``, ...).
    """
    specs = list(specs)
    if not specs:
        raise ValueError("specs: need at least one scene")
    seeds = list(range(len(specs))) if seeds is None else list(seeds)
    if len(seeds) != len(specs):
        raise ValueError(f"seeds: {len(seeds)} seeds for {len(specs)} scenes")
    engine_name, push_fn = engines_lib.resolve_engine(engine)
    world = world_lib.cached_world(world_lib.Layout.of(specs[0]), physics)
    for i, spec in enumerate(specs):
        if world_lib.Layout.of(spec) != world.layout:
            raise ValueError(f"specs[{i}]: another layout than specs[0] (object shapes, obstacle count or workspace)")
    scenes = _TaskScenes(world=world, specs=dict(zip(seeds, specs)))
    mesh = trial_mesh(devices)
    pad = -len(specs) % mesh.devices.size
    batch = seeds + [seeds[0]] * pad
    arrays, states, keys, execute = scenes.batch_arrays(batch, friction_noise)
    problem = episode_lib.Problem(world=world, num_classes=specs[0].num_classes, eps=specs[0].eps, plan_push=push_fn)
    spec = PartitionSpec(TRIAL_AXIS)
    out = _program(problem, config, mesh)(
        _global(arrays, mesh, spec), _global(states, mesh, spec), _global(keys, mesh, spec),
        _global(execute, mesh, spec), _global(policy_params, mesh, PartitionSpec()))
    out = out.replace(key=jax.random.key_data(out.key))  # host numpy cannot hold typed keys
    return jax.tree.map(lambda x: np.asarray(x)[: len(specs)], out)


def batch_stats(out: episode_lib.EpisodeState) -> dict:
    """Success rate and mean +- s.e.m. of steps over the successes, as the paper reports them."""
    success = np.asarray(out.success)
    steps = np.asarray(out.step)[success].astype(float)
    return dict(trials=int(success.size), success_rate=float(success.mean()),
                steps_mean=float(steps.mean()) if steps.size else None,
                steps_sem=float(steps.std(ddof=1) / math.sqrt(steps.size)) if steps.size > 1 else None)


# ----------------------------------------------------------------------------------------
# Results on disk


def _read_lines(path: str) -> list[dict]:
    rows = []
    with open(path) as f:
        for number, line in enumerate(f, 1):
            if not line.endswith("\n"):
                break  # a torn last line: the trial was not finished
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                raise ValueError(f"{path}:{number}: not a JSON line; the results file is damaged") from None
    return rows


def load_results(out_dir: str, digest: str | None = None) -> list[dict]:
    """Every process's trial lines in ``out_dir``, deduplicated by (task, method, seed).

    With ``digest``, a line of another config raises ValueError (results are never mixed).
    """
    seen: dict[tuple, dict] = {}
    for path in sorted(glob.glob(os.path.join(out_dir, RESULTS_GLOB))):
        for row in _read_lines(path):
            if digest is not None and row.get("config_hash") != digest:
                raise ValueError(f"{path}: holds results of config hash {row.get('config_hash')}, not {digest}; "
                                 "use another --out directory")
            seen.setdefault((row["task"], row["method"], row["seed"]), row)
    return list(seen.values())


def _repair_tail(path: str) -> None:
    """Cut a torn last line (a write interrupted mid-line) so appends start on a new line."""
    if not os.path.exists(path):
        return
    with open(path, "rb+") as f:
        data = f.read()
        if data and not data.endswith(b"\n"):
            f.truncate(data.rfind(b"\n") + 1)


def prepare_out_dir(out_dir: str, exp: Experiment, digest: str, engine: str) -> list[dict]:
    """Create ``out_dir`` or check that it belongs to this config; raises ValueError if not.

    Returns the trial lines already there (`load_results`)."""
    os.makedirs(out_dir, exist_ok=True)
    meta_path = os.path.join(out_dir, "experiment.json")
    if os.path.exists(meta_path):
        with open(meta_path) as f:
            meta = json.load(f)
        if meta.get("config_hash") != digest:
            raise ValueError(
                f"{out_dir} holds results of config {meta.get('name')!r} (hash {meta.get('config_hash')}, engine "
                f"{meta.get('engine')}), not {exp.name!r} (hash {digest}, engine {engine}); use another --out directory")
    elif jax.process_index() == 0:
        meta = dict(name=exp.name, config_hash=digest, engine=engine, description=exp.description,
                    config=to_jsonable(dataclasses.replace(exp, paper={})))
        files.write_json(meta_path, meta)
    return load_results(out_dir, digest)


class _Progress:
    """One status line: cell, trials done / total, success so far, ETA."""

    def __init__(self, total: int, stream=sys.stderr):
        self.total, self.done, self.seen, self.successes, self.stream = total, 0, 0, 0, stream
        self.t0 = time.perf_counter()
        self.tty = stream.isatty()

    def update(self, label: str, done: int, seen: int, successes: int) -> None:
        """``done`` trials finished in all; of the ``seen`` this process reads, ``successes`` succeeded."""
        self.done += done
        self.seen += seen
        self.successes += successes
        elapsed = time.perf_counter() - self.t0
        rate = 100.0 * self.successes / max(self.seen, 1)
        eta = elapsed / self.done * (self.total - self.done) if self.done else float("nan")
        width = 24
        filled = int(width * self.done / max(self.total, 1))
        bar = "#" * filled + "." * (width - filled)
        text = (f"[{bar}] {self.done}/{self.total} trials  success {rate:5.1f}%  ETA {_duration(eta)}  "
                f"elapsed {_duration(elapsed)}  | {label}")
        print(("\r" + text) if self.tty else text, end="" if self.tty else "\n", file=self.stream, flush=True)

    def close(self):
        if self.tty:
            print(file=self.stream)


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--"
    seconds = int(seconds)
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m" if seconds >= 3600 else f"{seconds // 60}m{seconds % 60:02d}s"


# ----------------------------------------------------------------------------------------
# The run


def select(exp: Experiment, tasks=None, methods=None) -> Experiment:
    """The experiment restricted to (and ordered as) the named tasks and methods.

    The result keeps the full experiment's config hash (`Experiment.digest` of the original
    is what `run` pins), so runs of subsets add up to the whole table. Raises ValueError
    naming an unknown task or method.
    """
    def pick(items, names, what):
        if not names:
            return items
        by = {x.name: x for x in items}
        unknown = [n for n in names if n not in by]
        if unknown:
            raise ValueError(f"unknown {what} {unknown[0]!r}; {exp.name} has: {', '.join(by)}")
        return tuple(by[n] for n in names)

    return dataclasses.replace(exp, tasks=pick(exp.tasks, tasks, "task"), methods=pick(exp.methods, methods, "method"),
                               paper={k: v for k, v in exp.paper.items()
                                      if (not tasks or k[0] in tasks) and (not methods or k[1] in methods)})


def run(exp: Experiment, out_dir: str, *, trials: int | None = None, seed_offset: int = 0,
        engine: str | None = None, batch_size: int | None = None, devices=None, progress: bool = True,
        tasks=None, methods=None, segment_actions: int = 8, time_budget: float | None = None) -> list[dict]:
    """Run every cell's missing trials (seeds ``seed_offset .. seed_offset + trials - 1``).

    ``tasks`` / ``methods`` restrict the run to those cells (see `select`). ``batch_size`` lanes
    run at once, each advancing by segments of ``segment_actions`` actions (see the module
    docstring). With ``time_budget`` (seconds), the run stops after the first segment that
    ends past it, trials in flight saved; the same call continues it. Returns the rows this
    process wrote. Validates everything before compiling anything.
    """
    trials = exp.trials if trials is None else trials
    if not isinstance(trials, int) or trials < 1:
        raise ValueError(f"trials: must be a positive int, got {trials!r}")
    if not isinstance(seed_offset, int) or seed_offset < 0:
        raise ValueError(f"seed_offset: must be a non-negative int, got {seed_offset!r}")
    batch_size = exp.batch_size if batch_size is None else batch_size
    if not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size: must be a positive int, got {batch_size!r}")
    if not isinstance(segment_actions, int) or segment_actions < 1:
        raise ValueError(f"segment_actions: must be a positive int, got {segment_actions!r}")
    if time_budget is not None and not time_budget >= 0:
        raise ValueError(f"time_budget: must be non-negative seconds, got {time_budget!r}")
    engine_name, push_fn = engines_lib.resolve_engine(engine or exp.engine)
    digest = exp.digest(engine_name)
    subset = select(exp, tasks, methods)
    existing = prepare_out_dir(out_dir, exp, digest, engine_name)
    exp = subset
    for method in exp.methods:
        if method.policy is not None and not os.path.exists(method.policy):
            raise ValueError(f"method {method.name!r}: policy checkpoint {method.policy!r} does not exist")

    mesh = trial_mesh(devices)
    num_devices = mesh.devices.size
    batch_size = -(-batch_size // num_devices) * num_devices  # every device gets the same share
    seeds = list(range(seed_offset, seed_offset + trials))
    done = {(r["task"], r["method"], r["seed"]) for r in existing}
    todo = {(t.name, m.name): [s for s in seeds if (t.name, m.name, s) not in done] for t, m in exp.cells()}
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        # Every process has read the same results before anyone appends (same todo lists).
        multihost_utils.sync_global_devices("pushsort_eval_start")
    name = "results.jsonl" if jax.process_count() == 1 else f"results.p{jax.process_index()}.jsonl"
    cell_run = _CellRun(
        results_path=os.path.join(out_dir, name), out_dir=out_dir, mesh=mesh,
        batch_size=batch_size, segment_actions=segment_actions,
        common=dict(config_hash=digest, engine=engine_name, device=getattr(mesh.devices.flat[0], "device_kind",
                                                                          mesh.devices.flat[0].platform),
                    num_devices=num_devices, host_cpus=os.cpu_count(), process=jax.process_index(),
                    versions=episode_lib.versions()),
        deadline=None if time_budget is None else time.perf_counter() + time_budget,
        bar=_Progress(sum(len(v) for v in todo.values())) if progress and jax.process_index() == 0 else None)
    _repair_tail(cell_run.results_path)
    scenes: dict[str, tuple[_TaskScenes, episode_lib.Problem]] = {}
    for task, method in exp.cells():
        remaining = todo[(task.name, method.name)]
        if not remaining:
            continue
        if task.name not in scenes:  # once per task, for the seeds any of its methods still needs
            needed = sorted({s for m in exp.methods for s in todo[(task.name, m.name)]})
            built = _TaskScenes.build(task, needed, exp.physics)
            scenes[task.name] = built, episode_lib.Problem(
                world=built.world, num_classes=task.scene.num_classes, eps=task.scene.eps, plan_push=push_fn)
        if not cell_run.cell(task, method, *scenes[task.name], remaining):
            print(f"time budget of {time_budget:g} s reached: trials in flight saved to "
                  f"{inflight_path(out_dir, task.name, method.name)}; the same command continues",
                  file=sys.stderr, flush=True)
            break
    if cell_run.bar is not None:
        cell_run.bar.close()
    return cell_run.written


@dataclasses.dataclass
class _CellRun:
    """The lane loop of `run`, one (task, method) cell at a time (state shared across cells)."""

    results_path: str
    out_dir: str
    mesh: Mesh
    batch_size: int
    segment_actions: int
    common: dict  # fields of every result line (config hash, engine, device, versions, ...)
    deadline: float | None
    bar: _Progress | None
    written: list = dataclasses.field(default_factory=list)

    def cell(self, task: Task, method: Method, scenes: _TaskScenes, problem: episode_lib.Problem,
             remaining: list[int]) -> bool:
        """Run the cell's ``remaining`` seeds; False if the time budget stopped it."""
        config, params = method_config(method)
        mesh, batch = self.mesh, self.batch_size
        spec = PartitionSpec(TRIAL_AXIS)
        lanes: list[int | None] = [None] * batch  # the seed each lane runs (None: idle)
        array_seeds = [remaining[0]] * batch  # whose scene arrays each lane holds
        clock = np.zeros((batch, 2))  # per lane: wall seconds lived, sum of per-action seconds x actions

        def host_inputs():
            arrays, states, keys, execute = scenes.batch_arrays(array_seeds, task.friction_noise)
            return tuple(_global(x, mesh, spec) for x in (arrays, states, keys, execute))

        arrays, states, keys, execute = host_inputs()
        params_g = _global(params, mesh, PartitionSpec())
        init, segment, carry_shape, compile_seconds = _compiled(problem, config, mesh, self.segment_actions,
                                                                arrays, states, keys, execute, params_g)
        meta = dict(task=task.name, method=method.name, config_hash=self.common["config_hash"], batch_size=batch,
                    num_devices=mesh.devices.size, processes=jax.process_count())
        path = inflight_path(self.out_dir, task.name, method.name)
        carry, stale = None, False  # stale: lanes changed since the carry was last refilled
        restored = _load_inflight(path, meta, carry_shape, mesh)
        if bool(np.all(_gather(np.asarray([restored is not None])))):
            carry, saved = restored
            # Trials written (or outside this run's seeds) since the save: their lanes go idle.
            lanes = [s if s in remaining else None for s in saved["lanes"]]
            array_seeds = [s if s in scenes.specs else remaining[0] for s in saved["array_seeds"]]
            clock = np.asarray(saved["clock"], float)
            arrays, states, keys, execute = host_inputs()
            stale = True
        queue = [s for s in remaining if s not in lanes]
        label = f"{task.name} | {method.name}"
        step = None if carry is None else _gather(carry.step)
        while True:
            take = np.full(batch, carry is None)
            for i in range(batch):
                if lanes[i] is None and queue:
                    lanes[i] = array_seeds[i] = queue.pop(0)
                    take[i], clock[i] = True, 0.0
            if all(s is None for s in lanes):
                if os.path.exists(path):
                    os.remove(path)
                return True
            if take.any() or stale:
                arrays, states, keys, execute = host_inputs()
                fresh = init(arrays, states, keys) if take.any() else carry
                idle = np.asarray([s is None for s in lanes])
                carry = _refill(mesh)(fresh, fresh if carry is None else carry, _global(take, mesh, spec),
                                      _global(idle, mesh, spec))
                step, stale = np.where(take, 0, 0 if step is None else step), False
            t0 = time.perf_counter()
            carry = jax.block_until_ready(segment(arrays, execute, carry, params_g))
            seconds = time.perf_counter() - t0
            before, step, ended = step, _gather(carry.step), _gather(carry.done)
            active = np.asarray([s is not None for s in lanes])
            actions = np.where(active, step - before, 0)
            clock[active, 0] += seconds
            clock[:, 1] += seconds / max(1, int(actions.max())) * actions
            finished = {i: lanes[i] for i in range(batch) if lanes[i] is not None and ended[i]}
            index, host = _local_lanes(carry)  # one copy to the host for the lines and the checkpoint
            lines = self._write(task, method, index, host, finished, clock, compile_seconds)
            for i in finished:
                lanes[i] = None
            if self.bar is not None and finished:
                self.bar.update(label, len(finished), len(lines), sum(r["success"] for r in lines))
            _save_inflight(path, dict(meta, lanes=lanes, array_seeds=array_seeds, clock=clock.tolist()), index, host)
            if self.deadline is not None and bool(np.any(_gather(np.asarray([time.perf_counter() > self.deadline])))):
                return False

    def _write(self, task, method, index, host: episode_lib.EpisodeState, finished: dict[int, int], clock,
               compile_seconds) -> list[dict]:
        """Append the finished lanes this process holds (``host`` at lanes ``index``), one fsynced
        JSON line each; returns them."""
        lines = []
        for j, lane in enumerate(index):
            if lane not in finished:
                continue
            steps = int(host.step[j])
            failure = episode_lib.FailureReason(int(host.failure[j]))
            # Searches run: one per executed action, plus the one that found no action or no gain.
            plans = steps + (failure in (episode_lib.FailureReason.NO_IMPROVEMENT, episode_lib.FailureReason.NO_VALID_ACTION))
            rewards, iterations = host.rewards[j], host.iterations[j]
            lines.append(dict(
                task=task.name, method=method.name, seed=finished[lane], success=bool(host.success[j]),
                failure_reason=failure.label, steps=steps,
                planning_seconds_per_action=clock[lane, 1] / steps if steps else clock[lane, 0],
                trial_seconds=clock[lane, 0],
                batch_size=self.batch_size, segment_actions=self.segment_actions, compile_seconds=compile_seconds,
                initial_reward=float(rewards[0]), final_reward=float(rewards[steps]),
                mean_iterations=float(np.mean(iterations[:steps])) if steps else 0.0,
                rewards=[float(x) for x in rewards[:steps + 1]],
                improvements=[float(x) for x in host.improvements[j][:plans]],
                **self.common, time=time.strftime("%Y-%m-%dT%H:%M:%S%z")))
        if lines:
            with open(self.results_path, "a") as f:
                f.write("".join(json.dumps(line) + "\n" for line in lines))
                f.flush()
                os.fsync(f.fileno())
        self.written.extend(lines)
        return lines


# ----------------------------------------------------------------------------------------
# Summaries


SUMMARY_COLUMNS = ("task", "method", "trials", "success_rate", "steps_mean", "steps_sem",
                   "paper_success_rate", "paper_steps_mean")


def _results_of(out_dir: str) -> tuple[dict, list[dict]]:
    """``OUT/experiment.json`` ({} if none) and the trial lines of its config hash."""
    meta_path = os.path.join(out_dir, "experiment.json")
    meta = {}
    if os.path.exists(meta_path):
        with open(meta_path) as f:
            meta = json.load(f)
    rows = load_results(out_dir)
    if "config_hash" in meta:
        rows = [r for r in rows if r.get("config_hash") == meta["config_hash"]]
    return meta, rows


def summarize(exp: Experiment, out_dir: str, rows: list[dict] | None = None) -> list[dict]:
    """Per cell: trials, success rate, mean +- s.e.m. of steps over successes, paper numbers.

    ``rows``: the lines to summarize (default: ``out_dir``'s, of its config hash)."""
    rows = _results_of(out_dir)[1] if rows is None else rows
    table = []
    for task, method in exp.cells():
        cell = [r for r in rows if r["task"] == task.name and r["method"] == method.name]
        paper = exp.paper.get((task.name, method.name))
        table.append(dict(
            task=task.name, method=method.name, **_cell_stats(cell),
            paper_success_rate=paper.success_rate if paper else None,
            paper_steps_mean=paper.steps_mean if paper else None,
            paper_steps_sem=paper.steps_sem if paper else None,
            planning_seconds_per_action=float(np.mean([r["planning_seconds_per_action"] for r in cell])) if cell else None,
            devices=sorted({_device_label(r) for r in cell}),
        ))
    return table


def with_trap_test(row: dict, nu: float) -> dict:
    """A trial line of a run with IsTrapped's improvement test OFF, as it ends with the test ON
    at threshold ``nu`` (Sec. V-B: stop when (g_hat - g(x)) / |g(x)| < nu).

    Exact, not an estimate: the test only decides whether to stop, so up to the first search
    whose improvement is below ``nu`` the trap-on episode has the same searches, PRNG keys and
    pushes as the trap-off one, and there it fails with ``no_improvement`` after as many steps.
    """
    for t, improvement in enumerate(row["improvements"][:row["steps"]]):
        if improvement < nu:
            return dict(row, success=False, failure_reason=episode_lib.FailureReason.NO_IMPROVEMENT.label, steps=t,
                        final_reward=row["rewards"][t], improvements=row["improvements"][:t + 1],
                        rewards=row["rewards"][:t + 1])
    return row


TRAP_THRESHOLDS = (0.0, 0.01, 0.02, 0.03, 0.05)


def trap_study(exp: Experiment, out_dir: str, thresholds=TRAP_THRESHOLDS, rows: list[dict] | None = None) -> list[dict]:
    """`with_trap_test` over every trap-off cell: per cell and nu, success and steps.

    Rows: task, method, nu (None = the test off, as run), trials, success_rate, steps_mean,
    steps_sem, failures. Cells whose method has the test on, or whose lines predate the
    ``improvements`` field, are left out. ``rows`` as in `summarize`.
    """
    rows = _results_of(out_dir)[1] if rows is None else rows
    out = []
    for task, method in exp.cells():
        if method.planner.trap_test:
            continue
        cell = [r for r in rows if r["task"] == task.name and r["method"] == method.name and "improvements" in r]
        if not cell:
            continue
        for nu in (None, *thresholds):
            trials = cell if nu is None else [with_trap_test(r, nu) for r in cell]
            out.append(dict(task=task.name, method=method.name, nu=nu, **_cell_stats(trials)))
    return out


def _cell_stats(cell: list[dict]) -> dict:
    steps = np.array([r["steps"] for r in cell if r["success"]], float)
    return dict(trials=len(cell), success_rate=float(np.mean([r["success"] for r in cell])) if cell else None,
                steps_mean=float(steps.mean()) if steps.size else None,
                steps_sem=float(steps.std(ddof=1) / math.sqrt(steps.size)) if steps.size > 1 else None,
                failures={k: sum(1 for r in cell if not r["success"] and r["failure_reason"] == k)
                          for k in sorted({r["failure_reason"] for r in cell if not r["success"]})})


def _device_label(row: dict) -> str:
    cpus = row.get("host_cpus")
    return f"{row['device']} x{row['num_devices']}" + (f", {cpus} host CPU cores" if cpus else "")


def _pct(x):
    return "" if x is None else f"{100 * x:.0f}%"


def _steps(mean, sem):
    if mean is None:
        return "n/a"
    return f"{mean:.1f} ± {sem:.1f}" if sem is not None else f"{mean:.1f}"


def write_summary(exp: Experiment, out_dir: str, table: list[dict] | None = None) -> dict[str, str]:
    """summary.md (the paper's layout, ours beside the paper's), summary.csv and summary.png.

    Returns the paths written; without matplotlib there is no png (said on stderr)."""
    import csv

    meta, rows = _results_of(out_dir)
    table = summarize(exp, out_dir, rows) if table is None else table
    paths = {k: os.path.join(out_dir, f"summary.{k}") for k in ("md", "csv", "png")}
    with files.atomic_open(paths["csv"], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(SUMMARY_COLUMNS)
        for r in table:
            w.writerow(["" if r[c] is None else r[c] for c in SUMMARY_COLUMNS])

    devices = sorted({_device_label(r) for r in rows})
    lines = [f"# {exp.name}: {exp.description}", "",
             f"Config hash {meta.get('config_hash', '?')}, engine {meta.get('engine', '?')}, devices: "
             f"{', '.join(devices) or 'none'}.",
             "Each cell: our success rate, then mean ± standard error of steps over the successful trials, "
             "with the paper's number in brackets, and the trial count. Cells with fewer than 100 trials say so.", ""]
    methods = [m.name for m in exp.methods]
    lines.append("| task | " + " | ".join(methods) + " |")
    lines.append("|---|" + "---|" * len(methods))
    by = {(r["task"], r["method"]): r for r in table}
    for task in exp.tasks:
        cells = []
        for m in methods:
            r = by[(task.name, m)]
            if not r["trials"]:
                cells.append("not run" + (f" (paper {_pct(r['paper_success_rate'])}, "
                                          f"{_steps(r['paper_steps_mean'], r['paper_steps_sem'])})"
                                          if r["paper_success_rate"] is not None else ""))
                continue
            ours = f"**{_pct(r['success_rate'])}** {_steps(r['steps_mean'], r['steps_sem'])}"
            paper = (f" (paper **{_pct(r['paper_success_rate'])}** {_steps(r['paper_steps_mean'], r['paper_steps_sem'])})"
                     if r["paper_success_rate"] is not None else "")
            count = f", {'only ' if r['trials'] < 100 else ''}{r['trials']} trials"
            cells.append(ours + paper + count)
        lines.append(f"| {task.name} | " + " | ".join(cells) + " |")
    failures = [f"- {r['task']} | {r['method']}: " + ", ".join(f"{k} {v}" for k, v in r["failures"].items())
                for r in table if r["failures"]]
    if failures:
        lines += ["", "Failure reasons (count):", *failures]
    timing = [f"- {r['task']} | {r['method']}: {r['planning_seconds_per_action']:.2f} s per action of a batch "
              f"({'; '.join(r['devices'])})" for r in table if r["planning_seconds_per_action"] is not None]
    if timing:
        lines += ["", "Planning time (the lanes plan and execute each action in lock step):", *timing]
    study = trap_study(exp, out_dir, rows=rows)
    if study:
        lines += ["", "IsTrapped's improvement test applied afterwards to the trap-off cells (`evaluate.with_trap_test`; "
                  "exact: a trial is the same until the test fires). nu = 0.05 is the paper's.", "",
                  "| task | method | nu | success | steps | failures |", "|---|---|---|---|---|---|"]
        for r in study:
            nu = "off (as run)" if r["nu"] is None else f"{r['nu']:g}"
            fails = ", ".join(f"{k} {v}" for k, v in r["failures"].items())
            lines.append(f"| {r['task']} | {r['method']} | {nu} | {_pct(r['success_rate'])} of {r['trials']} | "
                         f"{_steps(r['steps_mean'], r['steps_sem'])} | {fails} |")
    with files.atomic_open(paths["md"]) as f:
        f.write("\n".join(lines) + "\n")
    try:
        plot_summary(exp, table, paths["png"])
    except ImportError as err:  # e.g. a GPU host with only the wheels the run needs
        print(f"summary.png not written: {err}", file=sys.stderr)
        del paths["png"]
    return paths


def plot_summary(exp: Experiment, table: list[dict], path: str) -> None:
    """Success and steps per cell, ours as bars, the paper's as black marks (Figs. 5-6 style)."""
    from pushsort_jax.show import figure

    methods = [m.name for m in exp.methods]
    tasks = [t.name for t in exp.tasks]
    by = {(r["task"], r["method"]): r for r in table}
    fig = figure(max(8, 1.6 * len(tasks) * max(1, len(methods)) / 2), 4.2)
    axes = fig.subplots(1, 2)
    width = 0.8 / len(methods)
    x = np.arange(len(tasks))
    for j, m in enumerate(methods):
        offs = x - 0.4 + width * (j + 0.5)
        rate = [100 * (by[(t, m)]["success_rate"] or 0) for t in tasks]
        steps = [by[(t, m)]["steps_mean"] or 0 for t in tasks]
        sem = [by[(t, m)]["steps_sem"] or 0 for t in tasks]
        axes[0].bar(offs, rate, width, label=m)
        axes[1].bar(offs, steps, width, yerr=sem, label=m)
        for ax, key, scale in ((axes[0], "paper_success_rate", 100), (axes[1], "paper_steps_mean", 1)):
            pts = [(o, by[(t, m)][key] * scale) for o, t in zip(offs, tasks) if by[(t, m)][key] is not None]
            if pts:
                ax.scatter(*zip(*pts), marker="_", s=200, color="black", zorder=3,
                           label="paper" if j == 0 and key == "paper_success_rate" else None)
    axes[0].set_ylabel("success (%)")
    axes[1].set_ylabel("steps (successful trials)")
    for ax in axes:
        ax.set_xticks(x, tasks, rotation=30, ha="right", fontsize=8)
    axes[0].set_ylim(0, 105)
    axes[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"{exp.name}: ours (bars) and the paper (black marks)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
