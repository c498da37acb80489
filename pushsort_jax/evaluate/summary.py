"""Summaries of a run directory: the table per cell, summary.md, summary.csv and summary.png."""

from __future__ import annotations

import os
import sys
import textwrap

import numpy as np

from pushsort_jax import files
from pushsort_jax.evaluate.adopt import adopted_sources
from pushsort_jax.evaluate.results import (_cell_stats, _meta_of, _results_of, cell_wall_time, load_cell_runs,
                                          total_wall_time)
from pushsort_jax.evaluate.trap import PAPER_NU, cut_afterwards, departures, trap_on_stats, trap_study
from pushsort_jax.experiment import Experiment


WIDE_METHODS = 8
"""Up to this many methods, summary.md has the paper's layout (a column per method); more, a row per cell."""

SUMMARY_COLUMNS = ("task", "method", "trials", "success_rate", "steps_mean", "steps_sem",
                   "paper_success_rate", "paper_steps_mean", "wall_seconds", "wall_trials",
                   "planning_seconds_per_action", "departures", "trap_on_success_rate", "trap_on_steps_mean",
                   "trap_on_steps_sem")
"""``departures``: how the cell's method was not run as the paper ran it (`trap.departures`,
joined by "; "; empty: as the paper ran it); ``trap_on_*``: a trap-off cell's trials with
IsTrapped's test on at the paper's nu 0.05, applied afterwards (`trap.trap_on_stats`)."""


def summarize(exp: Experiment, out_dir: str, rows: list[dict] | None = None) -> list[dict]:
    """Per cell: trials, success rate, mean +- s.e.m. of steps over successes, paper numbers,
    and the wall seconds of the recorded runs with the trials they finished (`cell_wall_time`;
    None where no run recorded one, e.g. results older than the record); ``departures``, how the
    cell was not run as the paper ran it (`trap.departures`), and for a trap-off cell
    ``trap_on_success_rate`` / ``trap_on_steps_mean`` / ``trap_on_steps_sem``, its trials with
    the test on at the paper's nu (`trap.trap_on_stats`; None where not applicable).

    ``rows``: the lines to summarize (default: ``out_dir``'s, of its config hash)."""
    meta, rows = _results_of(out_dir)[:2] if rows is None else (_meta_of(out_dir), rows)
    runs = load_cell_runs(out_dir, meta.get("config_hash"))
    table = []
    for task, method in exp.cells():
        cell = [r for r in rows if r["task"] == task.name and r["method"] == method.name]
        paper = exp.paper.get((task.name, method.name))
        trap_on = trap_on_stats(cell, PAPER_NU) if cut_afterwards(method) else None
        table.append(dict(
            task=task.name, method=method.name, **_cell_stats(cell),
            paper_success_rate=paper.success_rate if paper else None,
            paper_steps_mean=paper.steps_mean if paper else None,
            paper_steps_sem=paper.steps_sem if paper else None,
            planning_seconds_per_action=float(np.mean([r["planning_seconds_per_action"] for r in cell])) if cell else None,
            devices=sorted({_device_label(r) for r in cell}),
            **dict(zip(("wall_seconds", "wall_trials"), cell_wall_time(runs, task.name, method.name) or (None, None))),
            departures=list(departures(method)),
            **{f"trap_on_{k}": trap_on[k] if trap_on else None for k in ("success_rate", "steps_mean", "steps_sem")},
        ))
    return table


