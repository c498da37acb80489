"""The device line and the figures file of a study's script (the same form as the benchmarks')."""

from __future__ import annotations

import json
import os

import jax


def device_name() -> str:
    d = jax.devices()[0]
    return f"CPU, {os.cpu_count()} cores" if d.platform == "cpu" else getattr(d, "device_kind", str(d))


def write_json(path: str, payload: dict) -> None:
    """Write a script's figures (rewritten after every row, so an interrupted run keeps them)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(payload, f, indent=1)
