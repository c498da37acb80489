"""Throughput and accuracy of every engine of `push` on the same pushes, with MuJoCo C as baseline.

For each object count: ``--scenes`` dense scenes with the pusher aimed at the clump
(`scene.sample_aimed_scenes`), each making one 5 cm push on the default schedule, tiled to
each batch size. Every engine runs through our own ``jax.jit(jax.vmap(push))``:

* ``mujoco``: the C engine (`engines.mujoco_c`) on all host cores, the baseline;
* ``warp``: MJX's Warp implementation (`engines.warp`), on the GPU;
* ``mjx``: MJX's JAX implementation (`engines.mjx`), only up to ``--mjx-max-batch``.

The C engine's results on the distinct scenes are the reference: every row reports the
largest difference of any final object or pusher position from it (mm), the 99th percentile,
and for warp the pushes whose buffers overflowed (failed pushes) or whose solver hit its
iteration limit. Each row also gives its ratio to the C engine at the same batch (or at the
largest batch C ran). Prints a table; ``--json PATH`` writes
``{"device", "host_cpus", "rows": [{"engine", "objects", "batch", "env_steps_per_s",
"max_error_mm_vs_c", ...}]}``.

    pip install -e ".[cuda]"
    python benchmarks/gpu_engines.py --objects 20 30 --batch 1024 4096 16384 65536 --json out/gpu_engines.json
"""

from __future__ import annotations

import argparse
import functools
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import pushsort_jax as P
from pushsort_jax import engines
from pushsort_jax import scene as S
from pushsort_jax.pytree import stack
from pushsort_jax.reports import device_name, write_json  # noqa: F401 - the other benchmarks import them from here


def pushes(specs, batch: int):
    """Arrays, states and actions (all 0: the pusher is aimed) of ``batch`` pushes tiled over the scenes."""
    pick = lambda xs: stack([xs[i % len(xs)] for i in range(batch)])
    return (pick([P.scene_arrays(s) for s in specs]), pick([P.initial_state(s) for s in specs]),
            jnp.zeros(batch, jnp.int32))


def run_engine(world, push_fn, specs, batch: int, repeats: int):
    """``(seconds per call [median], compile seconds, (state, info) of the last call)``."""
    fn = jax.jit(jax.vmap(functools.partial(push_fn, world)))
    args = pushes(specs, batch)
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return (float(np.median(times)) if times else compile_s), compile_s, out


def positions(state) -> np.ndarray:
    """``[B, 1 + N, 2]`` pusher and object positions (m)."""
    s = jax.device_get(state)
    return np.concatenate([np.asarray(s.pusher_pose)[:, None, :2], np.asarray(s.object_poses)[..., :2]], 1)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--engines", nargs="+", default=["mujoco", "warp", "mjx"])
    p.add_argument("--objects", type=int, nargs="+", default=[20, 30])
    p.add_argument("--batch", type=int, nargs="+", default=[1024, 4096, 16384, 65536])
    p.add_argument("--scenes", type=int, default=256, help="distinct scenes, tiled to each batch")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--c-max-batch", type=int, default=16384, help="largest batch for the C engine")
    p.add_argument("--mjx-max-batch", type=int, default=4096, help="largest batch for MJX's JAX implementation")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    for name, value in (("--scenes", args.scenes), ("--repeats", args.repeats), *(("--batch", b) for b in args.batch)):
        if value < 1:
            p.error(f"{name} must be at least 1, got {value}")
    resolved = {name: engines.resolve_engine(name) for name in args.engines}  # one clear error if unavailable
    limits = {"mujoco": args.c_max_batch, "mjx": args.mjx_max_batch}
    device = device_name()
    print(f"device: {device}   host CPUs: {os.cpu_count()}   engines: {', '.join(args.engines)}", flush=True)
    rows = []
    for n in args.objects:
        specs = S.sample_aimed_scenes(S.SceneDistribution(num_objects=n, num_classes=2), args.scenes)
        world = P.make_world(specs[0])
        _, c_push = engines.resolve_engine("mujoco")
        _, _, (ref_state, _) = run_engine(world, c_push, specs, args.scenes, 0)
        reference = positions(ref_state)  # [scenes, 1 + N, 2]
        c_rate = {}
        for name in args.engines:
            _, push_fn = resolved[name]
            for batch in sorted(args.batch):
                if batch > limits.get(name, batch):
                    continue
                seconds, compile_s, (state, info) = run_engine(world, push_fn, specs, batch, args.repeats)
                error = np.abs(positions(state) - reference[np.arange(batch) % args.scenes]).max(axis=(1, 2)) * 1e3
                info = jax.device_get(info)
                rate = batch * world.physics.num_substeps / seconds
                if name == "mujoco":
                    c_rate[batch] = rate
                base = c_rate.get(batch, c_rate[max(c_rate)] if c_rate else None)
                row = dict(engine=name, objects=n, batch=batch, env_steps_per_s=rate, pushes_per_s=batch / seconds,
                           seconds_per_call=seconds, compile_s=compile_s,
                           max_error_mm_vs_c=float(error.max()), p99_error_mm_vs_c=float(np.percentile(error, 99)),
                           worst_scene=int(np.argmax(error[:args.scenes])),
                           invalid=int(np.sum(~np.asarray(info.valid))),
                           overflow=int(np.sum(np.asarray(info.overflow))),
                           solver_limit=int(np.sum(np.asarray(info.solver_limit))),
                           ratio_vs_c=None if base is None else rate / base)
                rows.append(row)
                ratio = "" if base is None else f"  {row['ratio_vs_c']:7.2f}x C"
                print(f"{name:7s} {n:3d} objs  batch {batch:6d}: {rate / 1e3:9.1f} k env-steps/s "
                      f"({batch / seconds / 1e3:7.2f} k pushes/s, compile {compile_s:5.1f} s){ratio}  "
                      f"error vs C max {row['max_error_mm_vs_c']:6.2f} mm, p99 {row['p99_error_mm_vs_c']:5.2f} mm "
                      f"(scene {row['worst_scene']})  invalid {row['invalid']}  overflow {row['overflow']}  "
                      f"solver limit {row['solver_limit']}", flush=True)
                if args.json:
                    write_json(args.json, dict(device=device, host_cpus=os.cpu_count(), args=vars(args), rows=rows))


if __name__ == "__main__":
    main()
