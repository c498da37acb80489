"""Lanes refilled as trials finish (`pushsort eval`) against lock-stepped batches of whole episodes.

Both run the same trials of the same planner: the baseline is `evaluate.run_batch`, one
vmapped `run_episode` per batch of ``--lanes`` trials, which runs until the batch's slowest
trial ends; `evaluate.run` keeps ``--lanes`` lanes busy, advancing them by segments of
``--segment-actions`` actions and giving a finished trial's lane to the next seed. Both are
compiled before the clock starts. Prints trials per hour of each, the ratio, and whether the
trials' outcomes agree (they must: segmenting changes no result). On the C engine it also
prints the pushes each simulated: a lane whose trial has ended simulates none
(`episode.PARKED_PUSHER`), so both count the pushes of the trials' own searches.

    python benchmarks/lanes.py --objects 8 --trials 24 --lanes 8 --json out/lanes.json
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

import jax
import numpy as np

from pushsort_jax import engines, episode, evaluate, mcts
from pushsort_jax.experiment import Experiment, Method, Task
from pushsort_jax.scene import SceneDistribution, sample_scene


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--engine", default="mujoco")
    p.add_argument("--objects", type=int, default=8)
    p.add_argument("--classes", type=int, default=2)
    p.add_argument("--trials", type=int, default=24)
    p.add_argument("--lanes", type=int, default=8)
    p.add_argument("--segment-actions", type=int, default=4)
    p.add_argument("--iterations", type=int, default=32)
    p.add_argument("--leaves", type=int, default=8)
    p.add_argument("--depth", type=int, default=2)
    p.add_argument("--max-steps", type=int, default=60)
    p.add_argument("--trap", choices=["on", "off"], default="off",
                   help="IsTrapped's improvement test (off: episodes run longer and vary more)")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    if args.trials % args.lanes:
        p.error(f"--trials must be a multiple of --lanes={args.lanes} (whole baseline batches), got {args.trials}")

    config = episode.PlannerConfig(
        planner=mcts.MCTSConfig(max_iterations=args.iterations, num_leaves=args.leaves, rollout_depth=args.depth),
        use_trap_test=args.trap == "on", max_steps=args.max_steps)
    task = Task(f"{args.objects} objs, {args.classes} classes",
                SceneDistribution(num_objects=args.objects, num_classes=args.classes))
    exp = Experiment(name="bench_lanes", description="benchmarks/lanes.py", tasks=(task,),
                     methods=(Method("Ours", config),), trials=args.trials, engine=args.engine)
    device = jax.devices()[0]
    device_name = f"{getattr(device, 'device_kind', device.platform)} ({os.cpu_count()} CPU cores)"
    print(f"device: {device_name}   engine: {args.engine}   {args.objects} objects, {args.trials} trials, "
          f"{args.lanes} lanes, n_max {args.iterations}, K {args.leaves}, d_max {args.depth}, "
          f"step cap {args.max_steps}, trap test {args.trap}", flush=True)

    # Warm-up: compile both programs on other seeds (not timed).
    scratch = tempfile.mkdtemp()
    warm = [sample_scene(task.scene, seed=10_000 + i) for i in range(args.lanes)]
    evaluate.run_batch(warm, config, seeds=list(range(10_000, 10_000 + args.lanes)), engine=args.engine)
    evaluate.run(exp, scratch, trials=args.lanes, seed_offset=10_000, batch_size=args.lanes,
                 segment_actions=args.segment_actions, time_budget=0, progress=False)

    push = engines.resolve_engine(args.engine)[1]
    simulated = lambda: getattr(push, "num_simulated", 0)  # noqa: E731  (the C engine counts the pushes it steps)
    specs = [sample_scene(task.scene, seed=s) for s in range(args.trials)]
    n0 = simulated()
    t0 = time.perf_counter()
    batches = [evaluate.run_batch(specs[i:i + args.lanes], config, seeds=list(range(i, i + args.lanes)),
                                  engine=args.engine) for i in range(0, args.trials, args.lanes)]
    lock_seconds = time.perf_counter() - t0
    lock_pushes, n0 = simulated() - n0, simulated()
    lock_steps = np.concatenate([b.step for b in batches])
    lock_success = np.concatenate([b.success for b in batches])
    lock_actions = sum(int(b.step.max()) for b in batches)  # loop passes of the lock-stepped batches

    out = tempfile.mkdtemp()
    t0 = time.perf_counter()
    rows = evaluate.run(exp, out, batch_size=args.lanes, segment_actions=args.segment_actions, progress=False)
    lane_seconds = time.perf_counter() - t0
    lane_pushes = simulated() - n0
    rows = sorted(rows, key=lambda r: r["seed"])
    same = all(r["steps"] == int(lock_steps[r["seed"]]) and r["success"] == bool(lock_success[r["seed"]]) for r in rows)

    per_hour = lambda seconds: 3600 * args.trials / seconds  # noqa: E731
    result = dict(device=device_name, engine=args.engine, trials=args.trials, lanes=args.lanes,
                  segment_actions=args.segment_actions, objects=args.objects, iterations=args.iterations,
                  leaves=args.leaves, depth=args.depth, max_steps=args.max_steps, trap=args.trap,
                  steps_min=int(lock_steps.min()), steps_mean=float(lock_steps.mean()), steps_max=int(lock_steps.max()),
                  lockstep_seconds=lock_seconds, lockstep_trials_per_hour=per_hour(lock_seconds),
                  lockstep_batch_actions=lock_actions, lanes_seconds=lane_seconds,
                  lanes_trials_per_hour=per_hour(lane_seconds), speedup=lock_seconds / lane_seconds,
                  same_outcomes=bool(same), jax=jax.__version__,
                  lockstep_pushes_simulated=lock_pushes or None, lanes_pushes_simulated=lane_pushes or None)
    print(f"steps per trial: min {result['steps_min']}, mean {result['steps_mean']:.1f}, max {result['steps_max']}")
    print(f"lock-stepped batches (baseline): {lock_seconds:8.1f} s  {result['lockstep_trials_per_hour']:8.1f} trials/h  "
          f"({lock_actions} batch actions for {int(lock_steps.sum())} trial actions)")
    print(f"lanes, refilled:                 {lane_seconds:8.1f} s  {result['lanes_trials_per_hour']:8.1f} trials/h")
    print(f"speed-up: {result['speedup']:.2f}x   same outcomes per trial: {same}")
    if lock_pushes:
        print(f"pushes simulated: lock-stepped {lock_pushes:,}, lanes {lane_pushes:,}")
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
