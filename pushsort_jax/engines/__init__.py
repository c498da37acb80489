"""Physics engines of the push transition Gamma, each a module of this package.

Every engine is ``push(world, arrays, state, action) -> (WorldState, PushInfo)`` for ONE
instance, jit- and vmap-able, on the push schedule of `common` (Sec. V-A):

* ``"mjx"``    - `mjx.push`: MuJoCo MJX's JAX implementation, inside the XLA program.
* ``"mujoco"`` - `mujoco_c.push`: MuJoCo's C engine on a host thread pool, one host call per
  vmapped batch (the usable engine on CPU-only hosts, where MJX is ~100x slower).
* ``"warp"``   - `warp.push`: MuJoCo Warp on an NVIDIA GPU, where the module
  ``pushsort_jax/engines/warp.py`` exists (it says with ``availability()`` whether it can run).
* ``"box2d"``  - `box2d.push`: Box2D, the paper's engine, one push at a time on the host: a
  reference transition model for studies, not a fast one (needs ``pip install -e ".[box2d]"``).

``"auto"`` picks Warp when JAX's default backend is a GPU and Warp is available, and the C
engine otherwise. Every library default (`episode.solve`, `episode.Problem`, `demo`, the
CLI) goes through ``resolve_engine("auto")``.

A pair ``"PLAN+EXECUTE"`` (`resolve_pair`), e.g. ``"warp+mujoco"``, plans with one engine and
executes the chosen push with another: Algorithm 1's search simulates its model of the world
(`episode.Problem.plan_push`), and the world itself answers the executed action
(`episode.Problem.execute_push`). On a GPU, MuJoCo Warp searches fast but leaves 0.35 % of its
pushes jammed past ``physics.penetration_tolerance`` where MuJoCo C leaves none
(benchmarks/README.md); executing with C keeps such a push from ending a trial, at the cost
of one C push per trial and action.
"""

from __future__ import annotations

from typing import Callable

import jax

from pushsort_jax.engines import box2d, common, mjx, mujoco_c

ENGINES: dict[str, Callable] = {"mjx": mjx.push, "mujoco": mujoco_c.push, "box2d": box2d.push}

_BROKEN: dict[str, str] = {}
"""Engines whose module exists but does not import: the one-line reason."""

try:
    from pushsort_jax.engines import warp
except ImportError as err:  # the module is there, something it imports is not
    warp = None
    _BROKEN["warp"] = f"engine 'warp' cannot be imported ({err}): pip install -e '.[cuda]'"
else:
    ENGINES["warp"] = warp.push


def names() -> tuple[str, ...]:
    """Every engine name that `resolve_engine` knows, ``"auto"`` first."""
    return ("auto", *ENGINES, *(n for n in _BROKEN if n not in ENGINES))


def availability(name: str) -> str | None:
    """None when engine ``name`` can run here, else a one-line reason (which says what to install)."""
    if name in _BROKEN:
        return _BROKEN[name]
    if name == "warp":
        return warp.availability()
    if name == "box2d":
        return box2d.availability()
    return None


def resolve_engine(name: str) -> tuple[str, Callable]:
    """``(resolved_name, push_fn)`` of an engine name; ``"auto"`` follows the JAX backend.

    Raises ValueError for an unknown name, and with `availability`'s reason for an engine
    that cannot run here.
    """
    if name == "auto":
        gpu = jax.default_backend() in ("gpu", "cuda")
        name = "warp" if gpu and "warp" in ENGINES and availability("warp") is None else "mujoco"
    if name not in names()[1:]:
        allowed = ", ".join(repr(n) for n in names())
        raise ValueError(f"engine: expected one of {allowed}, got {name!r}")
    reason = availability(name)
    if reason is not None:
        raise ValueError(reason)
    return name, ENGINES[name]


def flag_error(name: str, *, pair: bool = False) -> str | None:
    """The one-line error of a command line's ``--engine NAME``; None when it resolves here.
    With ``pair``, a pair ``PLAN+EXECUTE`` of engine names is taken too (`resolve_pair`)."""
    halves = name.split("+") if pair else [name]
    if len(halves) > 2 or any(h not in names() for h in halves):
        either = " or a pair PLAN+EXECUTE of them (e.g. 'warp+mujoco')" if pair else ""
        return f"--engine must be one of {list(names())}{either}, got {name!r}"
    try:
        (resolve_pair if pair else resolve_engine)(name)
    except ValueError as err:
        return f"--engine {name}: {err}"
    return None


def resolve_pair(name: str) -> tuple[str, Callable, Callable | None]:
    """``(label, plan_push, execute_push)`` of an engine name or a pair ``"PLAN+EXECUTE"``.

    One engine (or a pair of one engine twice) plans and executes: ``execute_push`` is None
    and the label is its resolved name, as `resolve_engine` gives it. A pair of two engines
    is labelled by both resolved names, ``"warp+mujoco"``: the label is what results record
    and what config hashes cover. Raises ValueError naming the half that does not resolve.
    """
    if not isinstance(name, str):
        raise ValueError(f"engine: expected a name, got {name!r}")
    halves = name.split("+")
    if len(halves) == 1:
        resolved, push = resolve_engine(name)
        return resolved, push, None
    if len(halves) != 2 or not all(halves):
        raise ValueError(f"engine: a pair is PLAN+EXECUTE, two engine names, got {name!r}")
    (plan, plan_push), (execute, execute_push) = (_resolve_half(h, role, name)
                                                  for h, role in zip(halves, ("plans", "executes")))
    if plan == execute:
        return plan, plan_push, None
    return f"{plan}+{execute}", plan_push, execute_push


def _resolve_half(half: str, role: str, pair: str) -> tuple[str, Callable]:
    try:
        return resolve_engine(half)
    except ValueError as err:
        raise ValueError(f"engine {pair!r}: the engine that {role}, {half!r}: {err}") from None


def default_push() -> Callable:
    """The transition of ``resolve_engine("auto")``: the default of every library entry point."""
    return resolve_engine("auto")[1]


__all__ = ["ENGINES", "availability", "default_push", "flag_error", "names", "resolve_engine", "resolve_pair",
           "common", "mjx", "mujoco_c"]
