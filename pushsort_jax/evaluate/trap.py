"""The trap study: IsTrapped's improvement test applied afterwards to trap-off runs (Sec. V-B)."""

from __future__ import annotations

from pushsort_jax import episode as episode_lib
from pushsort_jax import mcts as mcts_lib
from pushsort_jax.evaluate.results import _cell_stats, _results_of
from pushsort_jax.experiment import Experiment, Method

PAPER_NU = 0.05
"""IsTrapped's nu in every evaluation of the paper (Sec. VI-A), the test on."""

PAPER_TREES = 8
"""The paper's MCTS "with 8 threads" (Sec. VI-E), read as 8 root-parallel trees of n_max each
(`mcts.RootParallelMCTS`, configs/algorithm1.py)."""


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


def trap_test_applies(method: Method) -> bool:
    """Whether IsTrapped's improvement test means anything for ``method``: it compares a
    search's g_hat with g(x), so a search without look-ahead (one whose class says
    ``has_look_ahead = False``, e.g. `baselines.GreedyPolicy`) would read as trapped at its
    first step for every nu > 0."""
    return getattr(method.planner.planner, "has_look_ahead", True)


def cut_afterwards(method: Method) -> bool:
    """Whether ``method``'s cells get IsTrapped's test applied afterwards (`with_trap_test`):
    it ran with the test off, and the test applies to it."""
    return not method.planner.trap_test and trap_test_applies(method)


def departures(method: Method) -> tuple[str, ...]:
    """How ``method``'s runs differ from the paper's way of running it, one phrase each; empty:
    as the paper ran it. Looked at: IsTrapped's test (on, at `PAPER_NU`, for every method
    with look-ahead, Sec. VI-A; `trap_test_applies`) and, for the MCTS methods, the trees (`PAPER_TREES`)."""
    planner, out = method.planner, []
    if cut_afterwards(method):
        out.append(f"IsTrapped's improvement test off (the paper's is on, nu {PAPER_NU:g})")
    elif planner.trap_test and planner.trap_threshold != PAPER_NU:
        out.append(f"IsTrapped's nu {planner.trap_threshold:g} (the paper's {PAPER_NU:g})")
    search = planner.planner
    if isinstance(search, mcts_lib.MCTSConfig):
        out.append(f"one tree of n_max {search.max_iterations} (the paper's {PAPER_TREES} threads: "
                   f"{PAPER_TREES} root-parallel trees, as configs/algorithm1.py runs them)")
    elif isinstance(search, mcts_lib.RootParallelMCTS) and search.num_trees != PAPER_TREES:
        out.append(f"{search.num_trees} root-parallel trees (the paper's {PAPER_TREES} threads: {PAPER_TREES} trees)")
    return tuple(out)


def trap_on_stats(cell: list[dict], nu: float = PAPER_NU) -> dict | None:
    """Trials, success rate, steps (`results._cell_stats`) of a trap-off cell's trial lines had
    the test been on at ``nu`` (`with_trap_test`, exact); None for no lines or lines that
    predate the ``improvements`` field."""
    if not cell or any("improvements" not in r for r in cell):
        return None
    return _cell_stats([with_trap_test(r, nu) for r in cell])


TRAP_THRESHOLDS = (0.0, 0.01, 0.02, 0.03, 0.05)


def trap_study(exp: Experiment, out_dir: str, thresholds=TRAP_THRESHOLDS, rows: list[dict] | None = None) -> list[dict]:
    """`with_trap_test` over every trap-off cell: per cell and nu, success and steps.

    Rows: task, method, nu (None = the test off, as run), trials, success_rate, steps_mean,
    steps_sem, failures. Cells not `cut_afterwards`, or whose lines predate the ``improvements``
    field, are left out.
    ``rows`` as in `summarize`.
    """
    rows = _results_of(out_dir)[1] if rows is None else rows
    out = []
    for task, method in exp.cells():
        if not cut_afterwards(method):
            continue
        cell = [r for r in rows if r["task"] == task.name and r["method"] == method.name and "improvements" in r]
        if not cell:
            continue
        for nu in (None, *thresholds):
            out.append(dict(task=task.name, method=method.name, nu=nu,
                            **(_cell_stats(cell) if nu is None else trap_on_stats(cell, nu))))
    return out
