"""Throughput of the batched push transition: MJX against MuJoCo's C engine, same MJCF.

Prints env-steps/s and pushes/s of `jax.jit(jax.vmap(push))` for each object count and
batch size, and in the same run the same pushes through MuJoCo C: a single-thread
`mj_step` loop and `mujoco.rollout` on a thread pool. Every push is aimed at the clump
(`scene.aim_pusher`), so contacts are real. Ratios are MJX over each baseline.

    python benchmarks/transition_speed.py --objects 20 30 --batch 1 16 64 --json out/speed.json
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout

import pushsort_jax as P
from pushsort_jax.pytree import stack
from pushsort_jax import scene as S
from pushsort_jax import world as W
from pushsort_jax.engines import common, mjx, mujoco_c


def device_name() -> str:
    d = jax.devices()[0]
    if d.platform == "cpu":
        return f"CPU, {os.cpu_count()} cores ({platform.processor() or platform.machine()})"
    return getattr(d, "device_kind", str(d))


def aimed_scenes(num_objects: int, count: int) -> list:
    return S.sample_aimed_scenes(S.SceneDistribution(num_objects=num_objects, num_classes=2), count)


def bench_mjx(world, specs, batch: int, repeats: int) -> dict:
    arrays = [P.scene_arrays(s) for s in specs]
    states = [P.initial_state(s) for s in specs]
    pick = lambda xs: stack([xs[i % len(xs)] for i in range(batch)])
    a, s = pick(arrays), pick(states)
    actions = jnp.zeros(batch, jnp.int32)
    fn = jax.jit(jax.vmap(functools.partial(mjx.push, world)))
    t0 = time.perf_counter()
    jax.block_until_ready(fn(a, s, actions))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(repeats):
        out = fn(a, s, actions)
    jax.block_until_ready(out)
    dt = (time.perf_counter() - t0) / repeats
    return dict(seconds_per_batch=dt, pushes_per_s=batch / dt,
                env_steps_per_s=batch * world.physics.num_substeps / dt, compile_s=compile_s)


def _controls(world, spec) -> np.ndarray:
    """Mocap pos+quat per substep for action 0 from the scene's pusher pose: [nstep, 7]."""
    start = np.asarray(spec.pusher.pose, np.float64)
    end = np.asarray(W.target_pose(world, jnp.asarray(start, jnp.float32), 0), np.float64)
    return common.host_mocap_controls(common.substep_fractions(world.physics), start[None], end[None])[0]


def bench_c(world, specs, batch: int, threads: int) -> dict:
    models = [mujoco_c.mj_model_for(world, P.scene_arrays(s)) for s in specs]
    data = mujoco.MjData(models[0])
    ends = [np.asarray(W.target_pose(world, jnp.asarray(s.pusher.pose, jnp.float32), 0), np.float64) for s in specs]
    # Single thread: the plain mj_step loop of `mujoco_c.simulate_c`.
    t0 = time.perf_counter()
    for i in range(batch):
        spec = specs[i % len(specs)]
        start = np.asarray(spec.pusher.pose, np.float64)
        mujoco_c.simulate_c(world, models[i % len(specs)], data, spec.object_poses, start, ends[i % len(specs)])
    single = time.perf_counter() - t0
    # Thread pool: mujoco.rollout with the mocap target as the open-loop control.
    spec_bits = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate = mujoco.mj_stateSize(models[0], spec_bits)
    init, ctrl, mlist = [], [], []
    for i in range(batch):
        spec, m = specs[i % len(specs)], models[i % len(specs)]
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(common.state_to_qpos(P.initial_state(spec)))
        d.mocap_pos[0] = (spec.pusher.pose[0], spec.pusher.pose[1], 0.0)
        d.mocap_quat[0] = (np.cos(spec.pusher.pose[2] / 2), 0, 0, np.sin(spec.pusher.pose[2] / 2))
        s = np.empty(nstate)
        mujoco.mj_getState(m, d, s, spec_bits)
        init.append(s)
        ctrl.append(_controls(world, spec))
        mlist.append(m)
    datas = [mujoco.MjData(models[0]) for _ in range(threads)]
    control_spec = mujoco.mjtState.mjSTATE_MOCAP_POS | mujoco.mjtState.mjSTATE_MOCAP_QUAT
    init, ctrl = np.array(init), np.array(ctrl)
    rollout.rollout(mlist, datas, init, ctrl, control_spec=control_spec)  # warm the pool
    t0 = time.perf_counter()
    rollout.rollout(mlist, datas, init, ctrl, control_spec=control_spec)
    pooled = time.perf_counter() - t0
    steps = batch * world.physics.num_substeps
    return dict(single_env_steps_per_s=steps / single, single_pushes_per_s=batch / single,
                rollout_env_steps_per_s=steps / pooled, rollout_pushes_per_s=batch / pooled, threads=threads)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", type=int, nargs="+", default=[20, 30])
    p.add_argument("--batch", type=int, nargs="+", default=[1, 4, 16, 64])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=os.cpu_count())
    p.add_argument("--max-geom-pairs", type=int, default=None)
    p.add_argument("--max-contact-points", type=int, default=None)
    p.add_argument("--json", default=None, help="also write the figures to this JSON file")
    args = p.parse_args()
    physics = P.PhysicsConfig(max_geom_pairs=args.max_geom_pairs, max_contact_points=args.max_contact_points)
    device = device_name()
    print(f"device: {device}   jax {jax.__version__}   mujoco {mujoco.__version__}   physics {physics}")
    rows = []
    for n in args.objects:
        specs = aimed_scenes(n, 8)
        world = P.make_world(specs[0], physics)
        for b in args.batch:
            mjx_r = bench_mjx(world, specs, b, args.repeats)
            c_r = bench_c(world, specs, b, args.threads)
            row = dict(objects=n, batch=b, **{f"mjx_{k}": v for k, v in mjx_r.items()}, **{f"c_{k}": v for k, v in c_r.items()})
            row["ratio_mjx_over_c_single"] = mjx_r["env_steps_per_s"] / c_r["single_env_steps_per_s"]
            row["ratio_mjx_over_c_rollout"] = mjx_r["env_steps_per_s"] / c_r["rollout_env_steps_per_s"]
            rows.append(row)
            print(f"objects {n:2d} batch {b:5d} | MJX {mjx_r['env_steps_per_s']:10.0f} env-steps/s {mjx_r['pushes_per_s']:9.1f} pushes/s "
                  f"(compile {mjx_r['compile_s']:.0f}s) | C 1 thread {c_r['single_env_steps_per_s']:8.0f} | "
                  f"C rollout {args.threads} thr {c_r['rollout_env_steps_per_s']:8.0f} | "
                  f"MJX/C1 {row['ratio_mjx_over_c_single']:.3f}  MJX/Crollout {row['ratio_mjx_over_c_rollout']:.3f}", flush=True)
            if args.json:  # after every row, so that a run cut short keeps what it measured
                os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
                with open(args.json, "w") as f:
                    json.dump(dict(device=device, jax=jax.__version__, mujoco=mujoco.__version__,
                                   physics=str(physics), rows=rows), f, indent=1)


if __name__ == "__main__":
    main()
