"""Cells of `pushsort eval` runs side by side on paired seeds: success, steps, and each
variant's difference from a baseline cell on the seeds both ran.

A cell is ``FOLDER|TASK|METHOD`` (a results folder of `pushsort eval`, a task and a method of its
config); ``--nu`` applies IsTrapped's improvement test afterwards to cells that ran with it off
(`evaluate.with_trap_test`, exact), so a trap-off baseline serves a trap-on variant. Success is
given with its binomial standard error, steps as mean +- standard error over the sorted trials;
against the baseline, on the common seeds: how many trials both / only the baseline / only the
variant sorted, and the mean paired step difference over the seeds both sorted. With ``--nu``,
each cell also gets IsTrapped's hazard per search (`trap_hazard`): the trials the test stopped
over the searches they made until it did, the rate an episode of n searches survives as
(1 - hazard)^n.

    python -m pushsort_jax.studies._tools.paired --nu 0.05 \\
        --base "results/eval_table1_cpu|20 objs, 2 classes|Ours" \\
        --cell "studies/physics_fidelity/eval_study_friction|20 x 2, hard ground friction|Ours" \\
        --json studies/physics_fidelity/study_friction_paired.json

A cell's lines must share one config hash (``config_hash``, `experiment.Experiment.digest`): lines of
another version of the config are other trials, not more of the same, so `load_cell` refuses a cell
that mixes them (`check_one_config`). Reads results only; any device.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from pushsort_jax.evaluate import results as results_lib
from pushsort_jax.episode import FailureReason
from pushsort_jax.evaluate.trap import with_trap_test


def load_cell(spec: str, nu: float | None, seeds=None) -> dict[int, dict]:
    """``{seed: trial line}`` of cell ``FOLDER|TASK|METHOD``, cut at ``nu`` where the run had the test off."""
    try:
        folder, task, method = spec.split("|")
    except ValueError:
        raise SystemExit(f"a cell is FOLDER|TASK|METHOD, got {spec!r}") from None
    rows = [r for r in results_lib.load_results(folder) if r["task"] == task and r["method"] == method]
    if not rows:
        raise SystemExit(f"no trial lines of task {task!r}, method {method!r} in {folder}")
    check_one_config(rows, spec)
    out = {}
    for r in rows:
        if seeds is not None and r["seed"] not in seeds:
            continue
        # A trap-on run's line never goes on past a search under its nu, so cutting it again at
        # that nu changes nothing: every cell can be cut alike.
        out[r["seed"]] = with_trap_test(r, nu) if nu is not None and "improvements" in r else r
    return out


def check_one_config(rows: list[dict], spec: str) -> None:
    """Refuse (SystemExit naming the hashes) the lines of one cell that carry different config hashes."""
    hashes = sorted({str(r.get("config_hash")) for r in rows})
    if len(hashes) > 1:
        counts = ", ".join(f"{h}: {sum(str(r.get('config_hash')) == h for r in rows)} lines" for h in hashes)
        raise SystemExit(f"cell {spec!r} mixes lines of {len(hashes)} config hashes ({counts}); "
                         "pair one config's lines (one folder each)")


def stats(cell: dict[int, dict]) -> dict:
    n = len(cell)
    ok = [r for r in cell.values() if r["success"]]
    p = len(ok) / n if n else float("nan")
    steps = np.asarray([r["steps"] for r in ok], float)
    return dict(trials=n, sorted=len(ok), success=p, success_sem=math.sqrt(p * (1 - p) / n) if n else None,
                steps_mean=float(steps.mean()) if len(steps) else None,
                steps_sem=float(steps.std(ddof=1) / math.sqrt(len(steps))) if len(steps) > 1 else None,
                failures={k: sum(r["failure_reason"] == k for r in cell.values() if not r["success"])
                          for k in sorted({r["failure_reason"] for r in cell.values() if not r["success"]})})


def trap_hazard(cell: dict[int, dict], nu: float | None) -> dict | None:
    """IsTrapped's hazard per search at ``nu``: trials it stopped over the searches they made up to
    and including that one (`episode.FailureReason.searches`). None without
    ``nu`` or where a line has no ``improvements``. Cells must already be cut at ``nu`` (`load_cell`)."""
    if nu is None or not cell or any("improvements" not in r for r in cell.values()):
        return None
    reasons = [FailureReason.from_label(r["failure_reason"]) for r in cell.values()]
    trapped = sum(reason == FailureReason.NO_IMPROVEMENT for reason in reasons)
    searches = sum(reason.searches(r["steps"]) for reason, r in zip(reasons, cell.values()))
    return dict(trapped=trapped, searches=searches, per_search=trapped / searches if searches else None)


def paired(base: dict[int, dict], cell: dict[int, dict]) -> dict:
    common = sorted(set(base) & set(cell))
    both = [s for s in common if base[s]["success"] and cell[s]["success"]]
    diff = np.asarray([cell[s]["steps"] - base[s]["steps"] for s in both], float)
    return dict(seeds=len(common), both=len(both),
                only_base=sum(base[s]["success"] and not cell[s]["success"] for s in common),
                only_cell=sum(cell[s]["success"] and not base[s]["success"] for s in common),
                neither=sum(not base[s]["success"] and not cell[s]["success"] for s in common),
                base_success_on_common=sum(base[s]["success"] for s in common) / max(1, len(common)),
                steps_diff_mean=float(diff.mean()) if len(diff) else None,
                steps_diff_sem=float(diff.std(ddof=1) / math.sqrt(len(diff))) if len(diff) > 1 else None)


def fmt(x, digits=1):
    return "-" if x is None else f"{x:.{digits}f}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--base", required=True, help="FOLDER|TASK|METHOD of the baseline cell")
    # "extend": `--cell A B` and `--cell A --cell B` both keep every cell (a plain nargs="+" kept only the last flag's).
    p.add_argument("--cell", nargs="+", action="extend", required=True, help="FOLDER|TASK|METHOD of each variant")
    p.add_argument("--nu", type=float, default=None, help="cut trap-off cells at this nu (the paper's: 0.05)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    base = load_cell(args.base, args.nu)
    rows = []
    print(f"nu: {args.nu if args.nu is not None else 'as run'}; baseline {args.base}")
    print(f"{'cell':60s} {'trials':>6s} {'success':>14s} {'steps':>13s} | paired on seeds: both/base only/variant only, "
          "steps diff")
    for spec in [args.base, *args.cell]:
        cell = base if spec == args.base else load_cell(spec, args.nu)
        s = stats(cell)
        hazard = trap_hazard(cell, args.nu)
        row = dict(cell=spec, **s, trap_hazard=hazard)
        text = (f"{spec.split('|', 1)[1]:60s} {s['trials']:6d} {100 * s['success']:5.1f} % +- {100 * s['success_sem']:4.1f} "
                f"{fmt(s['steps_mean']):>6s} +- {fmt(s['steps_sem']):>4s}")
        if hazard is not None and hazard["searches"]:
            text += f" [trap hazard {100 * hazard['per_search']:.2f} % a search: {hazard['trapped']} of {hazard['searches']}]"
        if spec != args.base:
            pr = paired(base, cell)
            row["vs_base"] = pr
            text += (f" | {pr['seeds']} seeds: {pr['both']}/{pr['only_base']}/{pr['only_cell']} (base there "
                     f"{100 * pr['base_success_on_common']:.0f} %), {fmt(pr['steps_diff_mean'])} +- {fmt(pr['steps_diff_sem'])}")
        print(text)
        rows.append(row)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(dict(nu=args.nu, base=args.base, rows=rows), f, indent=1)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
