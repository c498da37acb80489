"""The trap study: IsTrapped's improvement test applied afterwards to trap-off runs (Sec. V-B)."""

from __future__ import annotations

from pushsort_jax import episode as episode_lib
from pushsort_jax.evaluate.results import _cell_stats, _results_of
from pushsort_jax.experiment import Experiment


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
