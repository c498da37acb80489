"""The run: every cell's lanes kept busy, segment by segment, results written as trials end."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import sys
import threading
import time

import jax
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from pushsort_jax import engines as engines_lib
from pushsort_jax import episode as episode_lib
from pushsort_jax import files
from pushsort_jax.errors import InputError
from pushsort_jax.evaluate.inflight import _load_inflight, _save_inflight, inflight_path
from pushsort_jax.evaluate.lock import OutDirLock
from pushsort_jax.evaluate.programs import TRIAL_AXIS, _compiled, _gather, _global, _local_lanes, _refill, trial_mesh
from pushsort_jax.evaluate.progress import _Progress
from pushsort_jax.evaluate.results import _repair_tail, append_lines, prepare_out_dir
from pushsort_jax.evaluate.trials import _TaskScenes, method_config
from pushsort_jax.experiment import Experiment, Method, Task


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
            raise ValueError(f"{what}s: unknown {what} {unknown[0]!r}; {exp.name} has: {', '.join(by)}")
        return tuple(by[n] for n in names)

    return dataclasses.replace(exp, tasks=pick(exp.tasks, tasks, "task"), methods=pick(exp.methods, methods, "method"),
                               paper={k: v for k, v in exp.paper.items()
                                      if (not tasks or k[0] in tasks) and (not methods or k[1] in methods)})


def pending_trials(exp: Experiment, rows: list[dict], seeds) -> dict[tuple[str, str], list[int]]:
    """``{(task, method): seeds}`` of each cell of ``exp`` that the result ``rows`` lack."""
    done = {(r["task"], r["method"], r["seed"]) for r in rows}
    return {(t.name, m.name): [s for s in seeds if (t.name, m.name, s) not in done] for t, m in exp.cells()}


def check_memory(exp: Experiment, lanes: int, device=None) -> None:
    """Every MCTS method's ``lanes`` search trees, on every task's scenes, fit the free memory
    of ``device`` (`mcts.MCTSConfig.check_memory`; root-parallel: every tree); a ValueError naming ``batch_size`` and the
    cell otherwise, before anything is allocated or compiled."""
    from pushsort_jax import mcts as mcts_lib
    from pushsort_jax import world as world_lib
    from pushsort_jax.scene import sample_scene

    for task in exp.tasks:
        state = None
        for method in exp.methods:
            search = method.planner.planner
            if not isinstance(search, (mcts_lib.MCTSConfig, mcts_lib.RootParallelMCTS)):
                continue
            if state is None:
                state = world_lib.initial_state(sample_scene(task.scene, seed=0))
            try:
                search.check_memory(state, world_lib.NUM_ACTIONS, lanes=lanes, device=device, field="batch_size")
            except ValueError as err:
                raise ValueError(f"{err} (method {method.name!r}, task {task.name!r}; lower the batch size)") from None


class _StopRequest:
    """Set by the first SIGINT or SIGTERM during `run`: the run stops after the segment in
    flight, saved like a time-budget stop, so an interrupted eval loses no finished action.
    A second signal does what it did before `run` (KeyboardInterrupt; termination)."""

    signals = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.requested = False
        self._previous = {}

    def _handle(self, signum, frame):
        if self.requested:  # a second signal: the caller's own handling, now
            previous = self._previous[signum]
            self.restore()
            if callable(previous):
                previous(signum, frame)
            else:
                signal.raise_signal(signum)
            return
        self.requested = True
        print(f"\n{signal.Signals(signum).name}: stopping after the segment in flight (trials in flight are saved; "
              f"signal again to stop now)", file=sys.stderr, flush=True)

    @contextlib.contextmanager
    def installed(self):
        # Python delivers signals to the main thread only; elsewhere (a worker thread) nothing changes.
        # A signal the caller ignores (a background job's SIGINT) stays ignored.
        if threading.current_thread() is threading.main_thread():
            for sig in self.signals:
                if signal.getsignal(sig) is not signal.SIG_IGN:
                    self._previous[sig] = signal.signal(sig, self._handle)
        try:
            yield self
        finally:
            self.restore()

    def restore(self):
        for sig, previous in self._previous.items():
            signal.signal(sig, previous if previous is not None else signal.SIG_DFL)
        self._previous = {}


def run(exp: Experiment, out_dir: str, *, trials: int | None = None, seed_offset: int = 0,
        engine: str | None = None, batch_size: int | None = None, devices=None, progress: bool = True,
        tasks=None, methods=None, segment_actions: int = 8, time_budget: float | None = None,
        log=None, lock: OutDirLock | None = None) -> list[dict]:
    """Run every cell's missing trials (seeds ``seed_offset .. seed_offset + trials - 1``).

    ``tasks`` / ``methods`` restrict the run to those cells (see `select`). ``batch_size`` lanes
    run at once, each advancing by segments of ``segment_actions`` actions (see the module
    docstring). With ``time_budget`` (seconds), the run stops before a segment that would end
    past it (predicted by the last segment's time; a call runs at least one), trials in flight
    saved; the same call continues it. A SIGINT or SIGTERM
    (Ctrl-C, a scheduler's stop) stops it the same way, after the segment in flight (`_StopRequest`).
    Returns the rows this process wrote. Validates everything before compiling anything, raising `errors.InputError`
    (a ValueError) that names the field; then ``log``, if given, gets one line saying what runs
    where.

    One run per folder: once the inputs are checked, and before anything is written to
    ``out_dir``, the run takes the folder's lock (`lock.OutDirLock`), or raises
    `errors.OutDirLocked` (an InputError) naming the run that holds it. By default the lock is
    given back when `run` returns; a caller that writes more there afterwards (the CLI's summary)
    passes its own ``lock`` for ``out_dir``, which `run` acquires if it is not held yet and leaves
    held. With several processes only process 0 holds it (they are one run, see `lock`).
    """
    try:  # every value checked before anything compiles or is written (errors.InputError)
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
        # A pair PLAN+EXECUTE plans with one engine and executes with the other (`engines.resolve_pair`).
        engine_name, push_fn, execute_push = engines_lib.resolve_pair(engine or exp.engine)
        subset = select(exp, tasks, methods)
        for method in subset.methods:
            if method.policy is not None:  # before anything compiles or is written; the weights load per method later
                from pushsort_jax import policy as policy_lib

                try:
                    policy_lib.resolve_policy(method.policy)
                except policy_lib.CheckpointError as err:
                    raise ValueError(f"method {method.name!r}: policy: {err}") from None
        digest = exp.digest(engine_name)
        if lock is not None and os.path.realpath(lock.out_dir) != os.path.realpath(out_dir):
            raise ValueError(f"lock: is the lock of {lock.out_dir!r}, not of out {out_dir!r}")
        files.make_dir(out_dir)  # on every process, before the lock's collective (an error here stops them all)
    except ValueError as err:
        raise InputError(str(err)) from None
    own_lock = lock is None
    lock = OutDirLock(out_dir) if own_lock else lock
    try:
        try:
            lock.acquire()  # errors.OutDirLocked (an InputError): nothing has been written to the folder yet
            existing = prepare_out_dir(out_dir, exp, digest, engine_name)
        except InputError:
            raise
        except ValueError as err:
            raise InputError(str(err)) from None
        return _run_locked(subset, out_dir, existing, digest=digest, engine_name=engine_name, push_fn=push_fn,
                           execute_push=execute_push, trials=trials, seed_offset=seed_offset, batch_size=batch_size,
                           devices=devices, progress=progress, segment_actions=segment_actions, time_budget=time_budget, log=log)
    finally:
        if own_lock:
            lock.release()


def _run_locked(exp: Experiment, out_dir: str, existing: list[dict], *, digest, engine_name, push_fn, execute_push,
                trials, seed_offset, batch_size, devices, progress, segment_actions, time_budget, log) -> list[dict]:
    """`run` once its inputs are checked and the folder is its own: the cells' trials."""
    mesh = trial_mesh(devices)
    num_devices = mesh.devices.size
    batch_size = -(-batch_size // num_devices) * num_devices  # every device gets the same share
    # This process's own device: another process's cannot report its memory here.
    try:
        check_memory(exp, batch_size // num_devices, mesh.local_devices[0])
    except ValueError as err:
        raise InputError(str(err)) from None
    todo = pending_trials(exp, existing, range(seed_offset, seed_offset + trials))
    device_kind = getattr(mesh.devices.flat[0], "device_kind", mesh.devices.flat[0].platform)
    if log is not None:
        log(f"{exp.name}: {len(exp.tasks)} tasks x {len(exp.methods)} methods, {trials} trials per cell from seed "
            f"{seed_offset}; engine {engine_name}; {num_devices} device(s) ({device_kind}) "
            f"in {jax.process_count()} process(es); results in {out_dir}/")
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        # Every process has read the same results before anyone appends (same todo lists).
        multihost_utils.sync_global_devices("pushsort_eval_start")
    name = "results.jsonl" if jax.process_count() == 1 else f"results.p{jax.process_index()}.jsonl"
    cell_run = _CellRun(
        results_path=os.path.join(out_dir, name), cells_path=os.path.join(out_dir, name.replace("results", "cells", 1)),
        run_id=_run_id(), out_dir=out_dir, mesh=mesh,
        batch_size=batch_size, segment_actions=segment_actions,
        common=dict(config_hash=digest, engine=engine_name, device=device_kind,
                    num_devices=num_devices, host_cpus=os.cpu_count(), process=jax.process_index(),
                    versions=episode_lib.versions()),
        deadline=None if time_budget is None else time.perf_counter() + time_budget,
        bar=_Progress(sum(len(v) for v in todo.values())) if progress and jax.process_index() == 0 else None)
    _repair_tail(cell_run.results_path)
    with cell_run.stop.installed():
        _run_cells(exp, todo, cell_run, (push_fn, execute_push), out_dir, time_budget)
    if cell_run.bar is not None:
        cell_run.bar.close()
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        # Every process has appended its lines before anyone reads them back (the CLI counts the
        # trials left from all processes' files; without this it raced a slower peer's last line).
        multihost_utils.sync_global_devices("pushsort_eval_end")
    return cell_run.written


def _run_cells(exp: Experiment, todo, cell_run: _CellRun, pushes, out_dir: str, time_budget) -> None:
    """`run`'s loop over the cells with trials left, until done or stopped. ``pushes``: the planning and the
    executing transition (None: the planning one), `engines.resolve_pair`'s."""
    plan_push, execute_push = pushes
    scenes: dict[str, tuple[_TaskScenes, episode_lib.Problem]] = {}
    for task, method in exp.cells():
        remaining = todo[(task.name, method.name)]
        if not remaining:
            continue
        if cell_run.stop_reason(deadline=False):  # signalled while the last cell ended: start no other
            print("stopped by a signal before the next cell; the same command continues", file=sys.stderr, flush=True)
            return
        if task.name not in scenes:  # once per task, for the seeds any of its methods still needs
            needed = sorted({s for m in exp.methods for s in todo[(task.name, m.name)]})
            try:
                built = _TaskScenes.build(task, needed, exp.task_physics(task))
            except ValueError as err:  # a scene the task's distribution cannot draw: the config's fault
                raise InputError(str(err)) from None
            scenes[task.name] = built, episode_lib.Problem(
                world=built.world, num_classes=task.scene.num_classes, eps=task.scene.eps, plan_push=plan_push,
                execute_push=execute_push)
        stopped = cell_run.cell(task, method, *scenes[task.name], remaining)
        if stopped:
            why = "stopped by a signal" if stopped == "signal" else f"time budget of {time_budget:g} s reached"
            print(f"{why}: trials in flight saved to {inflight_path(out_dir, task.name, method.name)}; "
                  f"the same command continues", file=sys.stderr, flush=True)
            return


def _run_id() -> str:
    """One id per `run` call, the same in every process (its cells lines are grouped by it)."""
    stamp = np.int64(time.time_ns() // 1000)
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        stamp = multihost_utils.broadcast_one_to_all(stamp)
    return f"run-{int(stamp)}"


@dataclasses.dataclass
class _CellRun:
    """The lane loop of `run`, one (task, method) cell at a time (state shared across cells)."""

    results_path: str
    cells_path: str  # this process's wall-time record (`results.CELL_RUNS_GLOB`)
    run_id: str
    out_dir: str
    mesh: Mesh
    batch_size: int
    segment_actions: int
    common: dict  # fields of every result line (config hash, engine, device, versions, ...)
    deadline: float | None
    bar: _Progress | None
    written: list = dataclasses.field(default_factory=list)
    stop: _StopRequest = dataclasses.field(default_factory=_StopRequest)

    def stop_reason(self, *, deadline: bool = True, next_seconds: float = 0.0) -> str | None:
        """``"signal"`` if any process was signalled, else (``deadline``) ``"deadline"`` if any
        would pass the deadline within ``next_seconds`` (the segment just run: the next one is
        predicted to take as long), else None. Every process asks at the same points, so all of
        them stop after the same segment."""
        late = (deadline and self.deadline is not None
                and time.perf_counter() + next_seconds > self.deadline)
        signalled, late = np.any(_gather(np.asarray([[self.stop.requested, late]])), axis=0)
        return "signal" if signalled else "deadline" if late else None

    def cell(self, task: Task, method: Method, scenes: _TaskScenes, problem: episode_lib.Problem,
             remaining: list[int]) -> str | None:
        """Run the cell's ``remaining`` seeds; None once they are done, else why it stopped
        (`stop_reason`)."""
        started, finished_here = time.perf_counter(), 0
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
                return None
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
            finished_here += len(lines)
            # Cumulative, after every segment: a killed run loses at most one segment's record.
            append_lines(self.cells_path, [dict(
                task=task.name, method=method.name, config_hash=self.common["config_hash"], run=self.run_id,
                process=jax.process_index(), wall_seconds=time.perf_counter() - started,
                trials_finished=finished_here, batch_size=batch, engine=self.common["engine"],
                device=self.common["device"], num_devices=mesh.devices.size,
                time=time.strftime("%Y-%m-%dT%H:%M:%S%z"))])
            for i in finished:
                lanes[i] = None
            if self.bar is not None and finished:
                self.bar.update(label, len(finished), len(lines), sum(r["success"] for r in lines))
            if not queue and all(s is None for s in lanes):
                continue  # the cell is done: the loop's top removes the in-flight file, nothing to save
            _save_inflight(path, dict(meta, lanes=lanes, array_seeds=array_seeds, clock=clock.tolist()), index, host)
            # Predictive: a segment that would end past the budget does not start (a segment of
            # Algorithm 1 on 2 CPU cores is half an hour; stopping after it overran the budget by that).
            stopped = self.stop_reason(next_seconds=seconds)
            if stopped:
                return stopped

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
            plans = failure.searches(steps)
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
        append_lines(self.results_path, lines)
        self.written.extend(lines)
        return lines
