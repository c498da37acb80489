"""The epoch loop shared by both trainers: resume, run, checkpoint, log and plot each epoch."""

from __future__ import annotations

import os
import sys
import time
from typing import Callable

from pushsort_jax import files
from pushsort_jax.policy import Checkpointer
from pushsort_jax.training.plots import plot_history


def _log(message: str) -> None:
    print(message, flush=True)


def _progress(epoch: int, epochs: int, done: int, total: int, loss: float) -> None:
    """An in-place progress bar, only on a terminal (a log file gets the per-epoch lines)."""
    if not sys.stdout.isatty():
        return
    filled = int(30 * done / max(total, 1))
    sys.stdout.write(f"\repoch {epoch}/{epochs} [{'#' * filled}{'.' * (30 - filled)}] {done}/{total} loss {loss:.5f}")
    sys.stdout.flush()
    if done == total:
        sys.stdout.write("\r" + " " * 80 + "\r")


def _epoch_loop(store: Checkpointer, state: dict, epochs: int, run_epoch: Callable, title: str,
                time_budget: float | None, extra: dict | None = None) -> dict:
    """Resume from ``store``'s last checkpoint, then run ``run_epoch(epoch, state) -> (state,
    row)`` for the remaining epochs, checkpointing, logging and plotting after each.

    Returns a summary: ``history``, ``start_epoch`` (the first epoch run now), ``epochs_done``,
    ``stopped_early`` (time budget), ``out`` and the final ``state``.
    """
    history: list[dict] = []
    start = 1
    if store.exists():
        store.check_config()
        latest = store.latest_epoch()
        if latest is not None:
            state, meta = store.restore(state)
            history = list(meta.get("history", []))
            start = latest + 1
            _log(f"resuming {store.directory} from its epoch-{latest} checkpoint; starting at epoch {start}")
    t_start = time.perf_counter()
    stopped = False
    last = start - 1
    for epoch in range(start, epochs + 1):
        t0 = time.perf_counter()
        state, row = run_epoch(epoch, state)
        row = dict(epoch=epoch, seconds=round(time.perf_counter() - t0, 3), **row)
        history.append(row)
        store.save(epoch, state, dict(epoch=epoch, history=history, **(extra or {})))
        files.write_json(os.path.join(store.directory, "history.json"), history)
        plot_history(os.path.join(store.directory, "loss.png"), history, title)
        metrics = "  ".join(f"{k.replace('_', ' ')} {v:.5f}" for k, v in row.items()
                            if k not in ("epoch", "seconds") and isinstance(v, float))
        _log(f"epoch {epoch}/{epochs}  {metrics}  {row['seconds']:.1f}s  (checkpoint {epoch} saved)")
        last = epoch
        elapsed = time.perf_counter() - t_start
        if time_budget is not None and epoch < epochs and elapsed + row["seconds"] > time_budget:
            _log(f"stopping after epoch {epoch}: the time budget of {time_budget:.0f}s would run out; "
                 "rerun the same command to continue")
            stopped = True
            break
    if start > epochs:
        _log(f"{store.directory} already holds {start - 1} epochs (asked for {epochs}); nothing to do")
    store.close()
    return dict(history=history, start_epoch=start, epochs_done=last, stopped_early=stopped, out=store.directory,
                state=state)
