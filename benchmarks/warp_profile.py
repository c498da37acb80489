"""Where the time of a Warp-engine push goes: the kernels, the calls that launch them, the JAX around them.

For each batch of B pushes (``--objects`` cubes, one aimed push per world, tiled from ``--scenes``
dense scenes as in `gpu_engines.py`), timed after compilation, median of ``--repeats``:

* ``engine``: the engine as the planner calls it, ``jax.jit(jax.vmap(push))`` (`engines.warp`):
  path check, target pose, the batched simulation, validity; with ``WarpSettings.compact``
  (the default on a GPU) and without (``engine_uncompacted``), so that compaction's own cost (a sort,
  a gather and a ``lax.switch``, whose branch index the host reads) shows on pushes that all
  need simulating.
* ``step_calls``: the simulation alone, `warp.Simulator.simulate_all`: one ``mjx.step`` XLA FFI
  call per substep over the B worlds, in a ``lax.scan``.
* ``graph_per_step`` (GPU only): MuJoCo Warp's own ``step`` on the same worlds, one substep
  captured as a CUDA graph (``wp.ScopedCapture``) and launched once per substep from Python:
  no FFI, no JAX.
* ``graph`` (GPU only): all the push's substeps (mocap targets included) captured as ONE graph,
  launched once: the kernels alone.

So: kernels = ``graph``; per-substep graph launches = ``graph_per_step - graph``; the FFI and
JAX around each step = ``step_calls - graph_per_step``; the engine's JAX around the simulation
= ``engine - step_calls``. Every figure is per push of B worlds; ``fixed_ms`` and ``us_per_world``
fit ``seconds = fixed + B x per_world`` over the batches (least squares), per column.

    python benchmarks/warp_profile.py --batch 1 256 2048 16384 --json out/warp_profile.json

On a CPU (Warp's CPU backend, slow) the graph columns are left out.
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
from pushsort_jax import scene as S
from pushsort_jax import world as world_lib
from pushsort_jax.engines import common, mujoco_c, warp

from gpu_engines import device_name, pushes, write_json


def timed(fn, repeats: int) -> float:
    """Median seconds of ``fn()`` (which blocks until its work is done) after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def engine_inputs(world, specs, batch: int):
    """The batched arguments of `warp.Simulator.simulate_all` for ``batch`` aimed pushes."""
    arrays, states, actions = pushes(specs, batch)
    end = jax.vmap(functools.partial(world_lib.target_pose, world))(states.pusher_pose, actions)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return (f32(arrays.obstacle_poses), f32(arrays.obstacle_half_extents), f32(arrays.friction_scale),
            f32(states.object_poses), f32(states.pusher_pose), f32(end))


def graph_seconds(world, sim: warp.Simulator, inputs, repeats: int) -> tuple[float, float]:
    """``(one graph of every substep, one graph per substep launched S times)`` seconds per push,
    MuJoCo Warp's own ``step`` on the scenes' first states (no obstacles: a profile of the kernels)."""
    import warp as wp
    from mujoco.mjx.third_party import mujoco_warp as mjw

    _, _, _, object_poses, start, end = (np.asarray(x) for x in inputs)
    batch = object_poses.shape[0]
    mjm = mujoco_c.engine_model(world)
    m = mjw.put_model(mjm)
    d = mjw.make_data(mjm, nworld=batch, naconmax=batch * sim.contacts_per_world, njmax=sim.constraints_per_world)
    qpos = np.concatenate([start[:, None], object_poses], 1).reshape(batch, -1)
    path = np.asarray(jax.vmap(lambda s, e: world_lib.pusher_path(s, e, jnp.asarray(sim.fractions)))(
        jnp.asarray(start), jnp.asarray(end)))  # [B, S, 3]
    quat = lambda yaw: np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], -1)
    targets_pos = [wp.array(np.concatenate([path[:, s, None, :2], np.zeros((batch, 1, 1))], -1).astype(np.float32),
                            dtype=wp.vec3) for s in range(path.shape[1])]
    targets_quat = [wp.array(quat(path[:, s, None, 2]).astype(np.float32), dtype=wp.quat) for s in range(path.shape[1])]
    qpos0 = wp.array(qpos.astype(np.float32), dtype=float)

    def reset():
        mjw.reset_data(m, d)
        wp.copy(d.qpos, qpos0)

    def substep(s):
        wp.copy(d.mocap_pos, targets_pos[s])
        wp.copy(d.mocap_quat, targets_quat[s])
        mjw.step(m, d)

    reset()
    substep(0)  # compile the kernels outside any capture
    wp.synchronize()
    with wp.ScopedCapture() as whole:
        reset()
        for s in range(len(targets_pos)):
            substep(s)
    steps = []
    for s in range(len(targets_pos)):
        with wp.ScopedCapture() as one:
            substep(s)
        steps.append(one.graph)
    with wp.ScopedCapture() as first:
        reset()

    def run_whole():
        wp.capture_launch(whole.graph)
        wp.synchronize()

    def run_steps():
        wp.capture_launch(first.graph)
        for g in steps:
            wp.capture_launch(g)
        wp.synchronize()

    return timed(run_whole, repeats), timed(run_steps, repeats)


