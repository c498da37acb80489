"""Planning seconds per action at the paper's Table I setting, and the share spent in physics.

20 cubes, 2 classes, n_max 500, d_max 3 (Sec. VI-B), K swept. For each engine and K:

* ``search``: one MCTS call (jit, vmapped over ``--trials`` independent root states) timed
  after compilation; seconds per action = call time (all trials plan in parallel).
* ``physics``: the same number of pushes the search makes (n_max leaves, each 1 expansion +
  d_max rollout steps, in batches of trials x K) through the engine alone; its share of the
  search time is what the tree bookkeeping leaves for physics.
* episodes per hour for the batch: trials / (seconds per action x steps per episode), with
  the paper's 36.1 steps (Table I, Ours, 20 cubes, 2 classes) unless ``--steps`` is given.

The paper's planner: 2.16 s per action on 8 threads of an i7-7820X (Sec. VI-E).

    python benchmarks/planning_speed.py --engine mujoco --leaves 1 8 32 128 --trials 1 --json out/plan.json
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import pushsort_jax as P
from pushsort_jax.pytree import stack
from pushsort_jax import engines, episode as E, mcts as M
from pushsort_jax import scene as S

PAPER_SECONDS_PER_ACTION = 2.16


def device_name() -> str:
    d = jax.devices()[0]
    return f"CPU, {os.cpu_count()} cores" if d.platform == "cpu" else getattr(d, "device_kind", str(d))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--engine", default="auto")
    p.add_argument("--objects", type=int, default=20)
    p.add_argument("--classes", type=int, default=2)
    p.add_argument("--iterations", type=int, default=500)
    p.add_argument("--depth", type=int, default=3)
    p.add_argument("--leaves", type=int, nargs="+", default=[1, 8, 32, 128])
    p.add_argument("--trials", type=int, default=1)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--steps", type=float, default=36.1, help="steps per episode for episodes/hour")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    engine, push_fn = engines.resolve_engine(args.engine)
    dist = S.SceneDistribution(num_objects=args.objects, num_classes=args.classes)
    specs = [S.sample_scene(dist, seed=s) for s in range(args.trials)]
    world = P.make_world(specs[0])
    arrays = stack([P.scene_arrays(s) for s in specs])
    states = stack([P.initial_state(s) for s in specs])
    keys = jax.random.split(jax.random.key(0), args.trials)
    print(f"device: {device_name()}   engine: {engine}   {args.objects} objects, {args.classes} classes, "
          f"n_max {args.iterations}, d_max {args.depth}, {args.trials} trial(s) in parallel")
    rows = []
    for k in args.leaves:
        config = M.MCTSConfig(max_iterations=args.iterations, num_leaves=k, rollout_depth=args.depth)

        def plan(a, s, key):
            model = E.search_model(world, a, push_fn, num_classes=args.classes, lam=E.DEFAULT_LAMBDA)
            out = M.search(model, config, key, s)
            return out.action, out.best_reward, out.num_waves

        search = jax.jit(jax.vmap(plan))
        t0 = time.perf_counter()
        _, _, waves = jax.block_until_ready(search(arrays, states, keys))
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        for r in range(args.repeats):
            out = search(arrays, states, jax.random.split(jax.random.key(r + 1), args.trials))
        jax.block_until_ready(out)
        search_s = (time.perf_counter() - t0) / args.repeats
        num_waves = int(np.max(np.asarray(waves)))
        # Physics alone: as many batched push calls as the search made, each trials x K wide.
        lanes = jax.tree.map(lambda x: jnp.repeat(x, k, axis=0), (arrays, states))
        pushes = jax.jit(jax.vmap(functools.partial(push_fn, world)))
        actions = jnp.asarray(np.random.default_rng(0).integers(0, P.NUM_ACTIONS, args.trials * k), jnp.int32)
        jax.block_until_ready(pushes(*lanes, actions))
        calls = num_waves * (1 + args.depth)
        t0 = time.perf_counter()
        for _ in range(calls):
            res = pushes(*lanes, actions)
        jax.block_until_ready(res)
        physics_s = time.perf_counter() - t0
        row = dict(engine=engine, leaves=k, trials=args.trials, seconds_per_action=search_s, compile_s=compile_s,
                   waves=num_waves, physics_seconds=physics_s, physics_share=min(physics_s / search_s, 1.0),
                   speedup_vs_paper=PAPER_SECONDS_PER_ACTION / search_s,
                   episodes_per_hour=args.trials * 3600.0 / (search_s * args.steps))
        rows.append(row)
        print(f"K {k:4d}: {search_s:8.3f} s/action (compile {compile_s:.0f} s, {num_waves} waves) | physics {physics_s:8.3f} s "
              f"= {100 * row['physics_share']:5.1f}% | paper 2.16 s / ours = {row['speedup_vs_paper']:6.2f}x | "
              f"{row['episodes_per_hour']:8.1f} episodes/h for {args.trials} trial(s)", flush=True)
        if args.json:
            os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
            with open(args.json, "w") as f:
                json.dump(dict(device=device_name(), args=vars(args), rows=rows), f, indent=1)


if __name__ == "__main__":
    main()
