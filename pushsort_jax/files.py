"""Files a reader never sees half-written: a temporary file, fsync, then `os.replace`.

Results, summaries, in-flight trials, checkpoints' metadata, training data, figures and GIFs all
go through here, so an interrupted job leaves either the old file or the new one, never a torn one.
"""

from __future__ import annotations

import contextlib
import json
import os

import numpy as np


def make_dir(path: str, field: str = "out") -> None:
    """Create directory ``path`` (and its parents) and check that it is writable; a ValueError
    naming ``field`` and the path otherwise (the CLI maps ``out`` to ``--out``)."""
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as err:
        raise ValueError(f"{field}: cannot create directory {path!r} ({err.strerror or err})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise ValueError(f"{field}: cannot write to directory {path!r}")


@contextlib.contextmanager
def atomic_open(path: str, mode: str = "w", **kwargs):
    """``open(path, mode)`` whose content appears at ``path`` only when the block completes."""
    tmp = f"{path}.tmp-{os.getpid()}"
    try:
        with open(tmp, mode, **kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


@contextlib.contextmanager
def atomic_path(path: str):
    """A temporary path, with ``path``'s extension, for writers that take a file name
    (matplotlib, Pillow infer the format from it); renamed to ``path`` when the block completes."""
    root, ext = os.path.splitext(path)
    tmp = f"{root}.tmp-{os.getpid()}{ext}"
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def save_figure(path: str, fig, **savefig_kwargs) -> None:
    """``fig.savefig(path, **savefig_kwargs)``, atomically (the format from the extension)."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, **savefig_kwargs)


def write_json(path: str, data) -> None:
    """``data`` as indented JSON, atomically."""
    with atomic_open(path) as f:
        json.dump(data, f, indent=1)


def write_npz(path: str, compress: bool = False, **arrays) -> None:
    """``np.savez(path, **arrays)`` (``np.savez_compressed`` with ``compress``), atomically."""
    with atomic_open(path, "wb") as f:
        (np.savez_compressed if compress else np.savez)(f, **arrays)
