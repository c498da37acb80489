"""The run: every cell's lanes kept busy, segment by segment, results written as trials end."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import itertools
import os
import signal
import sys
import threading
import time

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from pushsort_jax import engines as engines_lib
from pushsort_jax import episode as episode_lib
from pushsort_jax import files
from pushsort_jax import world as world_lib
from pushsort_jax.errors import InputError
from pushsort_jax.evaluate.inflight import _load_inflight, _save_inflight, batches_in_flight, inflight_path, read_lanes
from pushsort_jax.evaluate.lock import OutDirLock
from pushsort_jax.evaluate.programs import (TRIAL_AXIS, _compiled, _from_local, _gather, _global, _local_lanes, _refill,
                                            trial_mesh)
from pushsort_jax.evaluate.progress import _Progress
from pushsort_jax.evaluate.results import _repair_tail, append_lines, prepare_out_dir
from pushsort_jax.evaluate.trials import _TaskScenes, lane_arrays, method_config
from pushsort_jax.experiment import Experiment, Method, Task
from pushsort_jax.scene import sample_scene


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
        mix_tasks: bool = False, scene_workers: int | None = 0, log=None,
        lock: OutDirLock | None = None) -> list[dict]:
    """Run every cell's missing trials (seeds ``seed_offset .. seed_offset + trials - 1``).

    ``tasks`` / ``methods`` restrict the run to those cells (see `select`). ``batch_size`` lanes
    run at once, each advancing by segments of ``segment_actions`` actions (see the module
    docstring). With ``time_budget`` (seconds), the run stops before a segment that would end
    past it (predicted by the last segment's time; a call runs at least one), trials in flight
    saved; the same call continues it. A SIGINT or SIGTERM
    (Ctrl-C, a scheduler's stop) stops it the same way, after the segment in flight (`_StopRequest`).
    With ``mix_tasks``, a method's tasks of one scene layout (object shapes, physics and eps; obstacle
    counts may differ, `world.shared_layout`) share one batch's lanes instead of a batch each (`_batches`):
    more trials at once for a GPU, and
    the lanes a cell's last trials leave idle take the other cells' trials. ``scene_workers``: processes that
    draw the scenes the folder's scene file lacks (`scene.sample_scenes`: 0, the default, draws them here;
    None, as the CLI passes, one per core on a host of more than 2; a script that calls `run` with
    processes needs the ``if __name__ == "__main__":`` guard that spawning asks for). Returns the rows this process
    wrote. Validates everything before compiling anything, raising `errors.InputError` (a ValueError)
    that names the field; then ``log``, if given, gets one line saying what runs where.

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
        if not isinstance(mix_tasks, bool):
            raise ValueError(f"mix_tasks: must be True or False, got {mix_tasks!r}")
        if scene_workers is not None and (not isinstance(scene_workers, int) or isinstance(scene_workers, bool)
                                          or scene_workers < -1):
            raise ValueError(f"scene_workers: must be None, -1, 0 or a number of processes, got {scene_workers!r}")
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
                           devices=devices, progress=progress, segment_actions=segment_actions, time_budget=time_budget,
                           mix_tasks=mix_tasks, scene_workers=scene_workers, log=log)
    finally:
        if own_lock:
            lock.release()


def _run_locked(exp: Experiment, out_dir: str, existing: list[dict], *, digest, engine_name, push_fn, execute_push,
                trials, seed_offset, batch_size, devices, progress, segment_actions, time_budget, mix_tasks,
                scene_workers, log) -> list[dict]:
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
        _run_cells(exp, todo, cell_run, (push_fn, execute_push), out_dir, time_budget, mix_tasks, scene_workers)
    if cell_run.bar is not None:
        cell_run.bar.close()
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        # Every process has appended its lines before anyone reads them back (the CLI counts the
        # trials left from all processes' files; without this it raced a slower peer's last line).
        multihost_utils.sync_global_devices("pushsort_eval_end")
    return cell_run.written


