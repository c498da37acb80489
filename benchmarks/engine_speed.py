"""Throughput of the two engines of `push` on this host: MuJoCo C (thread pool) against MJX.

For each object count, on the same aimed scenes (`scene.aim_pusher`, so every push makes
real contacts) and the same physics, in one run:

* ``c_jit``: `engines.mujoco_c.push` under ``jax.jit(jax.vmap(...))``, i.e. what the planner
  sees: path check, target pose and validity in XLA, one ``buffer_callback`` per batch (`engines.common.host_simulate`) that
  steps every push with ``mujoco.rollout`` on ``--threads`` C threads;
* ``c_raw``: the same pushes through `Simulator.simulate` alone (host numpy in and out), so
  the cost of the callback path (XLA around it, marshalling, model lookup) is visible;
* ``c_raw_1thread``: the raw call on one thread, for the pool's scaling;
* ``mjx``: `engines.mjx.push` under ``jax.jit(jax.vmap(...))`` at a small batch (it is slow on CPU).

The three C variants are timed in interleaved rounds (median, and best in brackets), so that
noise from the host hits them alike; MJX is timed after them. Prints env-steps/s and
pushes/s with the ratios, and the load average before each object count (other processes on
the host slow the C pool down). ``--json PATH`` writes the figures.

    python benchmarks/engine_speed.py --objects 20 30 --c-batch 16 256 2048 --mjx-batch 16 --json out/engines.json
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import pushsort_jax as P
from pushsort_jax.pytree import stack
from pushsort_jax import world as W
from pushsort_jax.engines import mjx, mujoco_c

from transition_speed import aimed_scenes, device_name


def _batch(specs, batch: int):
    """Arrays, states and actions (all 0, aimed) of ``batch`` pushes cycling over the scenes."""
    pick = lambda xs: stack([xs[i % len(xs)] for i in range(batch)])
    return (pick([P.scene_arrays(s) for s in specs]), pick([P.initial_state(s) for s in specs]),
            jnp.zeros(batch, jnp.int32))


def _rates(world, batch: int, seconds: list[float]) -> dict:
    """Rates of the median call; ``best_*`` of the fastest (the least disturbed by the host)."""
    median, best = float(np.median(seconds)), min(seconds)
    steps = batch * world.physics.num_substeps
    return dict(seconds_per_batch=median, pushes_per_s=batch / median, env_steps_per_s=steps / median,
                best_pushes_per_s=batch / best, best_env_steps_per_s=steps / best, calls=len(seconds))


def _timed(call) -> float:
    t0 = time.perf_counter()
    call()
    return time.perf_counter() - t0


def jit_call(world, push, specs, batch: int):
    """``jax.jit(jax.vmap(push))`` on ``batch`` aimed pushes, compiled: ``(call, compile_s)``."""
    fn = jax.jit(jax.vmap(functools.partial(push, world)))
    args = _batch(specs, batch)
    call = lambda: jax.block_until_ready(fn(*args))
    return call, _timed(call)


def raw_call(world, specs, batch: int, threads: int):
    """`Simulator.simulate` on the same pushes, host numpy in and out: ``(call, simulator)``."""
    sim = mujoco_c.Simulator(world, nthread=threads)
    arrays = [P.scene_arrays(s) for s in specs]
    f32 = lambda x: np.asarray(x, np.float32)
    models = [sim.model_for(f32(a.obstacle_poses), f32(a.obstacle_half_extents), f32(a.friction_scale)) for a in arrays]
    pick = lambda xs: [xs[i % len(xs)] for i in range(batch)]
    objects = np.stack(pick([s.object_poses.astype(np.float32) for s in specs]))
    start = np.stack(pick([np.asarray(s.pusher.pose, np.float32) for s in specs]))
    end = np.stack(pick([np.asarray(W.target_pose(world, jnp.asarray(s.pusher.pose, jnp.float32), 0)) for s in specs]))
    models = pick(models)
    call = lambda: sim.simulate(models, objects, start, end)
    call()  # allocate the trajectory buffers, warm the pool
    return call, sim


def bench_c(world, specs, batch: int, rounds: int, threads: int) -> dict:
    """The C engine three ways, timed in interleaved rounds so that host noise hits all alike."""
    jit, compile_s = jit_call(world, mujoco_c.make_push(nthread=threads), specs, batch)
    raw, sim = raw_call(world, specs, batch, threads)
    raw_one, sim_one = raw_call(world, specs, batch, 1)
    seconds = {"c_jit": [], "c_raw": [], "c_raw_1thread": []}
    for _ in range(rounds):
        for name, call in (("c_jit", jit), ("c_raw", raw), ("c_raw_1thread", raw_one)):
            seconds[name].append(_timed(call))
    sim.close()
    sim_one.close()
    out = {name: _rates(world, batch, s) for name, s in seconds.items()}
    out["c_jit"]["compile_s"] = compile_s
    out["c_raw"]["threads"] = threads
    return out


def bench_models(world, specs, repeats: int = 20) -> dict:
    """Cost of a trial model: a fresh copy (`mujoco_c.trial_model`) against a cache hit."""
    sim = mujoco_c.Simulator(world, nthread=1)
    arrays = P.scene_arrays(specs[0])
    t0 = time.perf_counter()
    for _ in range(repeats):
        mujoco_c.trial_model(world, arrays, sim.base_model)
    copy_s = (time.perf_counter() - t0) / repeats
    f32 = lambda x: np.asarray(x, np.float32)
    key = (f32(arrays.obstacle_poses), f32(arrays.obstacle_half_extents), f32(arrays.friction_scale))
    sim.model_for(*key)
    t0 = time.perf_counter()
    for _ in range(100 * repeats):
        sim.model_for(*key)
    lookup_s = (time.perf_counter() - t0) / (100 * repeats)
    sim.close()
    return dict(model_copy_ms=1e3 * copy_s, model_lookup_us=1e6 * lookup_s)


def _line(label: str, r: dict) -> str:
    return (f"  {label:<22s} {r['env_steps_per_s']:8.0f} ({r['best_env_steps_per_s']:6.0f}) env-steps/s "
            f"{r['pushes_per_s']:8.1f} ({r['best_pushes_per_s']:6.1f}) pushes/s")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", type=int, nargs="+", default=[20, 30])
    p.add_argument("--c-batch", type=int, nargs="+", default=[16, 256, 2048], help="C-engine batch sizes")
    p.add_argument("--mjx-batch", type=int, default=16, help="MJX batch size (0: skip MJX)")
    p.add_argument("--rounds", type=int, default=5, help="timed calls of each C-engine variant")
    p.add_argument("--mjx-repeats", type=int, default=1, help="timed calls of MJX")
    p.add_argument("--threads", type=int, default=os.cpu_count())
    p.add_argument("--json", default=None, help="also write the figures to this JSON file")
    args = p.parse_args()
    physics = P.PhysicsConfig()
    device = device_name()
    print(f"device: {device}   jax {jax.__version__} ({jax.default_backend()})   mujoco {mujoco.__version__}   "
          f"C threads {args.threads}\nphysics {physics}")
    rows = []
    for n in args.objects:
        specs = aimed_scenes(n, 8)
        world = P.make_world(specs[0], physics)
        engine = mujoco_c.make_push(nthread=args.threads)
        row = dict(objects=n, load_average=os.getloadavg()[0], c=[])
        row.update(bench_models(world, specs))
        print(f"objects {n} (load average {row['load_average']:.2f}); trial model: copy {row['model_copy_ms']:.2f} ms, "
              f"cache hit {row['model_lookup_us']:.1f} us", flush=True)
        for b in args.c_batch:
            entry = dict(batch=b, **bench_c(world, specs, b, args.rounds, args.threads))
            jit_r, raw_r, one_r = entry["c_jit"], entry["c_raw"], entry["c_raw_1thread"]
            entry["ratio_jit_over_raw"] = jit_r["env_steps_per_s"] / raw_r["env_steps_per_s"]
            entry["ratio_threads"] = raw_r["env_steps_per_s"] / one_r["env_steps_per_s"]
            row["c"].append(entry)
            print(f" C engine, batch {b} (median of {args.rounds} interleaved rounds; best in brackets)", flush=True)
            print(_line("jit + buffer_callback", jit_r) + f"   (compile {jit_r['compile_s']:.1f}s)")
            print(_line(f"raw rollout {args.threads} thr", raw_r) + f"   jit/raw {entry['ratio_jit_over_raw']:.3f}")
            print(_line("raw rollout 1 thr", one_r) + f"   {args.threads} thr/1 thr {entry['ratio_threads']:.2f}", flush=True)
        if args.mjx_batch:
            call, compile_s = jit_call(world, mjx.push, specs, args.mjx_batch)
            mjx_r = dict(_rates(world, args.mjx_batch, [_timed(call) for _ in range(args.mjx_repeats)]), compile_s=compile_s)
            row["mjx"] = dict(batch=args.mjx_batch, **mjx_r)
            best = max(row["c"], key=lambda e: e["c_jit"]["env_steps_per_s"])
            same = next((e for e in row["c"] if e["batch"] == args.mjx_batch), None)
            row["ratio_c_jit_over_mjx"] = best["c_jit"]["env_steps_per_s"] / mjx_r["env_steps_per_s"]
            if same is not None:
                row["ratio_c_jit_over_mjx_same_batch"] = same["c_jit"]["env_steps_per_s"] / mjx_r["env_steps_per_s"]
            print(f" MJX, batch {args.mjx_batch}")
            print(_line("jit", mjx_r) + f"   (compile {mjx_r['compile_s']:.0f}s)")
            print(f" C (jit, batch {best['batch']}) / MJX: {row['ratio_c_jit_over_mjx']:.0f}x"
                  + (f"   at batch {args.mjx_batch}: {row['ratio_c_jit_over_mjx_same_batch']:.0f}x" if same else ""), flush=True)
        rows.append(row)
        if args.json:  # after every row, so that a run cut short keeps what it measured
            os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
            with open(args.json, "w") as f:
                json.dump(dict(device=device, jax=jax.__version__, mujoco=mujoco.__version__,
                               threads=args.threads, physics=str(physics), rows=rows), f, indent=1)


if __name__ == "__main__":
    main()
