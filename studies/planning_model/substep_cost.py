"""Where a push's time goes in MuJoCo C: substeps, sleeping objects, contacts and solver settings.

The planning-model study asks for a planning model 1.8x cheaper than the execution model. This script explains
what limits it on the CPU. It replays the states of a real episode (``trajectories.npz`` of
`studies/_tools/failures.py`, its first kept trial, every ``--every``-th recorded step) and pushes
each state with every action whose path is clear, in the engine's own batched call
(`engines.mujoco_c.Simulator.simulate`, one thread), and reports:

* ms per push of each ``--models`` model (`world.PhysicsConfig.parse` text; ``exact`` is the
  execution model), rounds interleaved, with the ratio to the first model of each round
  (median and quartiles over the rounds);
* with ``--threads 1 2`` (and ``--call-size 8``, the search's calls at Table I's setting), the
  same at each thread count, paired against the first model's first count: how each scales;
* for a sleeping model (``sleep_resting=true``), how many trees start a push asleep, how many
  are awake per substep, the cost of a substep by the number awake, and the cost of
  `engines.mujoco_sleep.start_asleep` (the per-push set-up that sleeping needs);
* ms per push of the exact model under MuJoCo solver settings a planning model could change
  (``--solver-variants``: warm start, Jacobian, solver, tolerances, islands, integrator), with
  the ratio to the default and the largest object error they cause (mm), all in one run.

    python studies/planning_model/substep_cost.py studies/trap_test/failures_table1_20x2_cpu \\
        --json studies/planning_model/substep_cost_cpu.json
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from pushsort_jax import scene as scene_lib
from pushsort_jax import world as world_lib
from pushsort_jax.engines import common, mujoco_c

from pushsort_jax.studies._tools import failures
from pushsort_jax.reports import device_name, write_json

MODELS = ("exact", "sleep_resting=true", "push_steps=12,settle_steps=2",
          "push_steps=12,settle_steps=2,sleep_resting=true")

SOLVER_VARIANTS = {
    "default": lambda m: None,
    "warm start on": lambda m: setattr(m.opt, "disableflags", m.opt.disableflags & ~int(mujoco.mjtDisableBit.mjDSBL_WARMSTART)),
    "dense Jacobian": lambda m: setattr(m.opt, "jacobian", mujoco.mjtJacobian.mjJAC_DENSE),
    "CG solver": lambda m: setattr(m.opt, "solver", mujoco.mjtSolver.mjSOL_CG),
    "PGS solver": lambda m: setattr(m.opt, "solver", mujoco.mjtSolver.mjSOL_PGS),
    "tolerance 1e-6": lambda m: setattr(m.opt, "tolerance", 1e-6),
    "tolerance 1e-4": lambda m: setattr(m.opt, "tolerance", 1e-4),
    "line-search tolerance 0.1": lambda m: setattr(m.opt, "ls_tolerance", 0.1),
    "islands off": lambda m: setattr(m.opt, "disableflags", m.opt.disableflags | int(mujoco.mjtDisableBit.mjDSBL_ISLAND)),
    "Euler integrator": lambda m: setattr(m.opt, "integrator", mujoco.mjtIntegrator.mjINT_EULER),
}
"""Solver settings a planning model could change, each applied to the exact model's MjModel."""

AWAKE_BINS = ((1, 2), (2, 4), (4, 8), (8, 10**6))
"""Bins of the mean number of awake trees per substep (the pusher's counts)."""


def recorded_pushes(folder: str, every: int):
    """``(spec, world, arrays, object_poses [B, N, 3], start [B, 3], end [B, 3])``: every clear-path
    action from every ``every``-th recorded state of the folder's first kept trial."""
    data, meta, exp, task, _ = failures.load_kept(folder)
    spec = scene_lib.sample_scene(task.scene, seed=meta["seeds"][0])
    world = world_lib.cached_world(world_lib.Layout.of(spec), exp.task_physics(task))
    arrays = world_lib.scene_arrays(spec)
    objects, starts, ends = [], [], []
    for t in range(0, int(data["step"][0]) + 1, every):
        poses = np.asarray(data["object_poses"][0, t], np.float64)
        pusher = np.asarray(data["pusher_poses"][0, t], np.float64)
        for action in range(world_lib.NUM_ACTIONS):
            if bool(world_lib.path_blocked(world, arrays, pusher, action)):
                continue
            objects.append(poses)
            starts.append(pusher)
            ends.append(np.asarray(world_lib.target_pose(world, pusher, action), np.float64))
    return spec, world, arrays, np.stack(objects), np.stack(starts), np.stack(ends), meta


