"""What one host call costs a search: ``jax.pure_callback`` against ``buffer_callback``.

The host engines (MuJoCo C, Box2D) simulate every batch of pushes in one callback
(`engines.common.host_simulate`), one call per wave and rollout step: 252 calls an action at
Table I's setting (63 waves x (1 + d_max 3)). This times that many calls of the same packed host
function (a push of 20 objects: 67 float32 in, 66 out, K = 8 pushes a call, the host doing no
work) inside one jitted ``lax.scan``, through the two callbacks, in interleaved rounds, and
reports microseconds per call and the ratio. ``pure_callback`` wraps every operand in a
``jax.Array`` before the host function sees it; ``buffer_callback`` (XLA's FFI) hands over the
buffers themselves.

    python benchmarks/callback_overhead.py --json out/callback_overhead_cpu.json
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental.buffer_callback import buffer_callback

IN, OUT = 3 * 20 + 3 + 3 + 1, 3 * 21 + 3  # object poses, pusher pose, target, skip flag / poses, 3 scalars


def host(packed: np.ndarray) -> np.ndarray:
    """A host function of the engines' shape that does no work."""
    return np.asarray(packed[..., :OUT], np.float32) * np.float32(0.5)


def through_pure_callback(x):
    return jax.pure_callback(host, jax.ShapeDtypeStruct((OUT,), jnp.float32), x, vmap_method="expand_dims")


def _into(ctx, out, x):
    del ctx
    np.asarray(out)[...] = host(np.asarray(x))


def through_buffer_callback(x):
    return buffer_callback(_into, jax.ShapeDtypeStruct((OUT,), jnp.float32), vmap_method="expand_dims")(x)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--calls", type=int, default=252, help="calls per timed program (default 252: one action)")
    p.add_argument("--leaves", type=int, default=8, help="pushes per call, K (default 8)")
    p.add_argument("--rounds", type=int, default=7, help="interleaved timing rounds (default 7)")
    p.add_argument("--json", default=None, help="write the figures here")
    args = p.parse_args(argv)
    for name in ("calls", "leaves", "rounds"):
        if getattr(args, name) < 1:
            p.error(f"--{name}: must be at least 1, got {getattr(args, name)}")

    x = jnp.ones((args.leaves, IN), jnp.float32)
    programs = {}
    for name, call in (("pure_callback", through_pure_callback), ("buffer_callback", through_buffer_callback)):
        def body(c, _, call=call):
            y = jax.vmap(call)(c)
            return c.at[:, :OUT].add(y * 0.0), None  # each call depends on the last one
        programs[name] = jax.jit(lambda c, body=body: jax.lax.scan(body, c, None, length=args.calls)[0])
    results = {name: np.asarray(jax.block_until_ready(f(x))) for name, f in programs.items()}
    assert np.array_equal(results["pure_callback"], results["buffer_callback"]), "the two callbacks disagree"
    times = {name: [] for name in programs}
    for _ in range(args.rounds):
        for name, f in programs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(x))
            times[name].append((time.perf_counter() - t0) / args.calls)
    device = f"CPU, {os.cpu_count()} cores" if jax.default_backend() == "cpu" else jax.devices()[0].device_kind
    per_call = {name: float(np.median(t)) for name, t in times.items()}
    ratio = per_call["pure_callback"] / per_call["buffer_callback"]
    print(f"device: {device}; {args.calls} calls of K {args.leaves} pushes per program, median of {args.rounds} "
          "interleaved rounds")
    for name, seconds in per_call.items():
        print(f"{name:16s} {seconds * 1e6:8.1f} us per call   {seconds * 252 * 1e3:6.1f} ms per action (252 calls)")
    print(f"pure_callback / buffer_callback: {ratio:.1f}x; same values: True")
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(dict(device=device, calls=args.calls, leaves=args.leaves, rounds=args.rounds,
                           seconds_per_call=per_call, round_seconds_per_call=times, ratio=ratio), f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
