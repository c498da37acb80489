"""The status line of a run."""

from __future__ import annotations

import math
import sys
import time


class _Progress:
    """One status line: cell, trials done / total, success so far, ETA."""

    def __init__(self, total: int, stream=sys.stderr):
        self.total, self.done, self.seen, self.successes, self.stream = total, 0, 0, 0, stream
        self.t0 = time.perf_counter()
        self.tty = stream.isatty()

    def update(self, label: str, done: int, seen: int, successes: int) -> None:
        """``done`` trials finished in all; of the ``seen`` this process reads, ``successes`` succeeded."""
        self.done += done
        self.seen += seen
        self.successes += successes
        elapsed = time.perf_counter() - self.t0
        rate = 100.0 * self.successes / max(self.seen, 1)
        eta = elapsed / self.done * (self.total - self.done) if self.done else float("nan")
        width = 24
        filled = int(width * self.done / max(self.total, 1))
        bar = "#" * filled + "." * (width - filled)
        text = (f"[{bar}] {self.done}/{self.total} trials  success {rate:5.1f}%  ETA {_duration(eta)}  "
                f"elapsed {_duration(elapsed)}  | {label}")
        print(("\r" + text) if self.tty else text, end="" if self.tty else "\n", file=self.stream, flush=True)

    def close(self):
        if self.tty:
            print(file=self.stream)


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--"
    seconds = int(seconds)
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m" if seconds >= 3600 else f"{seconds // 60}m{seconds % 60:02d}s"