def trial_model(world, arrays, physics_text: str, nthread: int = 1):
    """``(world, simulator, model)`` of one physics model (``exact``: the execution model's)."""
    physics = None if physics_text == "exact" else world_lib.PhysicsConfig.parse(physics_text, world.physics)
    model_world = world if physics is None else world_lib.cached_world(world.layout, physics)
    sim = mujoco_c.Simulator(model_world, nthread=nthread)
    model = sim.model_for(np.asarray(arrays.obstacle_poses, np.float32), np.asarray(arrays.obstacle_half_extents, np.float32),
                          np.asarray(arrays.friction_scale, np.float32))
    return model_world, sim, model


def sleep_profile(world, model, objects, starts, ends) -> dict:
    """Trees asleep at a push's start, awake per substep, substep cost by the number awake, and
    the cost of `mujoco_c.start_asleep`, stepping each push with ``mj_step`` (the oracle's loop)."""
    data = mujoco.MjData(model)
    pusher = mujoco_c.pusher_tree(world, model)
    fractions = common.substep_fractions(world.physics).astype(np.float64)
    asleep, awake, step_us, setup_us = [], [], [], []
    for obj, start, end in zip(objects, starts, ends):
        controls = common.host_mocap_controls(fractions, start[None], end[None])[0]
        mujoco.mj_resetData(model, data)
        data.qpos[:3] = start
        data.qpos[3:] = obj.reshape(-1)
        data.mocap_pos[0] = controls[0, :3]
        data.mocap_quat[0] = controls[0, 3:]
        t0 = time.perf_counter()
        asleep.append(mujoco_c.start_asleep(model, data, pusher))
        setup_us.append(1e6 * (time.perf_counter() - t0))
        counts = []
        t0 = time.perf_counter()
        for control in controls:
            data.mocap_pos[0] = control[:3]
            data.mocap_quat[0] = control[3:]
            mujoco.mj_step(model, data)
            counts.append(data.ntree_awake)
        step_us.append(1e6 * (time.perf_counter() - t0) / len(controls))
        awake.append(float(np.mean(counts)))
    awake, step_us = np.asarray(awake), np.asarray(step_us)
    bins = []
    for lo, hi in AWAKE_BINS:
        inside = (awake >= lo) & (awake < hi)
        bins.append(dict(awake_from=lo, awake_below=hi if hi < 10**6 else None, pushes=int(inside.sum()),
                         us_per_substep=float(step_us[inside].mean()) if inside.any() else None))
    return dict(trees=int(model.ntree), asleep_at_start_mean=float(np.mean(asleep)), awake_per_substep_mean=float(awake.mean()),
                start_asleep_us_median=float(np.median(setup_us)), us_per_substep_mean=float(step_us.mean()), by_awake=bins)


def paired(times: dict[str, list[float]], base: str) -> dict[str, dict]:
    """Per name: median ms per push, and the per-round ratio base / name (median, quartiles)."""
    out = {}
    for name, values in times.items():
        ratios = np.asarray(times[base]) / np.asarray(values)
        out[name] = dict(ms_per_push=float(np.median(values)), rounds_ms=[float(v) for v in values],
                         speedup=float(np.median(ratios)),
                         speedup_quartiles=[float(np.percentile(ratios, 25)), float(np.percentile(ratios, 75))])
    return out


def timed_labels(models: list[str], threads: list[int]) -> list[tuple[str, int, str]]:
    """``(model, threads, label)`` per timed simulator: the model's text alone for one thread
    count, else ``"MODEL [N threads]"``; models outer, thread counts inner."""
    if len(threads) == 1:
        return [(text, threads[0], text) for text in models]
    return [(text, n, f"{text} [{n} thread{'s' if n > 1 else ''}]") for text in models for n in threads]


