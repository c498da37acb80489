"""Results on disk: the trial lines (JSONL, torn last line cut off) and the run directory."""

from __future__ import annotations

import dataclasses
import glob
import json
import math
import os

import jax
import numpy as np

from pushsort_jax import files
from pushsort_jax.experiment import Experiment, to_jsonable


RESULTS_GLOB = "results*.jsonl"
CELL_RUNS_GLOB = "cells*.jsonl"
"""After every segment, one line per process and cell: the wall seconds its batch has taken in this
`evaluate.run` call so far (compilation included) and the trials of the cell it finished, cumulative;
so a summary gives each cell's wall time and a table's trials per hour across resumed runs. The cells
of one batch (``mix_tasks``) name each other in ``batch_tasks``: their wall time is one."""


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
    return _dedupe(_all_lines(out_dir, digest))[0]


def _all_lines(out_dir: str, digest: str | None = None) -> list[dict]:
    """`load_results` before deduplication: the files in sorted order, each in line order."""
    rows = []
    for path in sorted(glob.glob(os.path.join(out_dir, RESULTS_GLOB))):
        for row in _read_lines(path):
            if digest is not None and row.get("config_hash") != digest:
                raise ValueError(f"{path}: holds results of config hash {row.get('config_hash')}, not {digest}; "
                                 "use another --out directory")
            rows.append(row)
    return rows


def _dedupe(rows: list[dict]) -> tuple[list[dict], int]:
    """The first line of each (task, method, seed), and how many later ones were dropped.

    A trial is written once per folder (resumes skip what is on file, `evaluate.lock` keeps a
    second run out); duplicates come from two runs at once on a folder before runs locked it.
    """
    seen: dict[tuple, dict] = {}
    for row in rows:
        seen.setdefault((row["task"], row["method"], row["seed"]), row)
    return list(seen.values()), len(rows) - len(seen)


def append_lines(path: str, lines: list[dict]) -> None:
    """Append JSON lines, flushed and fsynced: a killed run keeps every line it wrote."""
    if lines:
        with open(path, "a") as f:
            f.write("".join(json.dumps(line) + "\n" for line in lines))
            f.flush()
            os.fsync(f.fileno())


def load_cell_runs(out_dir: str, digest: str | None) -> list[dict]:
    """The `CELL_RUNS_GLOB` lines of ``out_dir`` of config hash ``digest`` (torn last lines dropped)."""
    rows = []
    for path in sorted(glob.glob(os.path.join(out_dir, CELL_RUNS_GLOB))):
        rows += [r for r in _read_lines(path) if r.get("config_hash") == digest]
    return rows


def cell_wall_time(runs: list[dict], task: str, method: str) -> tuple[float, int] | None:
    """``(wall seconds, trials finished)`` of one cell over its recorded runs, None if none.

    Lines are cumulative per (run, process): the last one counts. Processes of one run work in
    lock step: a run's wall time is its slowest process's, its trials the sum over processes."""
    return total_wall_time(runs, [(task, method)])


def total_wall_time(runs: list[dict], cells) -> tuple[float, int] | None:
    """``(wall seconds, trials finished)`` of the ``cells`` ((task, method) pairs) together, None if no
    run recorded any. Lines are cumulative per (run, process, cell): the last one counts. A batch's wall
    time in a run is its slowest process's, counted once however many cells shared its lanes
    (`evaluate.run`'s ``mix_tasks``; their lines name them in ``batch_tasks``); trials add up."""
    cells = set(cells)
    last: dict[tuple, dict] = {}
    for r in runs:
        if (r["task"], r["method"]) in cells:
            last[(r["run"], r["process"], r["task"], r["method"])] = r
    if not last:
        return None
    wall: dict[tuple, float] = {}
    for (run, _, task, method), r in last.items():
        batch = (run, method, tuple(r.get("batch_tasks") or (task,)))
        wall[batch] = max(wall.get(batch, 0.0), r["wall_seconds"])
    return sum(wall.values()), sum(r["trials_finished"] for r in last.values())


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
    files.make_dir(out_dir)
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


def _meta_of(out_dir: str) -> dict:
    """``OUT/experiment.json``, {} if none."""
    meta_path = os.path.join(out_dir, "experiment.json")
    if not os.path.exists(meta_path):
        return {}
    with open(meta_path) as f:
        return json.load(f)


def _results_of(out_dir: str) -> tuple[dict, list[dict], int, int]:
    """``OUT/experiment.json`` ({} if none), the trial lines of its config hash (deduplicated,
    `_dedupe`), the number of duplicate lines left out and the number of lines of other config
    hashes left out."""
    meta = _meta_of(out_dir)
    rows = _all_lines(out_dir)
    other = 0
    if "config_hash" in meta:
        kept = [r for r in rows if r.get("config_hash") == meta["config_hash"]]
        rows, other = kept, len(rows) - len(kept)
    return (meta, *_dedupe(rows), other)


def _cell_stats(cell: list[dict]) -> dict:
    steps = np.array([r["steps"] for r in cell if r["success"]], float)
    return dict(trials=len(cell), success_rate=float(np.mean([r["success"] for r in cell])) if cell else None,
                steps_mean=float(steps.mean()) if steps.size else None,
                steps_sem=float(steps.std(ddof=1) / math.sqrt(steps.size)) if steps.size > 1 else None,
                failures={k: sum(1 for r in cell if not r["success"] and r["failure_reason"] == k)
                          for k in sorted({r["failure_reason"] for r in cell if not r["success"]})})