def paper_marks(table: list[dict]) -> tuple[dict[tuple[str, str], str], list[str]]:
    """``({(task, method): mark}, footnotes)`` for the cells of ``table`` (`summarize`'s rows)
    that ran trials but not as the paper ran them (``departures``): one letter per distinct set
    of departures, and, for a trap-off cell, its success and steps with the test on at the
    paper's nu. summary.md, summary.png and notebooks/04_results.ipynb show these."""
    letters: dict[tuple[str, ...], str] = {}
    marks = {}
    for r in table:
        if not r["trials"] or not r.get("departures"):
            continue
        letter = letters.setdefault(tuple(r["departures"]), chr(ord("a") + len(letters)))
        mark = f"[{letter}"
        if r.get("trap_on_success_rate") is not None:
            mark += (f"; with nu {PAPER_NU:g}: **{_pct(r['trap_on_success_rate'])}** "
                     f"{_steps(r['trap_on_steps_mean'], r['trap_on_steps_sem'])}")
        marks[(r["task"], r["method"])] = mark + "]"
    notes = [f"[{letter}] Not run as the paper ran it: {'; '.join(d)}." for d, letter in letters.items()]
    if any(r.get("trap_on_success_rate") is not None for r in table if (r["task"], r["method"]) in marks):
        notes.append(f"\"with nu {PAPER_NU:g}\": the same trials with IsTrapped's test applied afterwards at the "
                     "paper's nu (`evaluate.with_trap_test`; exact: a trial is the same until the test fires).")
    return marks, notes