def step_all(model, init: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """Step every push with ``mj_step`` from its full state; the final qpos ``[B, nq]``."""
    data = mujoco.MjData(model)
    final = np.empty((len(init), model.nq))
    for i in range(len(init)):
        mujoco.mj_setState(model, data, init[i], mujoco_c._FULL_PHYSICS)
        for control in controls[i]:
            data.mocap_pos[0] = control[:3]
            data.mocap_quat[0] = control[3:]
            mujoco.mj_step(model, data)
        final[i] = data.qpos
    return final


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", help="an output folder of studies/_tools/failures.py (trajectories.npz)")
    p.add_argument("--every", type=int, default=3, help="every N-th recorded state")
    p.add_argument("--models", nargs="+", default=list(MODELS))
    p.add_argument("--solver-variants", nargs="*", default=list(SOLVER_VARIANTS), choices=list(SOLVER_VARIANTS))
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, nargs="+", default=[1],
                   help="simulator threads; several: every model at each count, paired against the first model's "
                        "first count (how each model scales)")
    p.add_argument("--call-size", type=int, default=None,
                   help="pushes per simulate call (the search's calls are trials x trees x K: 8 at Table I's "
                        "setting); default: all pushes in one call")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    for name in ("every", "repeats", "call_size"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    if min(args.threads) < 1:
        p.error(f"--threads must be at least 1, got {min(args.threads)}")
    try:
        for text in args.models:
            if text != "exact":
                world_lib.PhysicsConfig.parse(text)
    except ValueError as err:
        p.error(f"--models: {err}")
    spec, world, arrays, objects, starts, ends, meta = recorded_pushes(args.folder, args.every)
    threads = ", ".join(str(n) for n in args.threads)
    print(f"device: {device_name()}; MuJoCo C, {threads} thread(s); {len(objects)} clear-path pushes from every "
          f"{args.every}. state of {meta['task']} seed {meta['seeds'][0]}", flush=True)
    result = dict(device=device_name(), args=vars(args), pushes=len(objects))

    models = {text: trial_model(world, arrays, text) for text in args.models}
    timed = {label: models[text] if n == 1 else trial_model(world, arrays, text, n)
             for text, n, label in timed_labels(args.models, args.threads)}
    size = args.call_size or len(objects)
    times = {label: [] for label in timed}
    for _ in range(args.repeats):  # interleaved rounds: a load on the host falls on every model alike
        for label, (_, sim, model) in timed.items():
            t0 = time.perf_counter()
            for lo in range(0, len(objects), size):
                hi = min(lo + size, len(objects))
                sim.simulate([model] * (hi - lo), objects[lo:hi], starts[lo:hi], ends[lo:hi])
            times[label].append(1e3 * (time.perf_counter() - t0) / len(objects))
    result["models"] = paired(times, next(iter(timed)))
    for text, row in result["models"].items():
        q = row["speedup_quartiles"]
        print(f"{text:48s} {row['ms_per_push']:6.3f} ms/push  {row['speedup']:5.2f}x (rounds {q[0]:.2f}-{q[1]:.2f}x)")

    result["sleep"] = {}
    for text, (model_world, _, model) in models.items():
        if not mujoco_c.sleeps(model):
            continue
        prof = sleep_profile(model_world, model, objects, starts, ends)
        result["sleep"][text] = prof
        bins = ", ".join(f"{b['awake_from']}{'+' if b['awake_below'] is None else '-' + str(b['awake_below'] - 1)} awake: "
                         f"{b['us_per_substep']:.1f} us ({b['pushes']} pushes)" for b in prof["by_awake"] if b["pushes"])
        print(f"[{text}] {prof['asleep_at_start_mean']:.1f} of {prof['trees']} trees start asleep, "
              f"{prof['awake_per_substep_mean']:.1f} awake per substep; start_asleep {prof['start_asleep_us_median']:.0f} us "
              f"a push; per substep: {bins}", flush=True)

    if args.solver_variants:
        _, sim, base = models.get("exact") or trial_model(world, arrays, "exact")
        init = sim.initial_states(objects, starts)
        controls = common.host_mocap_controls(sim.fractions, starts, ends)
        variants = {}
        for name in args.solver_variants:
            model = base.__copy__()
            SOLVER_VARIANTS[name](model)
            variants[name] = model
        times, errors, reference = {name: [] for name in variants}, {}, None
        for r in range(args.repeats):
            for name, model in variants.items():
                t0 = time.perf_counter()
                final = step_all(model, init, controls)
                times[name].append(1e3 * (time.perf_counter() - t0) / len(objects))
                if r == 0:
                    reference = final if reference is None else reference
                    diff = np.abs(final - reference).reshape(len(objects), -1, 3)[:, 1:, :2]  # objects' x, y
                    errors[name] = 1e3 * diff.max(axis=(1, 2))
        rows = paired(times, args.solver_variants[0])
        for name, row in rows.items():
            row.update(error_mm_p95=float(np.percentile(errors[name], 95)), error_mm_max=float(errors[name].max()))
            q = row["speedup_quartiles"]
            print(f"exact, {name:26s} {row['ms_per_push']:6.3f} ms/push  {row['speedup']:5.2f}x (rounds {q[0]:.2f}-{q[1]:.2f}x)"
                  f"  object error p95 {row['error_mm_p95']:.3f} mm, max {row['error_mm_max']:.2f} mm")
        result["solver_variants"] = rows
    if args.json:
        write_json(args.json, result)


if __name__ == "__main__":
    main()