def fit(batches, seconds) -> tuple[float, float]:
    """``(fixed ms, us per world)`` of ``seconds = fixed + batch x per_world``, least squares."""
    a = np.stack([np.ones(len(batches)), np.asarray(batches, float)], 1)
    (fixed, per_world), *_ = np.linalg.lstsq(a, np.asarray(seconds, float), rcond=None)
    return float(fixed * 1e3), float(per_world * 1e6)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", type=int, default=20)
    p.add_argument("--batch", type=int, nargs="+", default=[1, 256, 2048, 16384])
    p.add_argument("--scenes", type=int, default=64, help="distinct scenes, tiled to each batch")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--json", default=None)
    args = p.parse_args()
    for name, value in (("--scenes", args.scenes), ("--repeats", args.repeats), ("--objects", args.objects),
                        *(("--batch", b) for b in args.batch)):
        if value < 1:
            p.error(f"{name} must be at least 1, got {value}")
    reason = warp.availability()
    if reason:
        p.error(reason)
    gpu = jax.default_backend() == "gpu"
    specs = S.sample_aimed_scenes(S.SceneDistribution(num_objects=args.objects, num_classes=2), args.scenes)
    world = P.make_world(specs[0])
    compacted, uncompacted = warp.make_push(warp.WarpSettings(compact=True)), warp.make_push(warp.WarpSettings(compact=False))
    sim = uncompacted.simulator(world)
    substeps = world.physics.num_substeps
    device = device_name()
    print(f"device: {device}   {args.objects} objects, {substeps} substeps a push, times per push of B worlds", flush=True)
    rows = []
    for batch in sorted(args.batch):
        inputs = engine_inputs(world, specs, batch)
        arrays, states, actions = pushes(specs, batch)
        row = dict(batch=batch, objects=args.objects, substeps=substeps)
        for name, engine in (("engine", compacted), ("engine_uncompacted", uncompacted)):
            fn = jax.jit(jax.vmap(functools.partial(engine, world)))
            row[name] = timed(lambda: jax.block_until_ready(fn(arrays, states, actions)), args.repeats)
        step_calls = jax.jit(sim.simulate_all)
        row["step_calls"] = timed(lambda: jax.block_until_ready(step_calls(*inputs)), args.repeats)
        if gpu:
            row["graph"], row["graph_per_step"] = graph_seconds(world, sim, inputs, args.repeats)
        rows.append(row)
        cols = [c for c in ("engine", "engine_uncompacted", "step_calls", "graph_per_step", "graph") if c in row]
        print(f"B {batch:6d}: " + "  ".join(f"{c} {1e3 * row[c]:8.3f} ms" for c in cols)
              + f"  | {batch * substeps / row['step_calls'] / 1e6:6.3f} M env-steps/s through the FFI", flush=True)
        if args.json:
            write_json(args.json, dict(device=device, host_cpus=os.cpu_count(), args=vars(args), rows=rows))
    summary = {}
    if len(rows) >= 2:
        batches = [r["batch"] for r in rows]
        for c in ("engine", "engine_uncompacted", "step_calls", "graph_per_step", "graph"):
            if c in rows[0]:
                summary[c] = dict(zip(("fixed_ms", "us_per_world"), fit(batches, [r[c] for r in rows])))
        print("fit seconds = fixed + B x per_world: " + "; ".join(
            f"{c} {v['fixed_ms']:.3f} ms + {v['us_per_world']:.4f} us/world" for c, v in summary.items()))
        if gpu:
            big = rows[-1]
            parts = dict(kernels=big["graph"], substep_launches=big["graph_per_step"] - big["graph"],
                         ffi_and_jax_per_step=big["step_calls"] - big["graph_per_step"],
                         engine_jax_around=big["engine_uncompacted"] - big["step_calls"])
            print(f"B {big['batch']}: " + ", ".join(f"{k} {1e3 * v:.3f} ms ({100 * v / big['engine_uncompacted']:.0f}%)"
                                                    for k, v in parts.items()))
            summary["breakdown_at_largest_batch"] = parts
    if args.json:
        write_json(args.json, dict(device=device, host_cpus=os.cpu_count(), args=vars(args), rows=rows,
                                   summary=summary))


if __name__ == "__main__":
    main()
