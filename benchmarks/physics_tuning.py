"""What each physics setting costs in accuracy and buys in speed (MuJoCo C, same MJCF as MJX).

For dense random scenes, every variant replays the same action sequence (first aim at the
clump, then random pushes) and is compared against a converged reference of the default
model (timestep 1 ms, 5x the substeps, 50 solver iterations). Per variant it prints: pushes that diverged, the
worst final penetration, the median and 95th-percentile object-position error against the
reference after each push (the reference replays from the variant's own pre-push state, so
errors do not compound), and single-thread steps/s and pushes/s.

    python benchmarks/physics_tuning.py --objects 20 --scenes 4 --pushes 15 --json out/tuning.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import time

import jax.numpy as jnp
import mujoco
import numpy as np

import pushsort_jax as P
from pushsort_jax import scene as S
from pushsort_jax import world as W
from pushsort_jax.engines import mujoco_c

VARIANTS = {
    "default": {},
    "solver_iterations=6": dict(solver_iterations=6, ls_iterations=6),
    "solver_iterations=10": dict(solver_iterations=10, ls_iterations=10),
    "ls_iterations=6": dict(ls_iterations=6),
    "condim=1": dict(condim=1),
    "push_steps=12": dict(push_steps=12),
    "push_steps=16": dict(push_steps=16),
    "timestep=0.01,push_steps=8": dict(timestep=0.01, push_steps=8),
    "timestep=0.0025,push_steps=32": dict(timestep=0.0025, push_steps=32, settle_steps=8),
    "hinge_armature_ratio=0": dict(hinge_armature_ratio=0.0),
}
REFERENCE = dict(timestep=0.001, push_steps=120, settle_steps=20, solver_iterations=50, ls_iterations=50)


def action_plan(spec, count, rng):
    return [0] * 3 + [int(a) for a in rng.integers(0, P.NUM_ACTIONS, count - 3)]


def replay(spec, physics, actions, reference_world=None):
    world = P.make_world(spec, physics)
    arrays = P.scene_arrays(spec)
    m = mujoco_c.mj_model_for(world, arrays)
    d = mujoco.MjData(m)
    if reference_world is not None:
        rm = mujoco_c.mj_model_for(reference_world, arrays)
        rd = mujoco.MjData(rm)
    poses = spec.object_poses.astype(np.float64)
    pusher = np.asarray(spec.pusher.pose, np.float64)
    diverged, pens, errors, steps, seconds, pushes = 0, [], [], 0, 0.0, 0
    for a in actions:
        if bool(W.path_blocked(world, arrays, jnp.asarray(pusher, jnp.float32), a)):
            continue
        end = np.asarray(W.target_pose(world, jnp.asarray(pusher, jnp.float32), a), np.float64)
        t0 = time.perf_counter()
        out, _, pen, speed = mujoco_c.simulate_c(world, m, d, poses, pusher, end)
        seconds += time.perf_counter() - t0
        steps += physics.num_substeps
        pushes += 1
        if not np.all(np.isfinite(out)) or speed > physics.divergence_speed:
            diverged += 1
            continue
        if reference_world is not None:
            ref, _, _, _ = mujoco_c.simulate_c(reference_world, rm, rd, poses, pusher, end)
            errors.append(np.abs(out[1:, :2] - ref[1:, :2]).max())
        pens.append(pen)
        pusher, poses = out[0], out[1:]
    return dict(diverged=diverged, pushes=pushes, penetrations=pens, errors=errors,
                steps_per_s=steps / seconds, pushes_per_s=pushes / seconds)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", type=int, default=20)
    p.add_argument("--scenes", type=int, default=4)
    p.add_argument("--pushes", type=int, default=15)
    p.add_argument("--json", default=None)
    args = p.parse_args()
    dist = S.SceneDistribution(num_objects=args.objects, num_classes=2, num_obstacles=1)
    rng = np.random.default_rng(0)
    specs = S.sample_aimed_scenes(dist, args.scenes)
    plans = [action_plan(s, args.pushes, rng) for s in specs]
    print(f"device: CPU, {os.cpu_count()} cores, MuJoCo C single thread; {args.scenes} scenes x {args.pushes} pushes, {args.objects} objects")
    print(f"{'variant':32s} {'diverged':>9s} {'pen max mm':>10s} {'err p50 mm':>10s} {'err p95 mm':>10s} {'steps/s':>9s} {'pushes/s':>9s}")
    rows = {}
    # One reference for all: the default physical model with converged numerics, so that a
    # variant's error is what the variant changes, physical (condim) or numerical (steps).
    ref_world = P.make_world(specs[0], P.PhysicsConfig(**REFERENCE))
    for name, kw in VARIANTS.items():
        physics = P.PhysicsConfig(**kw)
        rs = [replay(s, physics, plan, ref_world) for s, plan in zip(specs, plans)]
        pens = np.concatenate([r["penetrations"] for r in rs]) * 1000
        errs = np.concatenate([r["errors"] for r in rs]) * 1000
        row = dict(
            diverged=sum(r["diverged"] for r in rs), pushes=sum(r["pushes"] for r in rs),
            penetration_max_mm=float(pens.max()) if pens.size else float("nan"),
            error_p50_mm=float(np.percentile(errs, 50)) if errs.size else float("nan"),
            error_p95_mm=float(np.percentile(errs, 95)) if errs.size else float("nan"),
            steps_per_s=float(np.mean([r["steps_per_s"] for r in rs])),
            pushes_per_s=float(np.mean([r["pushes_per_s"] for r in rs])),
        )
        rows[name] = row
        print(f"{name:32s} {row['diverged']:4d}/{row['pushes']:<4d} {row['penetration_max_mm']:10.2f} {row['error_p50_mm']:10.2f} "
              f"{row['error_p95_mm']:10.2f} {row['steps_per_s']:9.0f} {row['pushes_per_s']:9.0f}", flush=True)
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(dict(device=f"CPU, {os.cpu_count()} cores", reference=REFERENCE, rows=rows), f, indent=1)


if __name__ == "__main__":
    main()
