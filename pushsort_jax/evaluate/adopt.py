"""Adopting trials: a cell that another results folder already ran is the same cell here.

The config hash covers a whole experiment (`Experiment.digest`), so a sweep that gains a method
gets a new hash and starts empty, although its other cells are the very cells another folder
holds. What makes a trial's result is narrower: its cell's `cell_key`, the task and the method
without their names, the physics the task runs in, the engine and the policy file's bytes (the
same things the config hash covers, one cell at a time), and the seed. `adopt` copies the trial lines of every
cell of other folders whose key equals a cell of this experiment into this folder, renamed to
this experiment's task and method and config hash, each marked with where it came from
(``adopted_from``), so the summary, the trap study and `studies/_tools/paired.py` read one
folder for the whole sweep.

A cell's wall-time record comes along (`_adopt_cell_runs`), and its trials in flight: its in-flight
checkpoint (`inflight`, of a run of one process and of that cell alone) is copied under this folder's
name for the cell, with this experiment's names and hash, so the same command here continues them
where the source stopped (`_adopt_inflight`).

A source folder is matched by the config it recorded (``OUT/experiment.json``), not by today's
config file of that name (which may have gained methods since): the recorded config must give
the recorded hash with today's code and policy files, or the folder is refused.
"""

from __future__ import annotations

import json
import os
import types

from pushsort_jax.errors import InputError
from pushsort_jax.evaluate.lanes import select
from pushsort_jax.evaluate.lock import OutDirLock
from pushsort_jax.evaluate.results import _results_of, append_lines, load_cell_runs, prepare_out_dir
from pushsort_jax.experiment import Experiment, _policy_file_hashes, recorded_digest, short_hash, to_jsonable


def cell_key(task: dict, method: dict, physics: dict, engine: str, weights: str | None) -> str:
    """sha256 (16 hex digits) of what makes a cell's trials: ``task`` and ``method`` as
    `to_jsonable` writes them (names and the task's own physics left out), the ``physics`` the
    task runs in, the resolved ``engine`` and the sha256 of the method's policy file (None: none).

    Not the batch size: a seed run at another batch shape is adopted, though it is the same
    trial only at the same shape; each line records its ``batch_size`` and the summary names
    adopted trials of another shape (`adopted_sources`)."""
    task = {k: v for k, v in task.items() if k not in ("name", "physics")}
    method = {k: v for k, v in method.items() if k != "name"}
    return short_hash(dict(task=task, method=method, physics=physics, engine=engine, policy_weights=weights))


def _keys(tasks: list[dict], methods: list[dict], physics: dict, engine: str) -> dict[str, tuple[str, str]]:
    """``{cell_key: (task name, method name)}`` of every cell of the recorded ``tasks`` x ``methods``."""
    weights = _weights(methods)
    keys = {}
    for t in tasks:
        for m in methods:
            keys[cell_key(t, m, t.get("physics") or physics, engine, weights.get(m["name"]))] = (t["name"], m["name"])
    return keys


def _weights(methods: list[dict]) -> dict[str, str]:
    """The policy file hashes of recorded methods (`experiment._policy_file_hashes`)."""
    return _policy_file_hashes([types.SimpleNamespace(name=m["name"], policy=m.get("policy")) for m in methods])


def experiment_cells(exp: Experiment, engine: str) -> dict[str, tuple[str, str]]:
    """``{cell_key: (task name, method name)}`` of ``exp``'s cells on ``engine`` (resolved)."""
    return _keys([to_jsonable(t) for t in exp.tasks], [to_jsonable(m) for m in exp.methods],
                 to_jsonable(exp.physics), engine)


def folder_cells(source: str) -> tuple[dict, dict[str, tuple[str, str]]]:
    """``(recorded meta, {cell_key: (task, method)})`` of results folder ``source``.

    Raises ValueError naming the folder if it has no recorded config, or if today's code does
    not give the recorded config the recorded hash (the trials may no longer be its trials)."""
    path = os.path.join(source, "experiment.json")
    if not os.path.exists(path):
        raise ValueError(f"adopt: {source} holds no experiment.json (not a results folder of `pushsort eval`)")
    with open(path) as f:
        meta = json.load(f)
    config, engine = meta.get("config") or {}, meta.get("engine")
    if not {"tasks", "methods", "physics"} <= set(config) or not engine:
        raise ValueError(f"adopt: {path} records no tasks, methods, physics and engine")
    digest = recorded_digest(config["tasks"], config["methods"], config["physics"], engine, _weights(config["methods"]))
    if digest != meta.get("config_hash"):
        raise ValueError(f"adopt: {source}'s recorded config {meta.get('name')!r} no longer gives its hash "
                         f"{meta.get('config_hash')} with today's code or policy files; its trials cannot be adopted")
    return meta, _keys(config["tasks"], config["methods"], config["physics"], engine)