def _batches(exp: Experiment, todo, world_of, mix_tasks: bool):
    """``(method, tasks)`` of each batch to run, in table order: every cell with trials left on its own, or
    (``mix_tasks``) with the later cells of its method whose scenes have its layout but for the obstacle
    count (`world.shared_layout`), its physics and its eps. ``world_of(task)``: ``(layout, physics)`` of
    the task's scenes (`world.World`'s)."""
    placed = set()
    for task, method in exp.cells():
        if (task.name, method.name) in placed or not todo[(task.name, method.name)]:
            continue
        tasks = [task]
        if mix_tasks:
            layout, physics = world_of(task)
            for other in exp.tasks:
                if (other.name != task.name and todo[(other.name, method.name)]
                        and (other.name, method.name) not in placed and other.scene.eps == task.scene.eps
                        and world_of(other)[1] == physics
                        and world_lib.shared_layout([layout, world_of(other)[0]]) is not None):
                    tasks.append(other)
        placed.update((t.name, method.name) for t in tasks)
        yield method, tuple(tasks)


def _run_cells(exp: Experiment, todo, cell_run: _CellRun, pushes, out_dir: str, time_budget, mix_tasks=False,
               scene_workers=0) -> None:
    """`run`'s loop over the batches of cells with trials left (`_batches`), until done or stopped. ``pushes``:
    the planning and the executing transition (None: the planning one), `engines.resolve_pair`'s."""
    plan_push, execute_push = pushes
    scenes: dict[str, _TaskScenes] = {}

    def needed(task: Task) -> list[int]:  # the seeds any of the task's methods still needs
        return sorted({s for m in exp.methods for s in todo[(task.name, m.name)]})

    def build(task: Task, seeds) -> _TaskScenes:  # kept in the folder's scene file (`_TaskScenes.build`)
        try:
            return _TaskScenes.build(task, seeds, exp.task_physics(task), cache_dir=out_dir, workers=scene_workers)
        except ValueError as err:  # a scene the task's distribution cannot draw: the config's fault
            raise InputError(str(err)) from None

    def task_scenes(task: Task) -> _TaskScenes:
        if task.name not in scenes:  # once per task
            scenes[task.name] = build(task, needed(task))
        return scenes[task.name]

    @functools.cache
    def world_of(task: Task):  # one scene of the task, not all of them: the batches are formed before any runs
        world = build(task, needed(task)[:1]).world
        return world.layout, world.physics

    for method, tasks in _batches(exp, todo, world_of, mix_tasks):
        if cell_run.stop_reason(deadline=False):  # signalled while the last batch ended: start no other
            print("stopped by a signal before the next cell; the same command continues", file=sys.stderr, flush=True)
            return
        built = [task_scenes(t) for t in tasks]
        # A batch of tasks with 2-4 classes plans with 4: g(x) (Eqs. 3-7) and Sorted(x) (Eq. 2) leave a class
        # without objects out, so a 2-class scene's reward and test are its own (objective.reward_terms).
        # Tasks of 1-3 obstacles run in a world of 3, a scene's empty slots parked (world.shared_layout).
        world = world_lib.cached_world(world_lib.shared_layout([b.world.layout for b in built]), built[0].world.physics)
        problem = episode_lib.Problem(
            world=world, num_classes=max(t.scene.num_classes for t in tasks), eps=tasks[0].scene.eps,
            plan_push=plan_push, execute_push=execute_push)
        stopped = cell_run.cell(tasks, method, built, problem, {t.name: todo[(t.name, method.name)] for t in tasks})
        if stopped:
            why = "stopped by a signal" if stopped == "signal" else f"time budget of {time_budget:g} s reached"
            print(f"{why}: trials in flight saved to {inflight_path(out_dir, _batch_name(tasks), method.name)}; "
                  f"the same command continues", file=sys.stderr, flush=True)
            return


def _batch_name(tasks) -> str:
    """The task field of a batch's checkpoint: its task's name, or its tasks' names joined by " + "."""
    return " + ".join(t.name for t in tasks)


def _lane_fields(lanes, held, clock, *, several: bool) -> dict:
    """A batch's lanes as its checkpoint keeps them: the seed each lane runs (``lanes``, None: idle), the
    seed whose scene it holds (``array_seeds``), its ``clock``, and with ``several`` tasks the task of
    each lane's scene (``lane_tasks``; a lane runs the task of the scene it holds)."""
    fields = dict(lanes=[None if item is None else item[1] for item in lanes], array_seeds=[s for _, s in held],
                  clock=np.asarray(clock).tolist())
    if several:
        fields["lane_tasks"] = [t for t, _ in held]
    return fields


