"""Batched, sharded, resumable evaluation of an `experiment.Experiment` (Sec. VI).

For every (task, method) cell, trials run in batches: one compiled program per cell,
``jit(shard_map(vmap(run_episode)))``, with the trial axis sharded over every device JAX
sees (`trial_mesh`, a ``NamedSharding`` on the ``"trials"`` axis). Each device runs its own
slice of the batch; on several processes (``jax.distributed``) the mesh spans all of them
and each process feeds and reads only its addressable shards.

Results are one JSON line per finished trial in ``OUT/results.jsonl`` (``results.p<k>.jsonl``
for process k of several), appended and fsynced after every batch. A killed run resumes:
trials already on file are skipped, a torn last line is cut off, and nothing is written
twice. ``OUT/experiment.json`` pins the config hash; a directory holding another config's
results is refused before any work starts. `summarize` merges every process's lines.

Timing: the trials of a batch run in lock step (a vmapped while loop runs until its last
trial ends), so ``planning_seconds_per_action`` of a trial is the batch's wall time divided
by its loop iterations: the time to plan and execute one action *for the whole batch*.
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

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from pushsort_jax import engines as engines_lib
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


def _global(tree, mesh: Mesh, spec: PartitionSpec):
    """Host numpy leaves (identical on every process) as global arrays on ``mesh``."""
    sharding = NamedSharding(mesh, spec)

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree.map(put, tree)


def _local_rows(out: episode_lib.EpisodeState) -> dict[int, dict]:
    """The trial rows this process can address: {batch index: fields}."""
    fields = dict(success=out.success, failure=out.failure, step=out.step, rewards=out.rewards, iterations=out.iterations)
    rows: dict[int, dict] = {}
    for name, array in fields.items():
        for shard in array.addressable_shards:
            start = shard.index[0].start or 0
            data = np.asarray(shard.data)
            for j in range(data.shape[0]):
                rows.setdefault(start + j, {})[name] = data[j]
    return rows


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


def load_policy(method: Method):
    """(rollout_policy fn, params) of a method: the learned policy if it names one."""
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
        tmp = meta_path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(meta, f, indent=1)
        os.replace(tmp, meta_path)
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
        tasks=None, methods=None) -> list[dict]:
    """Run every cell's missing trials (seeds ``seed_offset .. seed_offset + trials - 1``).

    ``tasks`` / ``methods`` restrict the run to those cells (see `select`). Returns the rows
    this process wrote. Validates everything before compiling anything.
    """
    trials = exp.trials if trials is None else trials
    if not isinstance(trials, int) or trials < 1:
        raise ValueError(f"trials: must be a positive int, got {trials!r}")
    if not isinstance(seed_offset, int) or seed_offset < 0:
        raise ValueError(f"seed_offset: must be a non-negative int, got {seed_offset!r}")
    batch_size = exp.batch_size if batch_size is None else batch_size
    if not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size: must be a positive int, got {batch_size!r}")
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
    bar = _Progress(sum(len(v) for v in todo.values())) if progress and jax.process_index() == 0 else None
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        # Every process has read the same results before anyone appends (same todo lists).
        multihost_utils.sync_global_devices("pushsort_eval_start")
    name = "results.jsonl" if jax.process_count() == 1 else f"results.p{jax.process_index()}.jsonl"
    path = os.path.join(out_dir, name)
    _repair_tail(path)
    versions = episode_lib.versions()
    device = mesh.devices.flat[0]
    device_name = getattr(device, "device_kind", device.platform)
    written = []
    for task in exp.tasks:
        needed = sorted({s for m in exp.methods for s in todo[(task.name, m.name)]})
        if not needed:
            continue
        scenes = _TaskScenes.build(task, needed, exp.physics)
        problem = episode_lib.Problem(world=scenes.world, num_classes=task.scene.num_classes, eps=task.scene.eps,
                                      plan_push=push_fn)
        for method in exp.methods:
            remaining = todo[(task.name, method.name)]
            if not remaining:
                continue
            config, params = load_policy(method)
            program, compile_seconds = _program(problem, config, mesh), None
            label = f"{task.name} | {method.name}"
            for start in range(0, len(remaining), batch_size):
                chunk = remaining[start:start + batch_size]
                # Pad the last batch with copies of its first trial: one shape, one compile.
                padded = chunk + [chunk[0]] * (batch_size - len(chunk))
                arrays, states, keys, execute = scenes.batch_arrays(padded, task.friction_noise)
                spec = PartitionSpec(TRIAL_AXIS)
                inputs = (_global(arrays, mesh, spec), _global(states, mesh, spec), _global(keys, mesh, spec),
                          _global(execute, mesh, spec), _global(params, mesh, PartitionSpec()))
                if compile_seconds is None:
                    # Compile ahead of time, so that no trial's planning time includes it.
                    t0 = time.perf_counter()
                    program = program.lower(*inputs).compile()
                    compile_seconds = time.perf_counter() - t0
                t0 = time.perf_counter()
                out = jax.block_until_ready(program(*inputs))
                seconds = time.perf_counter() - t0
                rows = _local_rows(out)
                loop_steps = max(1, int(max(int(r["step"]) for r in rows.values())))
                lines = []
                for index, r in sorted(rows.items()):
                    if index >= len(chunk):
                        continue
                    steps = int(r["step"])
                    lines.append(dict(
                        task=task.name, method=method.name, seed=chunk[index], success=bool(r["success"]),
                        failure_reason=episode_lib.FailureReason(int(r["failure"])).label, steps=steps,
                        planning_seconds_per_action=seconds / loop_steps, batch_seconds=seconds,
                        batch_size=batch_size, compile_seconds=compile_seconds, initial_reward=float(r["rewards"][0]),
                        final_reward=float(r["rewards"][steps]),
                        mean_iterations=float(np.mean(r["iterations"][:steps])) if steps else 0.0,
                        config_hash=digest, engine=engine_name, device=device_name, num_devices=num_devices,
                        host_cpus=os.cpu_count(),
                        process=jax.process_index(), versions=versions,
                        time=time.strftime("%Y-%m-%dT%H:%M:%S%z")))
                with open(path, "a") as f:
                    f.write("".join(json.dumps(line) + "\n" for line in lines))
                    f.flush()
                    os.fsync(f.fileno())
                written.extend(lines)
                if bar is not None:
                    # Process 0 counts the whole batch; the success so far is over its own trials.
                    bar.update(label, len(chunk), len(lines), sum(line["success"] for line in lines))
    if bar is not None:
        bar.close()
    return written


# ----------------------------------------------------------------------------------------
# Summaries


SUMMARY_COLUMNS = ("task", "method", "trials", "success_rate", "steps_mean", "steps_sem",
                   "paper_success_rate", "paper_steps_mean")


def summarize(exp: Experiment, out_dir: str) -> list[dict]:
    """Per cell: trials, success rate, mean +- s.e.m. of steps over successes, paper numbers."""
    rows = load_results(out_dir)
    meta_path = os.path.join(out_dir, "experiment.json")
    if os.path.exists(meta_path):
        with open(meta_path) as f:
            digest = json.load(f)["config_hash"]
        rows = [r for r in rows if r.get("config_hash") == digest]
    table = []
    for task, method in exp.cells():
        cell = [r for r in rows if r["task"] == task.name and r["method"] == method.name]
        steps = np.array([r["steps"] for r in cell if r["success"]], float)
        paper = exp.paper.get((task.name, method.name))
        table.append(dict(
            task=task.name, method=method.name, trials=len(cell),
            success_rate=float(np.mean([r["success"] for r in cell])) if cell else None,
            steps_mean=float(steps.mean()) if steps.size else None,
            steps_sem=float(steps.std(ddof=1) / math.sqrt(steps.size)) if steps.size > 1 else None,
            paper_success_rate=paper.success_rate if paper else None,
            paper_steps_mean=paper.steps_mean if paper else None,
            paper_steps_sem=paper.steps_sem if paper else None,
            failures={k: sum(1 for r in cell if not r["success"] and r["failure_reason"] == k)
                      for k in sorted({r["failure_reason"] for r in cell if not r["success"]})},
            planning_seconds_per_action=float(np.mean([r["planning_seconds_per_action"] for r in cell])) if cell else None,
            devices=sorted({_device_label(r) for r in cell}),
        ))
    return table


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
    """summary.md (the paper's layout, ours beside the paper's), summary.csv and summary.png."""
    import csv

    table = summarize(exp, out_dir) if table is None else table
    paths = {k: os.path.join(out_dir, f"summary.{k}") for k in ("md", "csv", "png")}
    with open(paths["csv"] + ".tmp", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(SUMMARY_COLUMNS)
        for r in table:
            w.writerow(["" if r[c] is None else r[c] for c in SUMMARY_COLUMNS])
    os.replace(paths["csv"] + ".tmp", paths["csv"])

    meta = {}
    if os.path.exists(os.path.join(out_dir, "experiment.json")):
        with open(os.path.join(out_dir, "experiment.json")) as f:
            meta = json.load(f)
    rows = load_results(out_dir)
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
        lines += ["", "Planning time (a batch of trials plans and executes each action in lock step):", *timing]
    with open(paths["md"] + ".tmp", "w") as f:
        f.write("\n".join(lines) + "\n")
    os.replace(paths["md"] + ".tmp", paths["md"])
    plot_summary(exp, table, paths["png"])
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
