"""Where IsTrapped's improvement test fires (Sec. V-B), read off a run with the test OFF.

Every trial line of `pushsort eval` keeps, for each action t, g(x_t) (``rewards``) and its
search's (g_hat - g(x_t)) / |g(x_t)| (``improvements``). With the test off the episode goes on
past the first search under nu, so one run shows both where Algorithm 1 would have stopped and
how far the trial still was from sorted there. This script plots both quantities against the
step, for the trials the test would end ("trapped at nu") and the others ("solved at nu"), and
prints where the trapped ones stall: the step, the share of the trial's (test-off) length, g(x)
against the g(x) the trial ended sorted with, and the actions it then still took to sort.

    python studies/_tools/trap_profile.py results/eval_table1_cpu --task "20 objs, 2 classes" \
        --method Ours --nu 0.05 --png studies/trap_test/trap_profile_table1_20x2.png \
        --json studies/trap_test/trap_profile_table1_20x2.json

Reads results only (no simulation); any device.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from pushsort_jax.evaluate import results as results_lib


def first_below(improvements, steps: int, nu: float) -> int | None:
    """The first action whose search improved less than ``nu``: where the test ends the trial."""
    for t, value in enumerate(improvements[:steps]):
        if value < nu:
            return t
    return None


def profile(rows: list[dict], nu: float) -> dict:
    """Per-trial and summary figures of where the test fires (see the module docstring)."""
    trials = []
    for r in sorted(rows, key=lambda r: r["seed"]):
        steps = r["steps"]
        t = first_below(r["improvements"], steps, nu)
        g = np.asarray(r["rewards"][:steps + 1], float)
        imp = np.asarray(r["improvements"][:steps], float)
        trials.append(dict(
            seed=r["seed"], success=r["success"], failure_reason=r["failure_reason"], steps=steps, fires_at=t,
            share=None if t is None else t / max(steps, 1),
            g_at_fire=None if t is None else float(g[t]), g_final=float(g[-1]), g_initial=float(g[0]),
            steps_left=None if t is None or not r["success"] else steps - t,
            # How many of the searches after the first one under nu were under nu too.
            later_below=None if t is None else int(np.sum(imp[t + 1:] < nu)),
            later_searches=None if t is None else int(len(imp) - t - 1),
        ))
    fired = [x for x in trials if x["fires_at"] is not None]
    sorted_later = [x for x in fired if x["success"]]
    q = lambda v, p: float(np.percentile(v, p)) if len(v) else None  # noqa: E731
    at = [x["fires_at"] for x in fired]
    share = [x["share"] for x in fired]
    left = [x["steps_left"] for x in sorted_later]
    # g at the firing step relative to the g the trial reached when sorted (1 = as good as sorted).
    ratio = [x["g_final"] / x["g_at_fire"] for x in sorted_later]
    summary = dict(
        nu=nu, trials=len(trials), trapped=len(fired), trapped_then_sorted=len(sorted_later),
        fires_at_median=q(at, 50), fires_at_q25=q(at, 25), fires_at_q75=q(at, 75),
        fires_at_min=min(at) if at else None, fires_at_max=max(at) if at else None,
        share_median=q(share, 50),
        g_at_fire_median=q([x["g_at_fire"] for x in fired], 50),
        g_final_sorted_median=q([x["g_final"] for x in trials if x["success"]], 50),
        g_final_over_g_at_fire_median=q(ratio, 50),
        steps_left_median=q(left, 50), steps_left_mean=float(np.mean(left)) if left else None,
        later_below_share=(sum(x["later_below"] for x in fired) / max(1, sum(x["later_searches"] for x in fired))),
    )
    # The improvement by step, for both groups: does it fall with the step for every trial, or
    # only for the trapped ones?
    by_step = []
    for lo in range(0, 70, 10):
        row = dict(steps=f"{lo}-{lo + 9}")
        for group, spared in (("not_trapped", True), ("trapped", False)):
            values = [v for r in rows if (first_below(r["improvements"], r["steps"], nu) is None) == spared
                      for v in r["improvements"][lo:min(lo + 10, r["steps"])]]
            row[group] = dict(searches=len(values), median=q(values, 50), below_nu=float(np.mean(np.asarray(values) < nu))
                              if values else None)
        by_step.append(row)
    return dict(summary=summary, by_step=by_step, trials=trials)


def plot(rows: list[dict], nu: float, path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_i, ax_g) = plt.subplots(1, 2, figsize=(13, 4.8))
    for r in rows:
        steps = r["steps"]
        t = first_below(r["improvements"], steps, nu)
        color = "tab:red" if t is not None else "tab:blue"
        imp = np.asarray(r["improvements"][:steps], float)
        g = np.asarray(r["rewards"][:steps + 1], float)
        ax_i.plot(np.arange(steps), imp, color=color, alpha=0.25, lw=0.8)
        ax_g.plot(np.arange(steps + 1), g, color=color, alpha=0.25, lw=0.8)
        if t is not None:
            ax_i.plot([t], [imp[t]], "o", color="tab:red", ms=3)
            ax_g.plot([t], [g[t]], "o", color="tab:red", ms=3)
    ax_i.axhline(nu, color="k", lw=1, ls="--")
    ax_i.set_yscale("symlog", linthresh=0.01)
    ax_i.set_xlabel("step t")
    ax_i.set_ylabel("(g_hat - g(x_t)) / |g(x_t)|")
    ax_i.set_title(f"search improvement; dashed: nu = {nu}")
    ax_g.set_yscale("symlog", linthresh=1.0)
    ax_g.set_xlabel("step t")
    ax_g.set_ylabel("g(x_t)")
    ax_g.set_title("g(x); dots: where the test fires")
    handles = [plt.Line2D([], [], color="tab:red", label=f"trapped at nu = {nu} (test off: ran on)"),
               plt.Line2D([], [], color="tab:blue", label="not trapped")]
    ax_g.legend(handles=handles, loc="lower right", fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("results", help="a pushsort eval --out folder of a run with the trap test off")
    p.add_argument("--task", required=True)
    p.add_argument("--method", required=True)
    p.add_argument("--nu", type=float, default=0.05)
    p.add_argument("--png", default=None)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    rows = [r for r in results_lib.load_results(args.results)
            if r["task"] == args.task and r["method"] == args.method and "improvements" in r]
    if not rows:
        p.error(f"no trial lines of task {args.task!r}, method {args.method!r} with improvements in {args.results}")
    out = profile(rows, args.nu)
    s = out["summary"]
    print(f"{args.results}: {args.task} | {args.method}: {s['trials']} trials, test off as run; nu = {args.nu}")
    print(f"  trapped: {s['trapped']} ({100 * s['trapped'] / s['trials']:.0f} %), of which {s['trapped_then_sorted']} "
          f"sorted later with the test off")
    print(f"  the test fires at step {s['fires_at_median']:.0f} (median; quartiles {s['fires_at_q25']:.0f}-"
          f"{s['fires_at_q75']:.0f}, range {s['fires_at_min']}-{s['fires_at_max']}), "
          f"{100 * s['share_median']:.0f} % into the trial (median)")
    print(f"  g(x) there: {s['g_at_fire_median']:.2f} (median); sorted trials end at g = {s['g_final_sorted_median']:.2f} "
          f"(median); g_sorted / g_fire = {s['g_final_over_g_at_fire_median']:.2f} (median, trapped then sorted)")
    print(f"  actions still needed to sort, with the test off: median {s['steps_left_median']:.0f}, "
          f"mean {s['steps_left_mean']:.1f}")
    print(f"  searches after the first one under nu that were under nu too: {100 * s['later_below_share']:.0f} %")
    print("  median improvement (share under nu) of the searches at steps:   not trapped   |   trapped")
    for row in out["by_step"]:
        cells = []
        for group in ("not_trapped", "trapped"):
            c = row[group]
            cells.append(f"{c['median']:.3f} ({100 * c['below_nu']:3.0f} %) of {c['searches']:4d}" if c["searches"] else
                         f"{'-':>20s}")
        print(f"    {row['steps']:>6s}: {cells[0]}   |   {cells[1]}")
    print("  seed  steps  fires_at  g_at_fire  g_final  steps_left  later<nu")
    for x in out["trials"]:
        if x["fires_at"] is not None:
            print(f"  {x['seed']:4d}  {x['steps']:5d}  {x['fires_at']:8d}  {x['g_at_fire']:9.2f}  {x['g_final']:7.2f}  "
                  f"{x['steps_left'] if x['steps_left'] is not None else '-':>10}  {x['later_below']}/{x['later_searches']}")
    if args.png:
        plot(rows, args.nu, args.png, f"{args.task}, {args.method}, {len(rows)} trials, trap test off as run "
                                      f"({os.path.basename(os.path.normpath(args.results))})")
        print(f"wrote {args.png}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(dict(results=args.results, task=args.task, method=args.method, **out), f, indent=1)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