def adopt(exp: Experiment, out_dir: str, sources, *, trials: int | None = None, seed_offset: int = 0,
          engine: str | None = None, tasks=None, methods=None, lock: OutDirLock | None = None) -> list[dict]:
    """Copy into ``out_dir`` the trials of seeds ``seed_offset .. seed_offset + trials - 1`` that
    folders ``sources`` hold for cells equal to ``exp``'s (`cell_key`), where ``out_dir`` has
    none of that seed yet. ``tasks`` / ``methods`` restrict the cells (`evaluate.select`).

    Each adopted line is the source's, with this experiment's task and method names and config
    hash, and ``adopted_from``: the source folder, its config's name and hash, and the cell's
    names there. The first source that holds a trial gives it. Returns the lines written.

    Checks every value and folder before writing (`errors.InputError` naming it), then takes
    ``out_dir``'s lock (``lock``, left held, or its own, given back)."""
    from pushsort_jax import engines as engines_lib

    try:
        trials = exp.trials if trials is None else trials
        if not isinstance(trials, int) or trials < 1:
            raise ValueError(f"trials: must be a positive int, got {trials!r}")
        if not isinstance(seed_offset, int) or seed_offset < 0:
            raise ValueError(f"seed_offset: must be a non-negative int, got {seed_offset!r}")
        if isinstance(sources, str) or not sources:
            raise ValueError(f"adopt: give a list of results folders, got {sources!r}")
        engine_name = engines_lib.resolve_pair(engine or exp.engine)[0]
        subset = select(exp, tasks, methods)
        wanted = {k: cell for k, cell in experiment_cells(exp, engine_name).items()
                  if cell in {(t.name, m.name) for t, m in subset.cells()}}
        found = []
        for source in sources:
            if os.path.realpath(source) == os.path.realpath(out_dir):
                raise ValueError(f"adopt: {source} is the --out folder itself")
            meta, keys = folder_cells(source)
            found.append((source, meta, keys))
    except ValueError as err:
        raise InputError(str(err)) from None
    own_lock = lock is None
    lock = OutDirLock(out_dir) if own_lock else lock
    try:
        lock.acquire()
        digest = exp.digest(engine_name)
        try:
            have = {(r["task"], r["method"], r["seed"]) for r in prepare_out_dir(out_dir, exp, digest, engine_name)}
        except ValueError as err:
            raise InputError(str(err)) from None
        seeds = set(range(seed_offset, seed_offset + trials))
        lines = []
        for source, meta, keys in found:
            rows = _results_of(source)[1]
            for key, (task, method) in wanted.items():
                if key not in keys:
                    continue
                src_task, src_method = keys[key]
                for r in sorted((r for r in rows if (r["task"], r["method"]) == (src_task, src_method)),
                                key=lambda r: r["seed"]):
                    if r["seed"] not in seeds or (task, method, r["seed"]) in have:
                        continue
                    have.add((task, method, r["seed"]))
                    lines.append(dict(r, task=task, method=method, config_hash=digest, adopted_from=dict(
                        out=source, config=meta.get("name"), config_hash=meta.get("config_hash"),
                        task=src_task, method=src_method)))
        append_lines(os.path.join(out_dir, "results.jsonl"), lines)
        _adopt_cell_runs(found, wanted, out_dir, digest)
        for key, (task, method) in wanted.items():
            for source, meta, keys in found:
                if key in keys and _adopt_inflight(source, *keys[key], out_dir, task, method, digest):
                    break
        return lines
    finally:
        if own_lock:
            lock.release()


def _adopt_cell_runs(found, wanted: dict[str, tuple[str, str]], out_dir: str, digest: str) -> None:
    """Copy the wall-time record (`results.CELL_RUNS_GLOB`) of the adopted cells, renamed, under ``digest``,
    each line marked ``adopted_from``; a line already here (the same run, process, cell and time) is not copied
    twice. So the summary's wall time counts the time the adopted trials took where they ran."""
    have = {(r["run"], r["process"], r["task"], r["method"], r["wall_seconds"])
            for r in load_cell_runs(out_dir, digest)}
    lines = []
    for source, meta, keys in found:
        runs = load_cell_runs(source, meta.get("config_hash"))
        for key, (task, method) in wanted.items():
            if key not in keys:
                continue
            src_task, src_method = keys[key]
            names = {keys[k][0]: t for k, (t, m) in wanted.items() if k in keys and m == method}  # batch_tasks
            for r in runs:
                if (r["task"], r["method"]) != (src_task, src_method):
                    continue
                line = dict(r, task=task, method=method, config_hash=digest, adopted_from=dict(
                    out=source, config=meta.get("name"), config_hash=meta.get("config_hash")))
                if "batch_tasks" in r:
                    line["batch_tasks"] = [names.get(t, t) for t in r["batch_tasks"]]
                mark = (r["run"], r["process"], task, method, r["wall_seconds"])
                if mark not in have:
                    have.add(mark)
                    lines.append(line)
    append_lines(os.path.join(out_dir, "cells.jsonl"), lines)


def _adopt_inflight(source: str, src_task: str, src_method: str, out_dir: str, task: str, method: str,
                    digest: str) -> bool:
    """Copy the in-flight checkpoint of cell (``src_task``, ``src_method``) of ``source`` to cell (``task``,
    ``method``) of ``out_dir``, renamed and under ``digest``, if the source has one and ``out_dir`` none;
    whether it did. Lanes whose trials are on file here go idle when the run resumes (`lanes`)."""
    import numpy as np

    from pushsort_jax import files
    from pushsort_jax.evaluate.inflight import inflight_path

    src, dst = inflight_path(source, src_task, src_method), inflight_path(out_dir, task, method)
    if not os.path.exists(src) or os.path.exists(dst):
        return False
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    arrays["meta"] = np.asarray(json.dumps(dict(meta, task=task, method=method, config_hash=digest)))
    files.write_npz(dst, compress=True, **arrays)
    return True


def adopted_sources(rows: list[dict]) -> dict[tuple[str, str], dict[tuple[str, str, str, int | None], int]]:
    """``{(task, method): {(source folder, its config, its method, batch size): trials}}`` of the
    adopted lines. The batch size is the one the trials ran at (None: a line older than its record).
    `cell_key` leaves it out, so trials of another batch shape are adopted; but a seed is the
    same trial only at the same batch shape (the vmapped programs differ), which the summary says."""
    out: dict = {}
    for r in rows:
        a = r.get("adopted_from")
        if a:
            cell = out.setdefault((r["task"], r["method"]), {})
            src = (a["out"], a["config"], a["method"], r.get("batch_size"))
            cell[src] = cell.get(src, 0) + 1
    return out


