"""How much improvement each search variant finds from the same states: IsTrapped's quantity
(g_hat - g(x)) / |g(x)| (Sec. V-B), measured directly instead of through whole trials.

Reads the trajectories that `studies/_tools/failures.py` keeps (``trajectories.npz``) and searches the
states of ``--steps`` of its first trial again, ``--keys`` PRNG keys each, once per variant, on the
MuJoCo C engine. A variant is ``base`` (the trial's own search: its config's method) or
comma-separated changes of it: ``leaves=K``, ``iterations=N``, ``depth=D`` (the search), ``trees=T``
(T root-parallel trees of that search, `mcts.RootParallelMCTS`, merged as the closed loop merges them), ``margin=M``
(`scene.PusherSpec.margin`, m) and ``physics=FIELD:VALUE`` (one `world.PhysicsConfig` field of the world that
executes, which the search simulates unless the method plans in a model of its own). Each search gets the model
the trial's own search had (`episode.planner_search_model`: planning and rollout worlds, reward, lambda).
Every variant searches the same states with the same keys, so the comparison is paired.

    python studies/_tools/search_probe.py studies/trap_test/failures_table1_20x2_cpu \
        --steps 24 32 40 48 56 64 72 80 88 96 104 --keys 3 --variants base leaves=1 margin=0.05 \
        --json studies/search_budget/search_probe_table1_20x2_seed17.json

Prints each variant's improvements per state, their median and how many fall under nu.
``--exhaustive D`` also simulates every one of the 10^D action sequences of D pushes from each state
(invalid pushes end a sequence, as in a rollout) and prints the best improvement any of them reaches:
what a perfect search of depth D could report to IsTrapped.

    python studies/_tools/search_probe.py studies/trap_test/failures_table1_20x2_cpu --steps 32 48 80 \
        --keys 1 --variants base --exhaustive 3
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np

import jax
import jax.numpy as jnp

from pushsort_jax.studies._tools import failures
from pushsort_jax import engines, episode, mcts
from pushsort_jax import scene as scene_lib
from pushsort_jax import world as world_lib


def parse_variant(text: str, config: episode.PlannerConfig, physics: world_lib.PhysicsConfig):
    """``(planner, pusher margin, physics)`` of a variant; a ValueError names a bad part. The
    planner is an `mcts.MCTSConfig`, or an `mcts.RootParallelMCTS` of it for ``trees=T`` (T > 1)."""
    planner, margin = config.planner, 0.0
    if text == "base":
        return planner, margin, physics
    trees = planner.num_trees if isinstance(planner, mcts.RootParallelMCTS) else 1
    search = planner.search if isinstance(planner, mcts.RootParallelMCTS) else planner
    for part in text.split(","):
        key, _, value = part.partition("=")
        try:
            if key == "leaves":
                search = dataclasses.replace(search, num_leaves=int(value))
            elif key == "iterations":
                search = dataclasses.replace(search, max_iterations=int(value), min_iterations=None)
            elif key == "depth":
                search = dataclasses.replace(search, rollout_depth=int(value))
            elif key == "margin":
                margin = float(value)
            elif key == "physics":
                physics = world_lib.PhysicsConfig.parse(value.replace(":", "="), physics)
            elif key == "trees":
                trees = int(value)
                if trees < 1:
                    raise ValueError(f"trees must be at least 1, got {trees}")
            else:
                raise ValueError(f"unknown key {key!r} (leaves, iterations, depth, trees, margin, physics)")
        except ValueError as err:
            raise ValueError(f"--variants: {text!r}: {err}") from None
    return (search if trees == 1 else mcts.RootParallelMCTS(search, num_trees=trees)), margin, physics


def improvement_fn(model: mcts.SearchModel, planner):
    """``(key, state) -> (g_hat - g(x)) / |g(x)|`` of one search by ``planner`` (an `mcts.MCTSConfig`,
    or an `mcts.RootParallelMCTS` whose trees are merged at the root as the closed loop merges them)."""
    if isinstance(planner, mcts.RootParallelMCTS):
        return lambda key, s: mcts.merge_roots(planner.searches(model, key, s), planner.search.variant).improvement
    return lambda key, s: mcts.search(model, planner, key, s).improvement


def exhaustive_best(step_fn, reward, state, depth: int, num_actions: int) -> list[float]:
    """The best reward reached within 1, 2, ..., ``depth`` pushes over every action sequence.

    ``step_fn`` is a vmapped `mcts.SearchModel.step` (states ``[B]``, actions ``[B]`` -> transition);
    a sequence ends at its first invalid push, whose state does not count. Returns ``depth``
    floats, each the maximum over all sequences of at most that many pushes (so non-decreasing).
    """
    states = jax.tree.map(lambda a: a[None], state)
    alive = np.ones(1, bool)
    best, out = float(reward), []
    for _ in range(depth):
        repeat = jax.tree.map(lambda a: jnp.repeat(a, num_actions, axis=0), states)
        transition = step_fn(repeat, jnp.tile(jnp.arange(num_actions), alive.shape[0]))
        alive = np.repeat(alive, num_actions) & np.asarray(transition.valid)
        if alive.any():
            best = max(best, float(np.asarray(transition.reward)[alive].max()))
        out.append(best)
        states = transition.state
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", help="a studies/_tools/failures.py output folder (with trajectories.npz)")
    p.add_argument("--steps", type=int, nargs="+", required=True, help="actions of the trial whose states to search")
    p.add_argument("--keys", type=int, default=3, help="PRNG keys per state (default 3)")
    p.add_argument("--variants", nargs="+", default=["base"])
    p.add_argument("--nu", type=float, default=0.05)
    p.add_argument("--exhaustive", type=int, default=0, metavar="D",
                   help="also try every sequence of up to D pushes (10^D of them) from each state")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    if not 0 <= args.exhaustive <= 4:
        sys.exit(f"search_probe.py: error: --exhaustive: 0 to 4 pushes (10^D sequences), got {args.exhaustive}")
    data, meta, exp, task, method = failures.load_kept(args.folder)
    if not isinstance(method.planner.planner, (mcts.MCTSConfig, mcts.RootParallelMCTS)):  # see `improvement_fn`
        sys.exit(f"search_probe.py: {meta['method']} is not MCTS")
    # The trial searched the states 0..searches-1: with the search that ended it where one did (IsTrapped's).
    searches = episode.FailureReason(int(data["failure"][0])).searches(int(data["step"][0]))
    bad = [t for t in args.steps if not 0 <= t < searches]
    if bad:
        sys.exit(f"search_probe.py: error: --steps: {bad} outside the trial's searched states 0..{searches - 1}")
    seed = meta["seeds"][0]
    spec0 = scene_lib.sample_scene(task.scene, seed=seed)
    _, push = engines.resolve_engine("mujoco")
    physics0 = exp.task_physics(task)
    print(f"{meta['config']} | {meta['task']} | {meta['method']}, seed {seed}: {len(args.steps)} states x {args.keys} keys "
          f"per variant (MuJoCo C, {jax.devices()[0].platform})")
    report = dict(meta=meta, steps=args.steps, keys=args.keys, nu=args.nu, variants={})
    for text in args.variants:
        try:
            search_config, margin, physics = parse_variant(text, method.planner, physics0)
        except ValueError as err:
            sys.exit(f"search_probe.py: error: {err}")
        spec = dataclasses.replace(spec0, pusher=dataclasses.replace(spec0.pusher, margin=margin))
        world = world_lib.cached_world(world_lib.Layout.of(spec), physics)
        model = episode.planner_search_model(world, world_lib.scene_arrays(spec), push, method.planner,
                                             num_classes=spec.num_classes)
        search = jax.jit(jax.vmap(improvement_fn(model, search_config), in_axes=(0, None)))
        t0 = time.perf_counter()
        rows = []
        for t in args.steps:
            state = world_lib.WorldState(object_poses=jnp.asarray(data["object_poses"][0, t]),
                                         pusher_pose=jnp.asarray(data["pusher_poses"][0, t]))
            # The same keys for every variant: fold the step into one base key.
            keys = jax.random.split(jax.random.fold_in(jax.random.key(0), t), args.keys)
            rows.append([float(v) for v in np.asarray(search(keys, state))])
        flat = np.array(rows).ravel()
        summary = dict(improvements=rows, median=float(np.median(flat)), below_nu=int((flat < args.nu).sum()),
                       searches=int(flat.size), seconds=time.perf_counter() - t0)
        report["variants"][text] = summary
        print(f"{text}: median {summary['median']:.3f}, under nu {args.nu:g}: {summary['below_nu']}/{flat.size} "
              f"({summary['seconds']:.0f} s)")
        for t, row in zip(args.steps, rows):
            print(f"  step {t:4d} (recorded {data['improvements'][0, t]:.3f}): {' '.join(f'{v:.3f}' for v in row)}")
    if args.exhaustive:
        world = world_lib.cached_world(world_lib.Layout.of(spec0), physics0)
        model = episode.planner_search_model(world, world_lib.scene_arrays(spec0), push, method.planner,
                                             num_classes=spec0.num_classes)
        step_fn = jax.jit(jax.vmap(model.step))
        report["exhaustive"] = {}
        print(f"exhaustive: every sequence of up to {args.exhaustive} pushes (the trial's own physics)")
        for t in args.steps:
            state = world_lib.WorldState(object_poses=jnp.asarray(data["object_poses"][0, t]),
                                         pusher_pose=jnp.asarray(data["pusher_poses"][0, t]))
            g0 = float(model.reward(state))
            best = exhaustive_best(step_fn, g0, state, args.exhaustive, world_lib.NUM_ACTIONS)
            gains = [float(mcts.relative_improvement(jnp.float32(b), jnp.float32(g0))) for b in best]
            report["exhaustive"][str(t)] = gains
            print(f"  step {t:4d} (recorded {data['improvements'][0, t]:.3f}): best within 1..{args.exhaustive} pushes "
                  f"{' '.join(f'{v:.3f}' for v in gains)}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
