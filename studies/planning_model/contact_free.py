"""Pushes a Table I episode simulates that touch nothing, and what skipping them saves.

The C engine answers a push whose pusher path clears every object by
`world.CONTACT_FREE_SLACK` without simulating it (`mujoco_c.MujocoEngine.skip_contact_free`).
This runs the same episodes (Table I: 20 cubes, 2 classes, n_max 500, K 8, d_max 3; the first
``--actions`` actions of each of ``--scenes`` scenes) with skipping on and off, interleaved
scene by scene, on the same host, and reports per setting: pushes simulated, the share
skipped, seconds per action (the first, compiling call left out) and their ratio, and whether
both settings executed the same actions (they may part where a skipped push's sub-millimetre
difference tips a choice).

    python studies/planning_model/contact_free.py --scenes 3 --actions 10 --json out/contact_free.json
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from pushsort_jax import episode as E, mcts as M
from pushsort_jax import scene as S
from pushsort_jax.engines import mujoco_c

from pushsort_jax.reports import device_name, write_json


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", type=int, default=20)
    p.add_argument("--classes", type=int, default=2)
    p.add_argument("--scenes", type=int, default=3)
    p.add_argument("--actions", type=int, default=10, help="actions per episode (the step cap)")
    p.add_argument("--leaves", type=int, default=8)
    p.add_argument("--first-seed", type=int, default=1000)
    p.add_argument("--json", default=None)
    args = p.parse_args()
    for name in ("objects", "classes", "scenes", "actions", "leaves"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    config = E.PlannerConfig(planner=M.MCTSConfig(max_iterations=500, num_leaves=args.leaves, rollout_depth=3),
                             max_steps=args.actions)
    engines = {"simulate all": mujoco_c.make_push(skip_contact_free=False),
               "skip contact-free": mujoco_c.make_push(skip_contact_free=True)}
    dist = S.SceneDistribution(num_objects=args.objects, num_classes=args.classes)
    print(f"device: {device_name()}   {args.objects} objects, {args.classes} classes, n_max 500, K {args.leaves}, "
          f"d_max 3, {args.scenes} scenes x {args.actions} actions", flush=True)
    totals = {name: dict(pushes=0, seconds=0.0, actions=0) for name in engines}
    same = 0
    for i in range(args.scenes):
        spec = S.sample_scene(dist, seed=args.first_seed + i)
        executed = {}
        for name, engine in engines.items():
            before, seconds = engine.num_simulated, []
            t0 = time.perf_counter()
            _, carry = E.solve(spec, config, jax.random.key(i), push_fn=engine,
                               on_step=lambda row: seconds.append(row["seconds"]))
            executed[name] = np.asarray(carry.actions)[:int(carry.step)]
            timed = seconds[1:]  # the first call compiles
            totals[name]["pushes"] += engine.num_simulated - before
            totals[name]["seconds"] += sum(timed)
            totals[name]["actions"] += len(timed)
            print(f"  scene {i} {name:17s}: {int(carry.step):3d} actions, {engine.num_simulated - before:7d} pushes "
                  f"simulated, {np.mean(timed) if timed else float('nan'):6.2f} s/action "
                  f"({time.perf_counter() - t0:.0f} s with compilation)", flush=True)
        a, b = executed.values()
        same += int(len(a) == len(b) and np.array_equal(a, b))
    full, fast = totals["simulate all"], totals["skip contact-free"]
    rows = {name: dict(t, seconds_per_action=t["seconds"] / max(t["actions"], 1)) for name, t in totals.items()}
    skipped = 1.0 - fast["pushes"] / full["pushes"]
    ratio = rows["simulate all"]["seconds_per_action"] / rows["skip contact-free"]["seconds_per_action"]
    print(f"simulated pushes: {full['pushes']} all, {fast['pushes']} with skipping ({100 * skipped:.1f}% skipped); "
          f"s/action {rows['simulate all']['seconds_per_action']:.2f} -> {rows['skip contact-free']['seconds_per_action']:.2f} "
          f"({ratio:.2f}x); same executed actions in {same} of {args.scenes} scenes", flush=True)
    if args.json:
        write_json(args.json, dict(device=device_name(), args=vars(args), rows=rows, skipped_share=skipped,
                                   speedup=ratio, scenes_with_same_actions=same))


if __name__ == "__main__":
    main()