def failed_trials(rows: list[dict], task: str, method: str, most: int = 10, last: int = 10) -> list[str]:
    """One line for each of the first ``most`` failed trials of a cell (by seed): its failure reason and
    step, g(x) at its end against the range the cell's sorted trials ended in, and the improvement
    (g_hat - g(x)) / |g(x)| of its last ``last`` searches, the quantity IsTrapped compares with nu
    (Sec. V-B); then how many more there are. Empty if the cell has no failed trial."""
    cell = [r for r in rows if r["task"] == task and r["method"] == method]
    failed = sorted((r for r in cell if not r["success"]), key=lambda r: r["seed"])
    if not failed:
        return []
    ends = [r["final_reward"] for r in cell if r["success"]]
    sorted_range = f"; the sorted trials ended at {min(ends):.2f} to {max(ends):.2f}" if ends else ""
    out = [f"- {task} | {method} (g(x) at the end{sorted_range}; the last {last} searches' improvement):"]
    for r in failed[:most]:
        tail = ", ".join(f"{x:.3f}" for x in r.get("improvements", [])[-last:]) or "none recorded"
        out.append(f"  - seed {r['seed']}: {r['failure_reason']} at step {r['steps']}, g(x) {r['final_reward']:.2f}; {tail}")
    if len(failed) > most:
        out.append(f"  - and {len(failed) - most} more")
    return out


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

    summary.md says how many duplicate trial lines it ignored, if any (`results._dedupe`), and
    how many lines of other config hashes it left out; it marks the cells not run as the paper
    ran them (`paper_marks`), as summary.png does.

    Returns the paths written; without matplotlib there is no png (said on stderr)."""
    import csv

    meta, rows, duplicates, other = _results_of(out_dir)
    table = summarize(exp, out_dir, rows) if table is None else table
    runs = load_cell_runs(out_dir, meta.get("config_hash"))
    paths = {k: os.path.join(out_dir, f"summary.{k}") for k in ("md", "csv", "png")}
    with files.atomic_open(paths["csv"], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(SUMMARY_COLUMNS)
        for r in table:
            w.writerow(["; ".join(r[c]) if c == "departures" else "" if r[c] is None else r[c] for c in SUMMARY_COLUMNS])

    devices = sorted({_device_label(r) for r in rows})
    lines = [f"# {exp.name}: {exp.description}", "",
             f"Config hash {meta.get('config_hash', '?')}, engine {meta.get('engine', '?')}, devices: "
             f"{', '.join(devices) or 'none yet (no trial has ended)'}.",
             "Each cell: our success rate, then mean ± standard error of steps over the successful trials, "
             "with the paper's number in brackets, and the trial count. Cells with fewer than 100 trials say so.", ""]
    if duplicates:  # written before runs locked their folder: two runs at once appended the same trials
        lines += [f"{duplicates} duplicate result line{'s' if duplicates > 1 else ''} found and ignored "
                  "(trials written more than once, by two runs on this folder at once); the first line of "
                  "each trial counts.", ""]
    if other:  # e.g. lines appended by a run of an earlier config to this folder
        lines += [f"{other} result line{'s' if other > 1 else ''} of other config hashes than "
                  f"{meta.get('config_hash')} found and left out.", ""]
    adopted = adopted_sources(rows)
    if adopted:  # `evaluate.adopt`: the same cell, run by another folder's config
        own = sorted({r["batch_size"] for r in rows if not r.get("adopted_from") and r.get("batch_size")})
        shape = own or [exp.batch_size]
        lines += ["Trials adopted from other folders (`pushsort eval --adopt`: the same task, method, physics and "
                  "engine, run under another config). A seed is the same trial only at the same batch shape; "
                  f"this folder's own trials ran at batch {', '.join(map(str, shape))}{'' if own else ' (the config)'}:",
                  *[f"- {task} | {method}: " + "; ".join(f"{n} trials of {out} ({config}: {src}), "
                                                       + _batch_note(batch, shape)
                                                       for (out, config, src, batch), n in sources.items())
                    for (task, method), sources in adopted.items()], ""]
    methods = [m.name for m in exp.methods]
    by = {(r["task"], r["method"]): r for r in table}
    marks, notes = paper_marks(table)
    if len(methods) > WIDE_METHODS:
        lines += _long_table(exp, by, marks)
    else:
        lines += _wide_table(exp, by, marks)
    if notes:
        lines += ["", *notes]
    failures = [f"- {r['task']} | {r['method']}: " + ", ".join(f"{k} {v}" for k, v in r["failures"].items())
                for r in table if r["failures"]]
    if failures:
        lines += ["", "Failure reasons (count):", *failures]
        lines += ["", "Failed trials, by seed (at most 10 a cell):",
                  *[line for r in table if r["failures"] for line in failed_trials(rows, r["task"], r["method"])]]
    timing = [f"- {r['task']} | {r['method']}: {r['planning_seconds_per_action']:.2f} s per action of a batch "
              f"({'; '.join(r['devices'])})" for r in table if r["planning_seconds_per_action"] is not None]
    if timing:
        lines += ["", "Planning time (the lanes plan and execute each action in lock step):", *timing]
    walls = [r for r in table if r["wall_seconds"] is not None]
    if walls:
        cells = {(r["task"], r["method"]) for r in walls}
        seconds, finished = total_wall_time(runs, cells)
        shared = any(r.get("batch_tasks") for r in runs if (r["task"], r["method"]) in cells)
        lines += ["", "Wall time per cell, summed over the runs that recorded it (compilation included):",
                  *[f"- {r['task']} | {r['method']}: {r['wall_seconds'] / 60:.1f} min for {r['wall_trials']} trials"
                    for r in walls],
                  f"- all of them: {seconds / 60:.1f} min for {finished} trials, "
                  f"{3600 * finished / seconds:.0f} trials per hour"
                  + (" (a batch that several cells' trials shared counted once)" if shared else "")]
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


def _batch_note(batch: int | None, shape: list[int]) -> str:
    """How adopted trials' batch size compares with this folder's (``shape``)."""
    if batch is None:
        return "batch size not recorded (lines older than the record): the same trials here or not is unknown"
    if batch in shape:
        return f"batch {batch}"
    return f"batch {batch}, ANOTHER batch shape: its seeds are not the trials this folder would run"


def _wide_table(exp: Experiment, by: dict, marks: dict) -> list[str]:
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
            if (task.name, m) in marks:
                ours += " " + marks[(task.name, m)]
            paper = (f" (paper **{_pct(r['paper_success_rate'])}** {_steps(r['paper_steps_mean'], r['paper_steps_sem'])})"
                     if r["paper_success_rate"] is not None else "")
            count = f", {'only ' if r['trials'] < 100 else ''}{r['trials']} trials"
            cells.append(ours + paper + count)
        lines.append(f"| {task.name} | " + " | ".join(cells) + " |")
    return lines


def _long_table(exp: Experiment, by: dict, marks: dict) -> list[str]:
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
            mark = " " + marks[(task.name, m.name)] if (task.name, m.name) in marks else ""
            lines.append(f"| {task.name} | {m.name} | **{_pct(r['success_rate'])}**{mark} | "
                         f"{_steps(r['steps_mean'], r['steps_sem'])} | {seconds:.2f} | {r['trials']} |")
    return lines


def plot_summary(exp: Experiment, table: list[dict], path: str, columns: int = 3) -> None:
    """One small panel per task, like the paper's Figs. 5-7: success rate above, steps of the
    successful trials below, one bar per method with its trial count, the paper's numbers as
    black marks. A cell not run as the paper ran it (`paper_marks`) has a hatched bar and its
    letter; a trap-off one also a white diamond at its success and steps with the test on at
    the paper's nu. ``columns`` tasks per row; about 1600 px wide at 3."""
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
    marks, _ = paper_marks(table)
    steps_max = max([r[k] or 0 for r in table for k in ("steps_mean", "paper_steps_mean")] + [1.0])
    for cell, task in zip(cells, tasks):
        top, bottom = cell.subplots(2, 1, sharex=True, gridspec_kw=dict(hspace=0.08))
        cell.subplots_adjust(left=0.14, right=0.98, top=0.9, bottom=0.24)
        rs = [by[(task, m)] for m in methods]
        ran = [bool(r["trials"]) for r in rs]
        rate = [100 * (r["success_rate"] or 0) for r in rs]
        steps = [r["steps_mean"] or 0 for r in rs]
        sem = [r["steps_sem"] or 0 for r in rs]
        hatch = ["//" if (task, m) in marks else None for m in methods]
        for bars in (top.bar(x, rate, 0.7, color=colors), bottom.bar(x, steps, 0.7, yerr=sem, color=colors, capsize=2)):
            for bar, h in zip(bars, hatch):
                bar.set_hatch(h)
        for ax, key, scale in ((top, "trap_on_success_rate", 100), (bottom, "trap_on_steps_mean", 1)):
            pts = [(j, r[key] * scale) for j, r in enumerate(rs) if (task, methods[j]) in marks and r.get(key) is not None]
            if pts:
                ax.scatter(*zip(*pts), marker="D", s=30, color="white", edgecolors="black", zorder=4)
        for ax, key, scale in ((top, "paper_success_rate", 100), (bottom, "paper_steps_mean", 1)):
            pts = [(j, r[key] * scale) for j, r in enumerate(rs) if r[key] is not None]
            if pts:
                ax.scatter(*zip(*pts), marker="_", s=300, linewidths=2, color="black", zorder=3)
        for j, r in enumerate(rs):
            # The trial count on every bar: a cell of 4 trials must not read like one of 100.
            label = f"n={r['trials']}" if ran[j] else "not run"
            if (task, methods[j]) in marks:
                label += " " + marks[(task, methods[j])].split(";")[0].rstrip("]") + "]"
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
    if marks:
        title += (f"; hatched [letter]: not run as the paper ran it (summary.md's notes), white diamond: those trials "
                  f"with IsTrapped's test at nu {PAPER_NU:g} applied afterwards")
    head.suptitle("\n".join(textwrap.wrap(title, 55 * columns)), fontsize=10 if columns == 1 else 11, y=0.5, va="center")
    files.save_figure(path, fig, dpi=110)


