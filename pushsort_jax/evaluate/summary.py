"""Summaries of a run directory: the table per cell, summary.md, summary.csv and summary.png."""

from __future__ import annotations

import os
import sys
import textwrap

import numpy as np

from pushsort_jax import files
from pushsort_jax.evaluate.adopt import adopted_sources
from pushsort_jax.evaluate.results import _cell_stats, _meta_of, _results_of, cell_wall_time, load_cell_runs
from pushsort_jax.evaluate.trap import trap_study
from pushsort_jax.experiment import Experiment


WIDE_METHODS = 8
"""Up to this many methods, summary.md has the paper's layout (a column per method); more, a row per cell."""

SUMMARY_COLUMNS = ("task", "method", "trials", "success_rate", "steps_mean", "steps_sem",
                   "paper_success_rate", "paper_steps_mean", "wall_seconds", "wall_trials",
                   "planning_seconds_per_action")


def summarize(exp: Experiment, out_dir: str, rows: list[dict] | None = None) -> list[dict]:
    """Per cell: trials, success rate, mean +- s.e.m. of steps over successes, paper numbers,
    and the wall seconds of the recorded runs with the trials they finished (`cell_wall_time`;
    None where no run recorded one, e.g. results older than the record).

    ``rows``: the lines to summarize (default: ``out_dir``'s, of its config hash)."""
    meta, rows = _results_of(out_dir)[:2] if rows is None else (_meta_of(out_dir), rows)
    runs = load_cell_runs(out_dir, meta.get("config_hash"))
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
            **dict(zip(("wall_seconds", "wall_trials"), cell_wall_time(runs, task.name, method.name) or (None, None))),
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
    """summary.md (the paper's layout, ours beside the paper's), summary.csv and summary.png.

    summary.md says how many duplicate trial lines it ignored, if any (`results._dedupe`).

    Returns the paths written; without matplotlib there is no png (said on stderr)."""
    import csv

    meta, rows, duplicates = _results_of(out_dir)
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
    if duplicates:  # written before runs locked their folder: two runs at once appended the same trials
        lines += [f"{duplicates} duplicate result line{'s' if duplicates > 1 else ''} found and ignored "
                  "(trials written more than once, by two runs on this folder at once); the first line of "
                  "each trial counts.", ""]
    adopted = adopted_sources(rows)
    if adopted:  # `evaluate.adopt`: the same cell, run by another folder's config
        lines += ["Trials adopted from other folders (`pushsort eval --adopt`: the same task, method, physics and "
                  "engine, run under another config):",
                  *[f"- {task} | {method}: " + "; ".join(f"{n} trials of {out} ({config}: {src})"
                                                       for (out, config, src), n in sources.items())
                    for (task, method), sources in adopted.items()], ""]
    methods = [m.name for m in exp.methods]
    by = {(r["task"], r["method"]): r for r in table}
    if len(methods) > WIDE_METHODS:
        lines += _long_table(exp, by)
    else:
        lines += _wide_table(exp, by)
    failures = [f"- {r['task']} | {r['method']}: " + ", ".join(f"{k} {v}" for k, v in r["failures"].items())
                for r in table if r["failures"]]
    if failures:
        lines += ["", "Failure reasons (count):", *failures]
    timing = [f"- {r['task']} | {r['method']}: {r['planning_seconds_per_action']:.2f} s per action of a batch "
              f"({'; '.join(r['devices'])})" for r in table if r["planning_seconds_per_action"] is not None]
    if timing:
        lines += ["", "Planning time (the lanes plan and execute each action in lock step):", *timing]
    walls = [r for r in table if r["wall_seconds"] is not None]
    if walls:
        seconds, finished = sum(r["wall_seconds"] for r in walls), sum(r["wall_trials"] for r in walls)
        lines += ["", "Wall time per cell, summed over the runs that recorded it (compilation included):",
                  *[f"- {r['task']} | {r['method']}: {r['wall_seconds'] / 60:.1f} min for {r['wall_trials']} trials"
                    for r in walls],
                  f"- all of them: {seconds / 60:.1f} min for {finished} trials, "
                  f"{3600 * finished / seconds:.0f} trials per hour"]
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


