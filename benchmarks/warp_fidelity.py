"""How far MJX's Warp implementation ends from MuJoCo C after one push, and which solver
setting closes the gap on the worst scenes.

Dense scenes with the pusher aimed at the clump (`scene.sample_aimed_scenes`), one 5 cm push
each, through `engines.warp` and the C engine (the reference, at the default physics), in one
run. For the whole set: max and 99th-percentile position error, and how many pushes hit the
solver's or the line search's iteration limit. Then the ``--worst`` scenes are pushed again
by Warp under each setting of ``--settings`` (PhysicsConfig fields), and by C under the same
setting, so that a change of the physics itself shows apart from Warp's error.

Runs on any device Warp runs on (Warp's CPU backend too, slowly):

    python benchmarks/warp_fidelity.py --objects 20 --scenes 256 --worst 4 \\
        --settings ls_iterations=50 solver_iterations=50 ls_iterations=50,solver_iterations=50 --json out/warp_fidelity.json
"""

from __future__ import annotations

import argparse
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

import pushsort_jax as P
from pushsort_jax import scene as S
from pushsort_jax import world as W
from pushsort_jax.engines import mujoco_c, warp
from pushsort_jax.pytree import stack

from gpu_engines import device_name, positions, write_json


def parse_setting(text: str) -> dict:
    """``"ls_iterations=50,solver_iterations=50"`` -> ``{"ls_iterations": 50, ...}`` (PhysicsConfig fields)."""
    fields = {f.name: f.type for f in dataclasses.fields(W.PhysicsConfig)}
    out = {}
    for item in text.split(","):
        name, _, value = item.partition("=")
        if name not in fields:
            raise SystemExit(f"--settings: {name!r} is not a PhysicsConfig field ({', '.join(fields)})")
        out[name] = type(getattr(W.PhysicsConfig(), name))(value)
    return out


def run(world, push_fn, specs):
    """Final positions ``[B, 1 + N, 2]`` and PushInfo of the aimed push of every scene."""
    args = (stack([P.scene_arrays(s) for s in specs]), stack([P.initial_state(s) for s in specs]),
            jnp.zeros(len(specs), jnp.int32))
    new, info = jax.device_get(jax.jit(jax.vmap(functools.partial(push_fn, world)))(*args))
    return positions(new), info


def error_mm(a, b) -> np.ndarray:
    return np.abs(a - b).max(axis=(1, 2)) * 1e3


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", type=int, default=20)
    p.add_argument("--scenes", type=int, default=256)
    p.add_argument("--worst", type=int, default=4)
    p.add_argument("--settings", nargs="*", default=["ls_iterations=50", "solver_iterations=50"])
    p.add_argument("--json", default=None)
    args = p.parse_args()
    settings = [parse_setting(s) for s in args.settings]
    specs = S.sample_aimed_scenes(S.SceneDistribution(num_objects=args.objects, num_classes=2), args.scenes)
    layout = W.Layout.of(specs[0])
    base = W.PhysicsConfig()
    world = W.make_world(layout, base)
    reference, _ = run(world, mujoco_c.push, specs)
    ours, info = run(world, warp.push, specs)
    err = error_mm(ours, reference)
    worst = [int(i) for i in np.argsort(-err)[:args.worst]]
    print(f"device: {device_name()}   {args.objects} objects, {args.scenes} aimed pushes, default physics")
    print(f"warp vs C: max {err.max():.2f} mm, p99 {np.percentile(err, 99):.2f} mm, median {np.median(err):.3f} mm; "
          f"solver limit reached in {int(np.sum(info.solver_limit))} pushes, overflow {int(np.sum(info.overflow))}")
    limited = np.asarray(info.solver_limit)
    if limited.any() and (~limited).any():
        print(f"  error where the limit was reached: max {err[limited].max():.2f} mm; elsewhere max {err[~limited].max():.2f} mm")
    print(f"worst scenes: {worst} ({', '.join(f'{err[i]:.2f}' for i in worst)} mm)")
    rows = [dict(setting="default", scenes=worst, warp_error_mm=[float(err[i]) for i in worst],
                 c_change_mm=[0.0] * len(worst), solver_limit=[bool(limited[i]) for i in worst])]
    worst_specs = [specs[i] for i in worst]
    for setting in settings:
        w = W.make_world(layout, dataclasses.replace(base, **setting))
        c_new, _ = run(w, mujoco_c.push, worst_specs)
        w_new, w_info = run(w, warp.push, worst_specs)
        row = dict(setting=setting, scenes=worst, warp_error_mm=error_mm(w_new, reference[worst]).tolist(),
                   warp_vs_c_same_setting_mm=error_mm(w_new, c_new).tolist(),
                   c_change_mm=error_mm(c_new, reference[worst]).tolist(),
                   solver_limit=np.asarray(w_info.solver_limit).tolist())
        rows.append(row)
        print(f"{setting}: warp vs C(default) {', '.join(f'{e:.2f}' for e in row['warp_error_mm'])} mm | "
              f"warp vs C(same) {', '.join(f'{e:.2f}' for e in row['warp_vs_c_same_setting_mm'])} mm | "
              f"C moved by the setting {', '.join(f'{e:.2f}' for e in row['c_change_mm'])} mm | "
              f"limit {row['solver_limit']}", flush=True)
    if args.json:
        write_json(args.json, dict(device=device_name(), objects=args.objects, scenes=args.scenes,
                                   max_error_mm=float(err.max()), p99_error_mm=float(np.percentile(err, 99)),
                                   solver_limit=int(np.sum(limited)), overflow=int(np.sum(info.overflow)),
                                   errors_mm=err.tolist(), rows=rows))


if __name__ == "__main__":
    main()
