"""The device line and the figures file of a benchmark or a study's script.

Every figure names its device (`device_name`: "CPU, N cores" or the GPU's name), and a script
that measures many rows rewrites its JSON after each one (`write_json`), so an interrupted run
keeps the rows it has.
"""

from __future__ import annotations

import json
import os

import jax


def device_name() -> str:
    """``"CPU, N cores"``, or the name of JAX's first device (``"NVIDIA H200"``)."""
    d = jax.devices()[0]
    return f"CPU, {os.cpu_count()} cores" if d.platform == "cpu" else getattr(d, "device_kind", str(d))


def write_json(path: str, payload: dict) -> None:
    """Write a script's figures (rewritten after every row, so an interrupted run keeps them)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(payload, f, indent=1)
