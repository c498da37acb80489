"""Success and steps of the closed loop (Algorithm 1) over a batch of trials, one program.

A small study harness until `pushsort eval` exists: for each setting (lambda, trap test,
K) it runs ``--trials`` random scenes as one `jax.vmap(run_episode)` and prints success %,
mean +- standard error of steps over the successes, the failure reasons and wall time.

    python studies/search_budget/closed_loop.py --objects 20 --classes 2 --trials 20 --lam 100 400 --json out/loop.json
"""

from __future__ import annotations

import argparse
import collections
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


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--engine", default="auto")
    p.add_argument("--objects", type=int, default=20)
    p.add_argument("--classes", type=int, default=2)
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--iterations", type=int, default=500)
    p.add_argument("--leaves", type=int, default=8)
    p.add_argument("--depth", type=int, default=3)
    p.add_argument("--lam", type=float, nargs="+", default=[E.DEFAULT_LAMBDA])
    p.add_argument("--trap", choices=["on", "off", "both"], default="on")
    p.add_argument("--max-steps", type=int, default=120)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None)
    args = p.parse_args()
    engine, push_fn = engines.resolve_engine(args.engine)
    dist = S.SceneDistribution(num_objects=args.objects, num_classes=args.classes)
    specs = [S.sample_scene(dist, seed=args.seed + i) for i in range(args.trials)]
    world = P.make_world(specs[0])
    problem = E.Problem(world=world, num_classes=args.classes, eps=specs[0].eps, plan_push=push_fn)
    arrays = stack([P.scene_arrays(s) for s in specs])
    states = stack([P.initial_state(s) for s in specs])
    keys = jax.random.split(jax.random.key(args.seed), args.trials)
    device = jax.devices()[0]
    print(f"device: {getattr(device, 'device_kind', device.platform)} ({os.cpu_count()} CPU cores)   engine: {engine}   "
          f"{args.objects} objects, {args.classes} classes, {args.trials} trials, n_max {args.iterations}, "
          f"K {args.leaves}, d_max {args.depth}, step cap {args.max_steps}")
    traps = {"on": [True], "off": [False], "both": [True, False]}[args.trap]
    rows = []
    for lam in args.lam:
        for trap in traps:
            config = E.PlannerConfig(
                planner=M.MCTSConfig(max_iterations=args.iterations, num_leaves=args.leaves, rollout_depth=args.depth),
                lam=lam, use_trap_test=trap, max_steps=args.max_steps,
            )
            run = jax.jit(jax.vmap(functools.partial(E.run_episode, problem, config)))
            t0 = time.perf_counter()
            out = jax.block_until_ready(run(arrays, states, keys))
            wall = time.perf_counter() - t0
            success = np.asarray(out.success)
            steps = np.asarray(out.step)
            reasons = collections.Counter(E.FailureReason(int(f)).label for f in np.asarray(out.failure)[~success])
            ok = steps[success]
            row = dict(lam=lam, trap_test=trap, trials=args.trials, success_rate=float(success.mean()),
                       steps_mean=float(ok.mean()) if ok.size else None,
                       steps_sem=float(ok.std(ddof=1) / np.sqrt(ok.size)) if ok.size > 1 else None,
                       failures=dict(reasons), wall_seconds=wall, engine=engine)
            rows.append(row)
            steps_txt = f"{row['steps_mean']:.1f} +- {row['steps_sem'] or 0:.1f}" if ok.size else "n/a"
            print(f"lambda {lam:7.1f}  trap test {'on ' if trap else 'off'} | success {100 * success.mean():5.1f}%  "
                  f"steps {steps_txt}  failures {dict(reasons)}  wall {wall:.0f}s (incl. compile)", flush=True)
            if args.json:
                os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
                with open(args.json, "w") as f:
                    json.dump(dict(args=vars(args), rows=rows), f, indent=1)


if __name__ == "__main__":
    main()