COMBINED_COLUMNS = SUMMARY_COLUMNS + ("source", "engine")
"""combined.csv: `SUMMARY_COLUMNS`, then the results folder a cell's row comes from and its engine."""


def combined_table(exp: Experiment, folders: list[str]) -> tuple[list[dict], list[dict]]:
    """One table of ``exp``'s cells from several results folders, each of one engine (a folder holds
    one config hash, and the hash covers the engine): ``(rows, sources)``.

    A cell's row (`summarize`'s, plus ``source``: the folder's index in ``folders``, and ``also``:
    ``[(index, trials, success_rate)]`` of the other folders that ran it) is the one of the folder
    with the most trials of it; a cell no folder ran has ``trials`` 0 and ``source`` None.
    ``sources``: per folder its path, engine, config hash and devices. Raises ValueError naming a
    folder that holds no results of ``exp`` (another config, or lines of an older hash)."""
    sources, candidates = [], {}
    for k, folder in enumerate(folders):
        meta, rows = _results_of(folder)[:2]
        engine = meta.get("engine")
        if meta.get("name") != exp.name or engine is None or meta.get("config_hash") != exp.digest(engine):
            raise ValueError(f"folder {folder}: holds results of config {meta.get('name')!r} (hash "
                             f"{meta.get('config_hash')}, engine {engine}), not of {exp.name!r} as it is today"
                             + (f" (hash {exp.digest(engine)} on that engine)" if engine else ""))
        sources.append(dict(folder=folder, engine=engine, config_hash=meta["config_hash"],
                            devices=sorted({_device_label(r) for r in rows})))
        for r in summarize(exp, folder, rows):
            if r["trials"]:
                candidates.setdefault((r["task"], r["method"]), []).append((k, r))
    empty = {(r["task"], r["method"]): r for r in summarize(exp, folders[0], [])}
    table = []
    for task, method in exp.cells():
        found = candidates.get((task.name, method.name), [])
        if not found:
            table.append(dict(empty[(task.name, method.name)], source=None, also=[]))
            continue
        k, row = max(found, key=lambda item: (item[1]["trials"], -item[0]))  # most trials; the first folder on a tie
        table.append(dict(row, source=k, also=[(j, r["trials"], r["success_rate"]) for j, r in found if j != k]))
    return table, sources


