"""What each physics setting costs in accuracy and buys in speed (MuJoCo C, same MJCF as MJX).

For dense random scenes, every variant replays the same action sequence (first aim at the
clump, then random pushes) and is compared against a converged reference of the default
model (timestep 1 ms, 5x the substeps, 50 solver iterations). Per variant it prints: its
substeps per push, pushes that diverged, the worst final penetration, the median and
95th-percentile object-position error against the reference after each push (the reference
replays from the variant's own pre-push state, so errors do not compound), single-thread
milliseconds per push, the speedup over the default in the same run, and the gate for
a new default (`passes_gate`).

    python studies/physics_fidelity/physics_tuning.py --objects 20 --scenes 8 --pushes 20 --json out/tuning.json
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
    # Fewer substeps at the same timestep: a faster pusher, or less settling.
    "settle_steps=2": dict(settle_steps=2),
    "settle_steps=0": dict(settle_steps=0),
    "push_steps=20,settle_steps=2": dict(push_steps=20, settle_steps=2),
    "push_steps=16,settle_steps=2": dict(push_steps=16, settle_steps=2),
    "push_steps=12,settle_steps=2": dict(push_steps=12, settle_steps=2),
    # Fewer substeps at a longer timestep, the pusher's speed unchanged (contacts soften with
    # it: their time constant is a multiple of the timestep).
    "timestep=0.0075,push_steps=16,settle_steps=3": dict(timestep=0.0075, push_steps=16, settle_steps=3),
    "timestep=0.01,push_steps=12,settle_steps=2": dict(timestep=0.01, push_steps=12, settle_steps=2),
    # Cheaper solver iterations.
    "ls_iterations=10": dict(ls_iterations=10),
    "ls_iterations=6": dict(ls_iterations=6),
    "solver_iterations=10": dict(solver_iterations=10, ls_iterations=10),
    "cone=elliptic": dict(cone="elliptic"),
    "condim=1": dict(condim=1),
    # Against the rare spin-up of an object's yaw in a jam (a diverged push).
    "hinge_armature_ratio=30": dict(hinge_armature_ratio=30.0),
    "contact_timeconst=3": dict(contact_timeconst=3.0),
    "ls_iterations=6,cone=elliptic": dict(ls_iterations=6, cone="elliptic"),
    # Ground friction as viscous damping instead of frictionloss rows (`ground_damping`).
    "ground=damping": dict(),
    # Ground friction as Coulomb's (studies/physics_fidelity/): hard friction rows (no creep), and an octagon of
    # directions instead of the square of the slide joints.
    "ground_friction_hard=True": dict(ground_friction_hard=True),
    "ground_friction_hard=True,ground_friction_directions=4": dict(ground_friction_hard=True,
                                                                   ground_friction_directions=4),
    "ground_friction_hard=True,hinge_armature_ratio=1": dict(ground_friction_hard=True, hinge_armature_ratio=1.0),
    "ground_friction_hard=True,contact_friction=0.8": dict(ground_friction_hard=True, contact_friction=0.8),
}
REFERENCE = dict(timestep=0.001, push_steps=120, settle_steps=20, solver_iterations=50, ls_iterations=50)


def action_plan(spec, count, rng):
    return [0] * 3 + [int(a) for a in rng.integers(0, P.NUM_ACTIONS, count - 3)]


def ground_damping(world, m):
    """``m`` with its objects' ground friction turned into viscous damping: the damping that
    gives the frictionloss force at the pusher's mean speed (5 cm over the push),
    c = m * ground_friction / v. It removes the 3 frictionloss rows per object from the
    solver; a slower object is braked less than by Coulomb friction."""
    p = world.physics
    speed = W.PUSH_DISTANCE / (p.push_steps * p.timestep)
    objects = slice(3, m.nv)  # the pusher's 3 dofs come first
    m.dof_damping[objects] += m.dof_frictionloss[objects] / speed
    m.dof_frictionloss[objects] = 0.0
    return m


MODEL_EDITS = {"ground=damping": ground_damping}
"""Variants whose C model is edited after compilation (not a PhysicsConfig field)."""


def replay(spec, physics, actions, reference_world=None, edit=None):
    world = P.make_world(spec, physics)
    arrays = P.scene_arrays(spec)
    m = mujoco_c.mj_model_for(world, arrays)
    if edit is not None:
        m = edit(world, m)
    d = mujoco.MjData(m)
    if reference_world is not None:
        rm = mujoco_c.mj_model_for(reference_world, arrays)
        rd = mujoco.MjData(rm)
    poses = spec.object_poses.astype(np.float64)
    pusher = np.asarray(spec.pusher.pose, np.float64)
    diverged, pens, errors, inputs = 0, [], [], []
    for a in actions:
        if bool(W.path_blocked(world, arrays, jnp.asarray(pusher, jnp.float32), a)):
            continue
        end = np.asarray(W.target_pose(world, jnp.asarray(pusher, jnp.float32), a), np.float64)
        inputs.append((poses, pusher, end))
        out, _, pen, speed = mujoco_c.simulate_c(world, m, d, poses, pusher, end)
        if not np.all(np.isfinite(out)) or speed > physics.divergence_speed:
            diverged += 1
            continue
        if reference_world is not None:
            ref, _, _, _ = mujoco_c.simulate_c(reference_world, rm, rd, poses, pusher, end)
            errors.append(np.abs(out[1:, :2] - ref[1:, :2]).max())
        pens.append(pen)
        pusher, poses = out[0], out[1:]
    return dict(diverged=diverged, pushes=len(inputs), penetrations=pens, errors=errors,
                timing=(world, m, d, inputs))


def seconds_for(timing):
    """Seconds to simulate the recorded pushes again (single thread, the same model and data)."""
    world, m, d, inputs = timing
    t0 = time.perf_counter()
    for poses, pusher, end in inputs:
        mujoco_c.simulate_c(world, m, d, poses, pusher, end)
    return time.perf_counter() - t0


def passes_gate(row, default):
    """The gate for a new default: no diverged push, final penetration under 1 mm, and
    the error against the converged reference no worse than the default's (median and p95)."""
    return (row["diverged"] == 0 and row["penetration_max_mm"] < 1.0
            and row["error_p50_mm"] <= default["error_p50_mm"] and row["error_p95_mm"] <= default["error_p95_mm"])


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", type=int, default=20)
    p.add_argument("--scenes", type=int, default=8)
    p.add_argument("--pushes", type=int, default=20)
    p.add_argument("--rounds", type=int, default=3,
                   help="timing rounds, variants interleaved in each; the fastest round counts")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS), metavar="VARIANT",
                   help="which rows (default: all; 'default' always runs first, as the baseline)")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    names = ["default"] + [n for n in args.variants if n != "default"]
    dist = S.SceneDistribution(num_objects=args.objects, num_classes=2, num_obstacles=1)
    rng = np.random.default_rng(0)
    specs = S.sample_aimed_scenes(dist, args.scenes)
    plans = [action_plan(s, args.pushes, rng) for s in specs]
    device = f"CPU, {os.cpu_count()} cores, MuJoCo C single thread"
    print(f"device: {device}; {args.scenes} scenes x {args.pushes} pushes, {args.objects} objects")
    print(f"{'variant':46s} {'substeps':>8s} {'diverged':>9s} {'pen max mm':>10s} {'err p50 mm':>10s} {'err p95 mm':>10s} "
          f"{'ms/push':>8s} {'speedup':>7s} {'gate':>5s}")
    rows = {}
    # One reference for all: the default physical model with converged numerics, so that a
    # variant's error is what the variant changes, physical (condim, ground) or numerical (steps).
    ref_world = P.make_world(specs[0], P.PhysicsConfig(**REFERENCE))
    results = {}
    for name in names:
        physics = P.PhysicsConfig(**VARIANTS[name])
        edit = MODEL_EDITS.get(name)
        results[name] = (physics, [replay(s, physics, plan, ref_world, edit) for s, plan in zip(specs, plans)])
    # Timing after the accuracy pass, the variants interleaved round by round, so that a
    # change of machine load or clock biases no variant against another.
    seconds = {name: math.inf for name in names}
    for _ in range(args.rounds):
        for name in names:
            seconds[name] = min(seconds[name], sum(seconds_for(r["timing"]) for r in results[name][1]))
    for name in names:
        physics, rs = results[name]
        pens = np.concatenate([r["penetrations"] for r in rs]) * 1000
        errs = np.concatenate([r["errors"] for r in rs]) * 1000
        pushes = sum(r["pushes"] for r in rs)
        row = dict(
            substeps=physics.num_substeps, diverged=sum(r["diverged"] for r in rs), pushes=pushes,
            penetration_max_mm=float(pens.max()) if pens.size else float("nan"),
            error_p50_mm=float(np.percentile(errs, 50)) if errs.size else float("nan"),
            error_p95_mm=float(np.percentile(errs, 95)) if errs.size else float("nan"),
            error_max_mm=float(errs.max()) if errs.size else float("nan"),
            ms_per_push=1000 * seconds[name] / pushes,
            steps_per_s=pushes * physics.num_substeps / seconds[name],
        )
        row["speedup_vs_default"] = rows["default"]["ms_per_push"] / row["ms_per_push"] if rows else 1.0
        row["passes_gate"] = passes_gate(row, rows.get("default", row))
        rows[name] = row
        print(f"{name:46s} {row['substeps']:8d} {row['diverged']:4d}/{row['pushes']:<4d} {row['penetration_max_mm']:10.2f} "
              f"{row['error_p50_mm']:10.2f} {row['error_p95_mm']:10.2f} {row['ms_per_push']:8.2f} "
              f"{row['speedup_vs_default']:6.2f}x {'yes' if row['passes_gate'] else 'no':>5s}", flush=True)
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(dict(device=device, scenes=args.scenes, pushes=args.pushes, objects=args.objects, rounds=args.rounds,
                           reference=REFERENCE, rows=rows), f, indent=1)


if __name__ == "__main__":
    main()