def _interleaved(remaining: dict[str, list[int]]) -> list[tuple[str, int]]:
    """``(task, seed)`` of every trial left, the tasks taking turns: a batch of several tasks that stops
    early has run each cell's first seeds, not one cell's."""
    queues = [[(name, s) for s in seeds] for name, seeds in remaining.items()]
    return [item for round_ in itertools.zip_longest(*queues) for item in round_ if item is not None]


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

    def cell(self, tasks: tuple[Task, ...], method: Method, scenes: list[_TaskScenes], problem: episode_lib.Problem,
             remaining: dict[str, list[int]]) -> str | None:
        """Run the ``remaining`` seeds of the cells ``(task, method)`` of ``tasks`` in one batch's lanes (one
        task but for `run`'s ``mix_tasks``); None once they are done, else why it stopped (`stop_reason`)."""
        started = time.perf_counter()
        finished_here = {t.name: 0 for t in tasks}
        config, params = method_config(method)
        mesh, batch = self.mesh, self.batch_size
        spec = PartitionSpec(TRIAL_AXIS)
        by_name = {t.name: (t, built) for t, built in zip(tasks, scenes)}
        queue = _interleaved(remaining)
        lanes: list[tuple[str, int] | None] = [None] * batch  # the (task, seed) each lane runs (None: idle)
        held = [queue[0]] * batch  # whose scene arrays each lane holds

        def host_inputs(lanes_held):
            items = [(by_name[name][1].specs[seed], seed, by_name[name][0].friction_noise) for name, seed in lanes_held]
            return tuple(_global(x, mesh, spec) for x in lane_arrays(items, problem.world.num_obstacles))

        arrays, states, keys, execute = host_inputs(held)
        params_g = _global(params, mesh, PartitionSpec())
        init, segment, carry_shape, compile_seconds = _compiled(problem, config, mesh, self.segment_actions,
                                                                arrays, states, keys, execute, params_g)
        name = _batch_name(tasks)
        meta = dict(task=name, method=method.name, config_hash=self.common["config_hash"], batch_size=batch,
                    num_devices=mesh.devices.size, processes=jax.process_count())
        path = inflight_path(self.out_dir, name, method.name)
        carry, stale = None, False  # stale: lanes changed since the carry was last refilled
        restored = _load_inflight(path, meta, carry_shape, mesh)
        adopted = []  # the checkpoints of other batches or cells whose trials this batch took over
        if restored is None and jax.process_count() == 1:
            restored, adopted = self._others_in_flight(tasks, method, remaining, queue[0], carry_shape, init,
                                                       host_inputs, own=path)
        if bool(np.all(_gather(np.asarray([restored is not None])))):
            carry, saved = restored
            # A checkpoint of one task holds seeds; of several, their tasks too (`lane_tasks`).
            saved_tasks = saved.get("lane_tasks") or [tasks[0].name] * batch
            # Trials written (or outside this run's seeds) since the save: their lanes go idle.
            lanes = [(n, s) if s in remaining.get(n, ()) else None for n, s in zip(saved_tasks, saved["lanes"])]
            held = [(n, s) if n in by_name and s in by_name[n][1].specs else queue[0]
                    for n, s in zip(saved_tasks, saved["array_seeds"])]
            clock = np.asarray(saved["clock"], float)
            arrays, states, keys, execute = host_inputs(held)
            stale = True
        else:
            clock = np.zeros((batch, 2))  # per lane: wall seconds lived, sum of per-action seconds x actions
        queue = [item for item in queue if item not in lanes]
        label = f"{name} | {method.name}"
        step = None if carry is None else _gather(carry.step)
        if step is not None and jax.process_index() == 0:  # said, so that a run that starts afresh shows
            going = [int(step[i]) for i in range(batch) if lanes[i] is not None]
            print(f"{label}: {len(going)} trials in flight go on" + (
                f" after {min(going)}-{max(going)} actions" if going else ""), file=sys.stderr, flush=True)
        while True:
            take = np.full(batch, carry is None)
            for i in range(batch):
                if lanes[i] is None and queue:
                    lanes[i] = held[i] = queue.pop(0)
                    take[i], clock[i] = True, 0.0
            if all(item is None for item in lanes):
                for done_path in [path, *adopted]:
                    if os.path.exists(done_path):
                        os.remove(done_path)
                return None
            if take.any() or stale:
                arrays, states, keys, execute = host_inputs(held)
                fresh = init(arrays, states, keys) if take.any() else carry
                idle = np.asarray([item is None for item in lanes])
                carry = _refill(mesh)(fresh, fresh if carry is None else carry, _global(take, mesh, spec),
                                      _global(idle, mesh, spec))
                step, stale = np.where(take, 0, 0 if step is None else step), False
            t0 = time.perf_counter()
            carry = jax.block_until_ready(segment(arrays, execute, carry, params_g))
            seconds = time.perf_counter() - t0
            before, step, ended = step, _gather(carry.step), _gather(carry.done)
            active = np.asarray([item is not None for item in lanes])
            actions = np.where(active, step - before, 0)
            clock[active, 0] += seconds
            clock[:, 1] += seconds / max(1, int(actions.max())) * actions
            finished = {i: lanes[i] for i in range(batch) if lanes[i] is not None and ended[i]}
            index, host = _local_lanes(carry)  # one copy to the host for the lines and the checkpoint
            lines = self._write(by_name, method, index, host, finished, clock, compile_seconds)
            for line in lines:
                finished_here[line["task"]] += 1
            # Cumulative, after every segment: a killed run loses at most one segment's record. One line per
            # cell; the cells of one batch share its wall time (`results.total_wall_time` counts it once).
            shared = dict(batch_tasks=[t.name for t in tasks]) if len(tasks) > 1 else {}
            wall = time.perf_counter() - started
            append_lines(self.cells_path, [dict(
                task=t.name, method=method.name, config_hash=self.common["config_hash"], run=self.run_id,
                process=jax.process_index(), wall_seconds=wall,
                trials_finished=finished_here[t.name], batch_size=batch, engine=self.common["engine"],
                device=self.common["device"], num_devices=mesh.devices.size, **shared,
                time=time.strftime("%Y-%m-%dT%H:%M:%S%z")) for t in tasks])
            for i in finished:
                lanes[i] = None
            if self.bar is not None and finished:
                self.bar.update(label, len(finished), len(lines), sum(r["success"] for r in lines))
            if not queue and all(item is None for item in lanes):
                continue  # the batch is done: the loop's top removes the in-flight file, nothing to save
            _save_inflight(path, dict(meta, **_lane_fields(lanes, held, clock, several=len(tasks) > 1)), index, host)
            for cell_path in adopted:  # their trials are in this batch's checkpoint now
                os.remove(cell_path)
            adopted = []
            # Predictive: a segment that would end past the budget does not start (a segment of
            # Algorithm 1 on 2 CPU cores is half an hour; stopping after it overran the budget by that).
            stopped = self.stop_reason(next_seconds=seconds)
            if stopped:
                return stopped

    def _others_in_flight(self, tasks, method, remaining, spare, carry_shape, init, host_inputs, own):
        """``((carry, saved meta), paths)``: the trials in flight of ``tasks`` that other checkpoints than
        ``own`` hold, moved into this batch's lanes, the rest of its lanes free; ``(None, [])`` if none.
        They are the cells' own checkpoints (runs without ``mix_tasks``) and those of earlier batches of
        several tasks (`batches_in_flight`): a batch is named by the tasks it still runs (`_batch_name`), so
        once one of its cells is done the same command's batch has another name. A batch's checkpoint that
        also holds trials of other tasks is left for a run of those. The batch's first checkpoint replaces
        the files at ``paths``. Trials beyond the batch's lanes start again. ``spare``: the (task, seed)
        whose scene the free lanes hold until they take a trial. One process."""
        batch, mesh = self.batch_size, self.mesh
        names = {t.name for t in tasks}
        found = [(inflight_path(self.out_dir, t.name, method.name), t.name, None) for t in tasks]  # the cells'
        for path, saved in batches_in_flight(self.out_dir, method.name):
            running = {n for n, s in zip(saved["lane_tasks"], saved.get("lanes", ())) if s is not None}
            if running - names and running & names:
                print(f"{path}: left as it is: the batch of {saved['task']} also has trials of "
                      f"{', '.join(sorted(running - names))} in flight", file=sys.stderr)
            elif running:
                found.append((path, saved["task"], saved["lane_tasks"]))
        lanes, rows, paths = [None] * batch, {}, []
        clock = np.zeros((batch, 2))
        for path, task, lane_tasks in found:
            if path == own:
                continue
            read = read_lanes(path, dict(task=task, method=method.name, config_hash=self.common["config_hash"],
                                         num_devices=mesh.devices.size, processes=1), carry_shape)
            if read is None:
                continue
            saved, index, data = read
            position = {int(lane): j for j, lane in enumerate(index)}
            for lane, seed in enumerate(saved["lanes"]):
                item = (task if lane_tasks is None else lane_tasks[lane], seed)
                free = next((i for i in range(batch) if lanes[i] is None), None)
                if seed is None or seed not in remaining.get(item[0], ()) or item in lanes or free is None:
                    continue
                lanes[free], clock[free] = item, saved["clock"][lane]
                rows[free] = [x[position[lane]] for x in data]
            paths.append(path)
            whose = "its trials in flight" if lane_tasks is None else f"the trials in flight of the batch of {task}"
            print(f"{path}: {whose} continue in the batch of {_batch_name(tasks)}", file=sys.stderr)
        if not rows:
            return None, []
        held = [item or spare for item in lanes]
        index, fresh = _local_lanes(init(*host_inputs(held)[:3]))
        leaves, treedef = jax.tree.flatten(fresh)
        position = {int(lane): j for j, lane in enumerate(index)}
        for lane, row in rows.items():
            for leaf, x in zip(leaves, row):
                leaf[position[lane]] = x
        sharding = NamedSharding(mesh, PartitionSpec(TRIAL_AXIS))
        carry = jax.tree.unflatten(treedef, [_from_local(index, x, batch, sharding) for x in leaves])
        return (carry, _lane_fields(lanes, held, clock, several=True)), paths

    def _write(self, by_name, method, index, host: episode_lib.EpisodeState, finished: dict[int, tuple[str, int]],
               clock, compile_seconds) -> list[dict]:
        """Append the finished lanes this process holds (``host`` at lanes ``index``; ``finished``: lane ->
        (task, seed)), one fsynced JSON line each; returns them."""
        lines = []
        shared = dict(batch_tasks=list(by_name)) if len(by_name) > 1 else {}
        for j, lane in enumerate(index):
            if lane not in finished:
                continue
            task, seed = by_name[finished[lane][0]][0], finished[lane][1]
            steps = int(host.step[j])
            failure = episode_lib.FailureReason(int(host.failure[j]))
            plans = failure.searches(steps)
            rewards, iterations = host.rewards[j], host.iterations[j]
            lines.append(dict(
                task=task.name, method=method.name, seed=seed, success=bool(host.success[j]),
                failure_reason=failure.label, steps=steps,
                planning_seconds_per_action=clock[lane, 1] / steps if steps else clock[lane, 0],
                trial_seconds=clock[lane, 0],
                batch_size=self.batch_size, segment_actions=self.segment_actions, compile_seconds=compile_seconds,
                initial_reward=float(rewards[0]), final_reward=float(rewards[steps]),
                mean_iterations=float(np.mean(iterations[:steps])) if steps else 0.0,
                rewards=[float(x) for x in rewards[:steps + 1]],
                improvements=[float(x) for x in host.improvements[j][:plans]],
                # What a replay needs (studies/_tools/replay.py): the executed actions, and the end
                # state to draw and to check the replay against (to the micrometre).
                actions=[int(a) for a in host.actions[j][:steps]],
                final_object_poses=np.round(host.object_poses[j][steps], 6).tolist(),
                final_pusher_pose=np.round(host.pusher_poses[j][steps], 6).tolist(), **shared,
                **self.common, time=time.strftime("%Y-%m-%dT%H:%M:%S%z")))
        append_lines(self.results_path, lines)
        self.written.extend(lines)
        return lines