def write_combined(exp: Experiment, folders: list[str], path: str) -> dict[str, str]:
    """``path`` (markdown: the paper's layout, each cell tagged with the folder it comes from, a key
    to the folders) and the csv beside it (`COMBINED_COLUMNS`): a table whose columns ran on several
    engines, e.g. Table I's Ours on a GPU and its Greedy-one-step on the CPU. Returns the paths."""
    import csv

    table, sources = combined_table(exp, folders)
    stem = path[:-3] if path.endswith(".md") else path
    paths = dict(md=stem + ".md", csv=stem + ".csv")
    os.makedirs(os.path.dirname(os.path.abspath(paths["md"])), exist_ok=True)
    with files.atomic_open(paths["csv"], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COMBINED_COLUMNS)
        for r in table:
            src = sources[r["source"]] if r["source"] is not None else None
            values = dict(r, source=src["folder"] if src else None, engine=src["engine"] if src else None)
            w.writerow(["; ".join(values[c]) if c == "departures" else "" if values[c] is None else values[c]
                        for c in COMBINED_COLUMNS])
    by = {(r["task"], r["method"]): r for r in table}
    marks, notes = paper_marks(table)
    for r in table:  # the folder's number after each cell run
        if r["source"] is not None:
            key = (r["task"], r["method"])
            marks[key] = (marks[key] + " " if key in marks else "") + f"({r['source'] + 1})"
    lines = [f"# {exp.name}: {exp.description}", "",
             "One table from several results folders (`pushsort eval --combine`); each cell names, in brackets "
             "after it, the folder its trials come from. Each cell: our success rate, then mean ± standard error "
             "of steps over the successful trials, with the paper's number, and the trial count.", "",
             *(_long_table(exp, by, marks) if len(exp.methods) > WIDE_METHODS else _wide_table(exp, by, marks)),
             "", "Folders:",
             *[f"({k + 1}) `{s['folder']}`: engine {s['engine']}, config hash {s['config_hash']}, devices: "
               f"{', '.join(s['devices']) or 'none'}" for k, s in enumerate(sources)]]
    also = [f"- {r['task']} | {r['method']}: also " + "; ".join(f"{n} trials ({_pct(s)} sorted) in ({j + 1})"
                                                                  for j, n, s in r["also"])
            for r in table if r["also"]]
    if also:
        lines += ["", "Cells that more than one folder ran (the table shows the one with the most trials):", *also]
    if notes:
        lines += ["", *notes]
    with files.atomic_open(paths["md"]) as f:
        f.write("\n".join(lines) + "\n")
    return paths