def _wide_table(exp: Experiment, by: dict) -> list[str]:
    """The paper's layout: a row per task, a column per method."""
    methods = [m.name for m in exp.methods]
    lines = ["| task | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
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
    return lines


def _long_table(exp: Experiment, by: dict) -> list[str]:
    """A row per cell, for sweeps of many methods (more than `WIDE_METHODS`): success, steps,
    planning seconds per action of a batch, trials."""
    lines = ["| task | method | success | steps | s per action of a batch | trials |", "|---|---|---|---|---|---|"]
    for task in exp.tasks:
        for m in exp.methods:
            r = by[(task.name, m.name)]
            if not r["trials"]:
                lines.append(f"| {task.name} | {m.name} | not run | | | 0 |")
                continue
            seconds = r["planning_seconds_per_action"]
            lines.append(f"| {task.name} | {m.name} | **{_pct(r['success_rate'])}** | "
                         f"{_steps(r['steps_mean'], r['steps_sem'])} | {seconds:.2f} | {r['trials']} |")
    return lines


def plot_summary(exp: Experiment, table: list[dict], path: str, columns: int = 3) -> None:
    """One small panel per task, like the paper's Figs. 5-7: success rate above, steps of the
    successful trials below, one bar per method with its trial count, the paper's numbers as
    black marks. ``columns`` tasks per row; about 1600 px wide at 3."""
    from pushsort_jax.show import figure

    methods = [m.name for m in exp.methods]
    tasks = [t.name for t in exp.tasks]
    by = {(r["task"], r["method"]): r for r in table}
    columns = max(1, min(columns, len(tasks)))
    rows = -(-len(tasks) // columns)
    panel_w, panel_h = 14.5 / 3, 4.0  # inches: 3 panels span about 1600 px at 110 dpi
    fig = figure(panel_w * columns, panel_h * rows + 0.5)
    head, body = fig.subfigures(2, 1, height_ratios=(0.4 if columns > 1 else 0.6, panel_h * rows))
    cells = body.subfigures(rows, columns, squeeze=False).ravel()
    colors = [f"C{j % 10}" for j in range(len(methods))]
    x = np.arange(len(methods))
    steps_max = max([r[k] or 0 for r in table for k in ("steps_mean", "paper_steps_mean")] + [1.0])
    for cell, task in zip(cells, tasks):
        top, bottom = cell.subplots(2, 1, sharex=True, gridspec_kw=dict(hspace=0.08))
        cell.subplots_adjust(left=0.14, right=0.98, top=0.9, bottom=0.24)
        rs = [by[(task, m)] for m in methods]
        ran = [bool(r["trials"]) for r in rs]
        rate = [100 * (r["success_rate"] or 0) for r in rs]
        steps = [r["steps_mean"] or 0 for r in rs]
        sem = [r["steps_sem"] or 0 for r in rs]
        top.bar(x, rate, 0.7, color=colors)
        bottom.bar(x, steps, 0.7, yerr=sem, color=colors, capsize=2)
        for ax, key, scale in ((top, "paper_success_rate", 100), (bottom, "paper_steps_mean", 1)):
            pts = [(j, r[key] * scale) for j, r in enumerate(rs) if r[key] is not None]
            if pts:
                ax.scatter(*zip(*pts), marker="_", s=300, linewidths=2, color="black", zorder=3)
        for j, r in enumerate(rs):
            # The trial count on every bar: a cell of 4 trials must not read like one of 100.
            label = f"n={r['trials']}" if ran[j] else "not run"
            top.text(j, 2, label, ha="center", va="bottom", fontsize=7, rotation=90,
                     color="white" if ran[j] and rate[j] > 25 else "0.45")
        top.set_ylim(0, 105)
        bottom.set_ylim(0, 1.15 * steps_max)
        top.set_ylabel("success (%)", fontsize=8)
        bottom.set_ylabel("steps", fontsize=8)
        top.set_title(task, fontsize=10)
        bottom.set_xticks(x, methods, rotation=35, ha="right", fontsize=7)
        for ax in (top, bottom):
            ax.tick_params(labelsize=7)
            ax.grid(axis="y", alpha=0.3)
    title = f"{exp.name}: ours (bars, n = trials) and the paper (black marks); steps over successful trials"
    head.suptitle("\n".join(textwrap.wrap(title, 55 * columns)), fontsize=10 if columns == 1 else 11, y=0.5, va="center")
    files.save_figure(path, fig, dpi=110)
