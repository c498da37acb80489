"""Throughput and accuracy of every engine of `push` on the same pushes, with MuJoCo C as baseline.

For each object count: ``--scenes`` dense scenes with the pusher aimed at the clump
(`scene.sample_aimed_scenes`), each making one 5 cm push on the default schedule, tiled to
each batch size. Every engine runs through our own ``jax.jit(jax.vmap(push))``:

* ``mujoco``: the C engine (`engines.mujoco_c`) on all host cores, the baseline;
* ``warp``: MJX's Warp implementation (`engines.warp`), on the GPU;
* ``mjx``: MJX's JAX implementation (`engines.mjx`), only up to ``--mjx-max-batch``.

The C engine's results on the distinct scenes are the reference: every row reports the
largest difference of any final object or pusher position from it (mm), the 99th percentile,
the scene of the largest, the deepest penetration left after a push (max and 99th percentile,
mm), the invalid pushes by cause (``invalid_causes``: penetration, divergence, ...), and for
warp the pushes whose buffers overflowed (failed pushes) or whose solver hit its iteration
limit (the C engine does not report that: its 0 is no measurement). The percentiles are over
the batch: with 256 scenes tiled, the 99th is about the third-worst scene's error. Each row
also gives its ratio to the C engine at the same batch (or at the largest batch C ran).

Where a batch tiles the scenes, a row also says how far apart the answers to the copies of one
push lie (``copy_spread_mm``, ``scenes_copies_differ``): 0 for a deterministic engine. MuJoCo
Warp is not deterministic on a GPU by default (``opt.deterministic`` is
``DeterminismType.NONE``: unordered atomics), and some dense 20-cube pushes turn a
rounding-sized difference into millimetres, so there a batch of copies samples each such push
many times, and its maximum and 99th percentile exceed what one answer per scene gives.
``--perturb 1e-7`` shows the same on a deterministic engine: every copy but the first starts
with its objects moved by that much (on Warp's CPU backend some pushes' answers then move by
10 mm). ``--warp-settings`` gives one warp row per `engines.warp.WarpSettings` (e.g.
``compact=false compact=true``); ``--physics`` one group of rows per `world.PhysicsConfig`
(e.g. ``exact solver_iterations=50``; exact: the defaults), each against the C engine with
the same physics, or with ``--reference exact`` against the C engine with the defaults (the model
that executes, when a cheaper one plans: `episode.PlannerConfig.planning_physics`).

Prints a table; ``--json PATH`` writes
``{"device", "host_cpus", "rows": [{"engine", "objects", "batch", "env_steps_per_s",
"max_error_mm_vs_c", ...}]}``.

    pip install -e ".[cuda]"
    python benchmarks/gpu_engines.py --objects 20 30 --batch 1024 4096 16384 65536 --json out/gpu_engines.json
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import functools
import itertools
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import pushsort_jax as P
from pushsort_jax import engines
from pushsort_jax import scene as S
from pushsort_jax.failures import FailureReason
from pushsort_jax.pytree import stack
from pushsort_jax.reports import device_name, write_json  # noqa: F401 - the other benchmarks import them from here


def pushes(specs, batch: int, perturb: float = 0.0):
    """Arrays, states and actions (all 0: the pusher is aimed) of ``batch`` pushes tiled over the scenes.

    ``perturb`` (m): every copy but the first of each scene has its objects moved by a normal
    offset of this deviation in x and y (seeded), to see how far a push's answer moves for a
    rounding-sized change of its start (`--perturb`)."""
    # The distinct scenes stacked once, then tiled by a gather on the device (no `batch` host
    # copies of the scenes' pytrees).
    tile = np.arange(batch) % len(specs)
    pick = lambda xs: jax.tree.map(lambda x: x[tile], stack(xs))
    states = pick([P.initial_state(s) for s in specs])
    if perturb > 0 and batch > len(specs):
        offset = np.random.default_rng(0).normal(0.0, perturb, states.object_poses.shape[:-1] + (2,))
        offset[:len(specs)] = 0.0
        moved = states.object_poses.at[..., :2].add(jnp.asarray(offset, jnp.float32))
        states = dataclasses.replace(states, object_poses=moved)
    return pick([P.scene_arrays(s) for s in specs]), states, jnp.zeros(batch, jnp.int32)


def run_engine(world, push_fn, specs, batch: int, repeats: int, perturb: float = 0.0):
    """``(seconds per call [median], compile seconds, (state, info) of the last call)``."""
    fn = jax.jit(jax.vmap(functools.partial(push_fn, world)))
    args = pushes(specs, batch, perturb)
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


def copy_spread(pos: np.ndarray, scenes: int) -> tuple[float | None, int]:
    """``(mm, scenes)``: how far apart the answers to the tiled copies of one push lie, at most (over
    every scene, object and pusher position), and how many scenes' copies differ by more than 1 um.
    Tiled copies are the same push, so a deterministic engine gives 0; None if nothing is tiled."""
    if len(pos) <= scenes:
        return None, 0
    spread = np.abs(pos - pos[:scenes][np.arange(len(pos)) % scenes]).max(axis=(1, 2))  # [batch], m
    per_scene = np.zeros(scenes)
    np.maximum.at(per_scene, np.arange(len(pos)) % scenes, spread)
    return float(per_scene.max() * 1e3), int(np.sum(per_scene > 1e-6))


def invalid_causes(world, info) -> dict[str, int]:
    """How many pushes of a batch are invalid for each cause (`failures.FailureReason.of_invalid_push`:
    the cause an executed push's failure would name), most frequent first."""
    invalid = ~np.asarray(info.valid)
    causes = np.asarray(FailureReason.of_invalid_push(world, info))[invalid]
    counts = collections.Counter(FailureReason(int(c)).name.lower() for c in causes)
    return dict(counts.most_common())


def causes_text(causes: dict[str, int]) -> str:
    return f" ({', '.join(f'{name} {count}' for name, count in causes.items())})" if causes else ""


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--engines", nargs="+", default=["mujoco", "warp", "mjx"])
    p.add_argument("--objects", type=int, nargs="+", default=[20, 30])
    p.add_argument("--batch", type=int, nargs="+", default=[1024, 4096, 16384, 65536])
    p.add_argument("--scenes", type=int, default=256, help="distinct scenes, tiled to each batch")
    p.add_argument("--repeats", type=int, default=3,
                   help="timed calls after the first (0: the first call's time, compilation included: for accuracy runs)")
    p.add_argument("--physics", nargs="+", default=["exact"], metavar="FIELD=VALUE,...",
                   help="one group of rows per `world.PhysicsConfig` (exact: the defaults; e.g. exact "
                        "solver_iterations=50), each against the C engine with the same physics")
    p.add_argument("--c-max-batch", type=int, default=16384, help="largest batch for the C engine")
    p.add_argument("--mjx-max-batch", type=int, default=4096, help="largest batch for MJX's JAX implementation")
    p.add_argument("--warp-settings", nargs="+", default=None, metavar="FIELD=VALUE,...",
                   help="with --engines warp: one warp row per `engines.warp.WarpSettings` (e.g. compact=false "
                        "compact=true; 'default' for the defaults) instead of the default engine's")
    p.add_argument("--perturb", type=float, default=0.0, metavar="METRES",
                   help="move the objects of every tiled copy but the first by a normal offset of this deviation "
                        "(e.g. 1e-7): how far rounding-sized changes move each engine's answers (copy_spread_mm)")
    p.add_argument("--reference", choices=("same", "exact"), default="same",
                   help="the C engine's physics that every row's error is against: the row's own (same, default) or "
                        "the defaults (exact: how far a cheaper model is from the one that executes)")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    for name, value in (("--scenes", args.scenes), *(("--batch", b) for b in args.batch)):
        if value < 1:
            p.error(f"{name} must be at least 1, got {value}")
    if args.repeats < 0:
        p.error(f"--repeats must be at least 0, got {args.repeats}")
    try:
        physics = {text: P.PhysicsConfig.parse(text) for text in args.physics}
    except ValueError as err:
        p.error(f"--physics: {str(err).removeprefix('physics: ')}")
    resolved = {name: engines.resolve_engine(name) for name in args.engines}  # one clear error if unavailable
    if args.warp_settings and "warp" in resolved:
        from pushsort_jax.engines import warp

        variants = {}
        for name in args.engines:
            if name != "warp":
                variants[name] = resolved[name]
                continue
            for text in args.warp_settings:
                try:
                    variants[f"warp[{text}]"] = ("warp", warp.make_push(warp.WarpSettings.parse(text)))
                except ValueError as err:
                    p.error(f"--warp-settings: {err}")
        resolved = variants
    elif args.warp_settings:
        p.error("--warp-settings needs --engines warp")
    limits = {"mujoco": args.c_max_batch, "mjx": args.mjx_max_batch}
    device = device_name()
    print(f"device: {device}   host CPUs: {os.cpu_count()}   engines: {', '.join(args.engines)}", flush=True)
    rows = []
    runs = [(n, S.sample_aimed_scenes(S.SceneDistribution(num_objects=n, num_classes=2), args.scenes))
            for n in args.objects]
    for (n, specs), (physics_name, physics_config) in itertools.product(runs, physics.items()):
        world = P.make_world(specs[0], physics_config)
        _, c_push = engines.resolve_engine("mujoco")
        ref_world = world if args.reference == "same" else P.make_world(specs[0], P.PhysicsConfig())
        _, _, (ref_state, _) = run_engine(ref_world, c_push, specs, args.scenes, 0)
        reference = positions(ref_state)  # [scenes, 1 + N, 2]
        c_rate = {}
        for name, (kind, push_fn) in resolved.items():
            for batch in sorted(args.batch):
                if batch > limits.get(kind, batch):
                    continue
                seconds, compile_s, (state, info) = run_engine(world, push_fn, specs, batch, args.repeats, args.perturb)
                final = positions(state)
                error = np.abs(final - reference[np.arange(batch) % args.scenes]).max(axis=(1, 2)) * 1e3
                spread, spread_scenes = copy_spread(final, args.scenes)
                info = jax.device_get(info)
                rate = batch * world.physics.num_substeps / seconds
                if name == "mujoco":
                    c_rate[batch] = rate
                base = c_rate.get(batch, c_rate[max(c_rate)] if c_rate else None)
                row = dict(engine=name, objects=n, physics=physics_name, reference=args.reference, batch=batch,
                           env_steps_per_s=rate,
                           pushes_per_s=batch / seconds,
                           seconds_per_call=seconds, compile_s=compile_s,
                           max_error_mm_vs_c=float(error.max()), p99_error_mm_vs_c=float(np.percentile(error, 99)),
                           worst_scene=int(np.argmax(error)) % args.scenes,  # the scene of the max, whichever copy
                           invalid=int(np.sum(~np.asarray(info.valid))), invalid_causes=invalid_causes(world, info),
                           penetration_mm_max=float(np.max(info.penetration) * 1e3),
                           penetration_mm_p99=float(np.percentile(info.penetration, 99) * 1e3),
                           overflow=int(np.sum(np.asarray(info.overflow))),
                           solver_limit=int(np.sum(np.asarray(info.solver_limit))),
                           copy_spread_mm=spread, scenes_copies_differ=spread_scenes,
                           ratio_vs_c=None if base is None else rate / base)
                rows.append(row)
                ratio = "" if base is None else f"  {row['ratio_vs_c']:7.2f}x C"
                label = name if physics_name == "exact" else f"{name} {physics_name}"
                print(f"{label:7s} {n:3d} objs  batch {batch:6d}: {rate / 1e3:9.1f} k env-steps/s "
                      f"({batch / seconds / 1e3:7.2f} k pushes/s, compile {compile_s:5.1f} s){ratio}  "
                      f"error vs C max {row['max_error_mm_vs_c']:6.2f} mm, p99 {row['p99_error_mm_vs_c']:5.2f} mm "
                      f"(scene {row['worst_scene']})  penetration max {row['penetration_mm_max']:.2f} mm, "
                      f"p99 {row['penetration_mm_p99']:.2f}  "
                      f"invalid {row['invalid']}{causes_text(row['invalid_causes'])}  overflow {row['overflow']}  "
                      f"solver limit {row['solver_limit']}"
                      + ("" if spread is None else f"  copies differ up to {spread:.2f} mm ({spread_scenes} scenes)"),
                      flush=True)
                if args.json:
                    write_json(args.json, dict(device=device, host_cpus=os.cpu_count(), args=vars(args), rows=rows))


if __name__ == "__main__":
    main()
