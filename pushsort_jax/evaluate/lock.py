"""One writer per results folder: an exclusive advisory lock on ``OUT/eval.lock``.

`evaluate.run` takes it once its inputs are checked, before it writes anything to the folder;
the CLI keeps it through the summary. A second run on the same folder is refused at once
(`errors.OutDirLocked`, naming the holder: the pid, host and command the holder wrote into the
lock file), and continues with the same command once that run ends.

The lock is ``fcntl.flock`` on an open file: the kernel drops it when the holder's file is
closed, so a run that ends in any way, SIGKILL included, leaves no stale lock behind; the file
itself stays (it names the last holder, which is harmless: only a held lock refuses a run).
Never delete it to "unlock" a folder: a run that still holds the old file would then have a rival.

Several JAX processes (``jax.distributed``) are one run: only process 0 takes the lock, and every
process learns from it whether it got it (a collective: all of them call `OutDirLock.acquire`
at the same point), so process 1 is no rival of process 0, and the processes of a second run on
the folder all stop. Process 0 is the one that writes the summary, so it is the one that must
hold the folder until the end.

On a filesystem without ``flock`` (some cluster mounts say ENOLCK or ENOSYS) the run goes on
unguarded, with a warning: refusing every run there would be worse than the duplicates the lock
prevents (the summary counts those, see `results.load_results`).
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import shlex
import socket
import sys
import time

import jax
import numpy as np

from pushsort_jax import files
from pushsort_jax.errors import OutDirLocked

LOCK_NAME = "eval.lock"


def lock_path(out_dir: str) -> str:
    """The lock file of results folder ``out_dir``."""
    return os.path.join(out_dir, LOCK_NAME)


class OutDirLock:
    """The lock of one results folder, taken by `acquire`, given back by `release` (or the end
    of the process); also a context manager (``with OutDirLock(out): ...``).

    `acquire` on a lock already acquired is a no-op, so a caller can take it before
    `evaluate.run` (or pass it in, ``run(..., lock=lock)``) and keep it after. Two `OutDirLock`
    objects of one folder are rivals even in one process (flock locks belong to open files).
    """

    def __init__(self, out_dir: str):
        self.out_dir = out_dir
        self.path = lock_path(out_dir)
        self._file = None  # process 0's open, flocked lock file
        self._acquired = False

    @property
    def acquired(self) -> bool:
        return self._acquired

    def acquire(self) -> None:
        """Take the folder (creating it), or raise `errors.OutDirLocked` naming the run that
        holds it; a ValueError naming ``out`` where the folder cannot be created."""
        if self._acquired:
            return
        got = True
        if jax.process_index() == 0:
            got = self._try_lock()
        if jax.process_count() > 1:
            from jax.experimental import multihost_utils

            got = bool(multihost_utils.broadcast_one_to_all(np.int32(got)))
        if not got:
            holder = read_holder(self.path)
            raise OutDirLocked(f"out: {self.out_dir} is in use by another run ({describe_holder(holder)}); "
                               "the same command continues once that run ends", self.out_dir, holder)
        self._acquired = True

    def _try_lock(self) -> bool:
        """Process 0: flock the lock file; False if another open file holds it."""
        files.make_dir(self.out_dir)
        try:
            f = open(self.path, "a+")  # "a+": a refused rival must not truncate the holder's record
        except OSError as err:
            print(f"warning: cannot open {self.path} ({err.strerror or err}); this run does not lock "
                  f"{self.out_dir}, so a second run there would not be refused", file=sys.stderr)
            return True
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            f.close()
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                return False
            print(f"warning: cannot lock {self.path} ({err.strerror or err}: the filesystem may not support "
                  f"flock); this run does not lock {self.out_dir}, so a second run there would not be refused",
                  file=sys.stderr)
            return True
        argv = [os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else "python", *sys.argv[1:]]
        if argv[0] in ("cli.py", "__main__.py"):  # python -m pushsort_jax.cli
            argv[0] = "pushsort"
        record = dict(pid=os.getpid(), host=socket.gethostname(), command=shlex.join(argv),
                      started=time.strftime("%Y-%m-%dT%H:%M:%S%z"), processes=jax.process_count())
        f.seek(0)
        f.truncate()
        f.write(json.dumps(record) + "\n")
        f.flush()
        self._file = f
        return True

    def release(self) -> None:
        """Give the folder back (closing the file drops the flock); a no-op if not acquired."""
        if self._file is not None:
            self._file.close()
            self._file = None
        self._acquired = False

    def __enter__(self) -> "OutDirLock":
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def read_holder(path: str) -> dict:
    """What the holder of lock file ``path`` wrote (pid, host, command, started, processes);
    {} if nothing readable (a holder that has not written it yet, or another host's folder)."""
    try:
        with open(path) as f:
            record = json.loads(f.read())
    except (OSError, ValueError):
        return {}
    return record if isinstance(record, dict) else {}


def describe_holder(holder: dict) -> str:
    """``pid 4242 on host gpu1, started 2025-01-01T12:00:00+0000: pushsort eval smoke --out D``."""
    if "pid" not in holder:
        return "a process that has not written its pid into the lock file yet"
    text = f"pid {holder['pid']}"
    if holder.get("host"):
        text += f" on host {holder['host']}"
    if isinstance(holder.get("processes"), int) and holder["processes"] > 1:
        text += f" (process 0 of {holder['processes']})"
    if holder["pid"] == os.getpid() and holder.get("host") == socket.gethostname():
        text += ", this process"
    if holder.get("started"):
        text += f", started {holder['started']}"
    if holder.get("command"):
        text += f": {holder['command']}"
    return text
