"""Physics engines of the push transition Gamma, all with the signature of `world.push`.

Every engine is ``push(world, arrays, state, action) -> (WorldState, PushInfo)`` for ONE
instance, jit- and vmap-able:

* ``"mjx"``    - `world.push`: MJX, inside the XLA program (fast on an accelerator).
* ``"mujoco"`` - `mujoco_c.push`: MuJoCo's C engine on a host thread pool, one host call per
  vmapped batch (the usable engine on CPU-only hosts, where MJX is ~100x slower).

``"auto"`` picks MJX when JAX runs on an accelerator and the C engine otherwise.
"""

from __future__ import annotations

from typing import Callable

import jax

from pushsort_jax import world
from pushsort_jax.engines import mujoco_c

ENGINES: dict[str, Callable] = {"mjx": world.push, "mujoco": mujoco_c.push}


def resolve_engine(name: str) -> tuple[str, Callable]:
    """``(resolved_name, push_fn)`` of an engine name; ``"auto"`` follows the JAX backend."""
    if name == "auto":
        name = "mjx" if jax.default_backend() != "cpu" else "mujoco"
    if name not in ENGINES:
        allowed = ", ".join(repr(n) for n in ("auto", *ENGINES))
        raise ValueError(f"engine: expected one of {allowed}, got {name!r}")
    return name, ENGINES[name]


__all__ = ["ENGINES", "resolve_engine", "mujoco_c"]
