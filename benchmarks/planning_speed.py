"""Planning seconds per action at the paper's Table I setting, and the share spent in physics.

20 cubes, 2 classes, n_max 500, d_max 3 (Sec. VI-B), K swept. For each engine and K:

* ``search``: one MCTS call (jit, vmapped over ``--trials`` independent root states) timed
  after compilation; seconds per action = call time (all trials plan in parallel).
* ``physics``: on the host engines (MuJoCo C, Box2D), the seconds the search's own pushes took
  in the engine's host callback, over the timed rounds; its share of the search time is what
  the tree bookkeeping leaves for physics. Not measured (None) on the other engines: replaying
  other pushes (random actions from the first root) misstates models that skip contact-free pushes.
* episodes per hour for the batch: trials / (seconds per action x steps per episode), with
  the paper's 36.1 steps (Table I, Ours, 20 cubes, 2 classes) unless ``--steps`` is given.

The paper's planner: 2.16 s per action on 8 threads of an i7-7820X (Sec. VI-E).

    python benchmarks/planning_speed.py --engine mujoco --leaves 1 8 32 128 --trials 1 --json out/plan.json

On a GPU (``pip install -e ".[cuda]"``), the issue's table: warp against the C engine on the
host's cores, 1 trial at K 8-512 and batches of trials at K 8-64, in one run:

    python benchmarks/planning_speed.py --engine warp mujoco --trials 1 --leaves 8 64 512 --json out/plan1.json
    python benchmarks/planning_speed.py --engine warp mujoco --trials 64 256 --leaves 8 64 --json out/plan_lanes.json

Each row: engine, leaves, trials, seconds_per_action, trial_actions_per_s (trials planned per
second), physics_share. ``--iterations`` takes several n_max; with ``--target-seconds 2.16`` it
then prints the largest n_max that plans an action within the paper's latency, per engine, K and
trial count (the "Ours-GPU" setting):

    python benchmarks/planning_speed.py --engine warp --trials 1 --leaves 64 256 \
        --iterations 2000 4000 8000 16000 --target-seconds 2.16 --json out/ours_gpu.json

``--time-budget S`` skips the configurations that would start after S
seconds, so a long sweep ends cleanly with the rows it has.

``--models`` plans in other physics models than the one that executes
(`episode.PlannerConfig.planning_physics`; each a `world.PhysicsConfig.parse` string, ``exact``
for the execution model; ``PLANNING|ROLLOUTS`` also gives the truncated rollouts' own physics,
`episode.PlannerConfig.rollout_physics`): every model's search is timed in the same run, rounds interleaved, and
each row gets its ratio to the exact model's seconds per action (``speedup_vs_exact``) and, on the
host engines, the share of the search's pushes that were simulated (``simulated_share``: blocked
pushes and, with ``skip_contact_free=true``, contact-free ones are not).

``--engine noop`` plans with a transition that simulates nothing (`noop_push`): its seconds
per action are the search's own cost, the baseline that no cheaper physics can go under:

    python benchmarks/planning_speed.py --engine noop mujoco --trials 1 --leaves 8 64 256 --json out/search_only.json

``--trees T`` plans with T root-parallel trees of n_max each (`mcts.RootParallelMCTS`; 8 is
configs/algorithm1.py's "Ours"), whose pushes share every engine call. ``--episode FOLDER``
plans from the states a recorded episode visited (`benchmarks/failures.py`'s output, its first
kept trial, at ``--at-steps``) instead of fresh scenes, one state at a time: a fresh scene's
pusher starts clear of the objects, so more of its pushes touch nothing than mid-episode.

The issue's comparison at Table I's setting (one tree, and the paper's 8 threads as 8 trees), on
the CPU and, with ``pip install -e ".[cuda]"``, on a GPU:

    python benchmarks/planning_speed.py --engine mujoco --trials 1 --leaves 8 --trees 1 8 --repeats 5 \
        --episode benchmarks/results/failures_table1_20x2_cpu --at-steps 0 20 40 \
        --models exact sleep_resting=true,skip_contact_free=true \
        "sleep_resting=true,skip_contact_free=true|push_steps=12,settle_steps=2,sleep_resting=true,skip_contact_free=true" \
        --json benchmarks/results/planning_model_cpu.json
    python benchmarks/planning_speed.py --engine warp --trials 1 --leaves 8 64 --trees 1 8 --repeats 3 \
        --models exact "exact|push_steps=12,settle_steps=2" --json out/planning_model_gpu.json

(Warp steps a whole batch at once, so ``skip_contact_free`` saves it nothing, and only MuJoCo C
sleeps; Warp answers those pushes as the C engine does, so its cheap model is the rollouts' 14
substeps alone.)

``--policies uniform learned`` plans with each rollout policy pi_roll in the same run, rounds
interleaved as the models' are (``uniform`` is pi_roll^0, Sec. V-C; any other name is what
`policy.load_policy` takes: the shipped ``learned``, an exported file, a run directory); each row
gets its time as a multiple of the uniform policy's (``slowdown_vs_uniform``, paired by round).
Fig. 6's comparison (the paper: 3.09 s random, 4.37 s learned, 1.41x), 20 cubes and one obstacle:

    python benchmarks/planning_speed.py --engine mujoco --objects 20 --obstacles 1 --trials 1 --leaves 8 \
        --policies uniform learned --repeats 2 --json out/planning_policies.json
"""

from __future__ import annotations

import argparse
import itertools
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import pushsort_jax as P
from pushsort_jax.pytree import stack
from pushsort_jax import engines, episode as E, mcts as M
from pushsort_jax.engines import common
from pushsort_jax import scene as S
from pushsort_jax import world as world_lib

from gpu_engines import device_name, write_json

PAPER_SECONDS_PER_ACTION = 2.16


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--engine", nargs="+", default=["auto"])
    p.add_argument("--objects", type=int, default=20)
    p.add_argument("--classes", type=int, default=2)
    p.add_argument("--obstacles", type=int, default=0, help="static obstacles per scene (Fig. 5-6 use 1-3)")
    p.add_argument("--policies", nargs="+", default=["uniform"],
                   help="rollout policies: uniform (pi_roll^0) or a learned one by policy.load_policy's names")
    p.add_argument("--iterations", type=int, nargs="+", default=[500],
                   help="n_max values (the paper's: 500); several give the sweep that --target-seconds reads")
    p.add_argument("--target-seconds", type=float, default=None,
                   help="latency budget per action (the paper's: 2.16): print the largest n_max within it per engine, K "
                        "and trial count")
    p.add_argument("--depth", type=int, default=3)
    p.add_argument("--trees", type=int, nargs="+", default=[1],
                   help="root-parallel trees of n_max each (mcts.RootParallelMCTS; 1: one tree, mcts.search); "
                        "configs/algorithm1.py's Ours is 8")
    p.add_argument("--leaves", type=int, nargs="+", default=[1, 8, 32, 128])
    p.add_argument("--trials", type=int, nargs="+", default=[1])
    p.add_argument("--time-budget", type=float, default=None, help="seconds; later configurations are skipped")
    p.add_argument("--warp-graph-modes", nargs="+", default=None,
                   help="with --engine warp: run it once per CUDA-graph mode (JAX, WARP, WARP_STAGED, NONE, ...)")
    p.add_argument("--warp-settings", nargs="+", default=None, metavar="FIELD=VALUE,...",
                   help="warp engines of these `engines.warp.WarpSettings` (each a row, e.g. compact=false "
                        "compact=true,count_pushes=true; 'default' for the defaults), timed in the same run")
    p.add_argument("--models", nargs="+", default=["exact"],
                   help="physics models to plan in (world.PhysicsConfig.parse strings, 'exact' = the execution "
                        "model), timed in interleaved rounds; rows get speedup_vs_exact")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--steps", type=float, default=36.1, help="steps per episode for episodes/hour")
    p.add_argument("--episode", default=None,
                   help="an output folder of benchmarks/failures.py: plan from the states its first kept trial visited "
                        "(--at-steps) instead of fresh scenes; with --trials 1")
    p.add_argument("--at-steps", type=int, nargs="+", default=[0, 10, 20, 30, 40],
                   help="with --episode: the recorded steps to plan from; each row is the mean over them")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    for name, values in (("--trials", args.trials), ("--leaves", args.leaves), ("--iterations", args.iterations),
                         ("--trees", args.trees)):
        if min(values) < 1:
            p.error(f"{name} must be at least 1, got {min(values)}")
    resolved = []
    for e in args.engine:
        if e == "noop":
            resolved.append(("noop", noop_push))
            continue
        name, push_fn = engines.resolve_engine(e)  # one clear error if unavailable
        if name == "warp" and (args.warp_graph_modes or args.warp_settings):
            from pushsort_jax.engines import warp
            resolved += [(f"warp[{mode}]", warp.make_push(warp.WarpSettings(graph_mode=mode)))
                         for mode in args.warp_graph_modes or ()]
            for text in args.warp_settings or ():
                try:
                    settings = warp.WarpSettings.parse(text)
                except ValueError as err:
                    p.error(f"--warp-settings: {err}")
                resolved.append((f"warp[{text}]", warp.make_push(settings)))
        else:
            resolved.append((name, push_fn))
    try:
        models = [(text, parse_model(text)) for text in args.models]
    except ValueError as err:
        p.error(f"--models: {err}")
    rollouts = load_policies(args.policies, p)
    if len(models) > 1 and len(rollouts) > 1:
        p.error("--models and --policies: compare several of one of them at a time")
    episode_roots = None
    if args.episode is not None:
        if args.trials != [1]:
            p.error("--episode plans from one recorded state at a time: use --trials 1")
        specs_all, world, episode_roots = recorded_roots(args.episode, args.at_steps, p)
        args.objects, args.classes = specs_all[0].num_objects, specs_all[0].num_classes
    else:
        dist = S.SceneDistribution(num_objects=args.objects, num_classes=args.classes, num_obstacles=args.obstacles)
        specs_all = S.sample_scenes(dist, range(max(args.trials)), workers=None)  # in processes on a many-core host
        world = P.make_world(specs_all[0])
    print(f"device: {device_name()}   host CPUs: {os.cpu_count()}   engines: {', '.join(e for e, _ in resolved)}   "
          f"{args.objects} objects, {args.classes} classes, {args.obstacles} obstacles, n_max {' '.join(map(str, args.iterations))}, d_max {args.depth}", flush=True)
    rows = []
    start = time.perf_counter()
    for trials in args.trials:
        specs = specs_all[:trials]
        arrays = stack([P.scene_arrays(s) for s in specs])
        roots = episode_roots or [(arrays, stack([P.initial_state(s) for s in specs]))]
        keys = jax.random.split(jax.random.key(0), trials)
        for k, n, trees, (engine, push_fn) in itertools.product(args.leaves, args.iterations, args.trees, resolved):
            if args.time_budget is not None and time.perf_counter() - start > args.time_budget:
                print(f"time budget of {args.time_budget:.0f} s reached: skipping {engine} K {k} n_max {n} x {trees} "
                      f"tree(s), {trials} trial(s)", flush=True)
                continue
            for row in measure(world, models, engine, push_fn, roots, keys, k, n, trials, args, trees, rollouts):
                rows.append(row)
                model = f" [{row['model']}]" if len(models) > 1 else f" [{row['policy']}]" if len(rollouts) > 1 else ""
                forest = f" x {trees} trees" if trees > 1 else ""
                ratio = (f" | {row['speedup_vs_exact']:5.2f}x the exact model (per round: median "
                         f"{row['paired_ratio_median']:.2f}x, quartiles {row['paired_ratio_quartiles'][0]:.2f}-"
                         f"{row['paired_ratio_quartiles'][1]:.2f}x)") if "speedup_vs_exact" in row else ""
                if "slowdown_vs_uniform" in row:
                    ratio = (f" | {row['slowdown_vs_uniform']:5.2f}x the uniform policy's time (per round: median "
                             f"{row['paired_ratio_median']:.2f}x)")
                share = row["simulated_share"]
                simulated = "" if share is None else f"{100 * share:4.1f}% of pushes simulated | "
                physics = ("" if row["physics_share"] is None else
                           f"physics {row['physics_seconds']:8.3f} s = {100 * row['physics_share']:5.1f}% | ")
                print(f"{engine:10s}{model} {trials:5d} trial(s) K {k:4d} n_max {n:6d}{forest}: {row['seconds_per_action']:8.3f} "
                      f"s/action (compile {row['compile_s']:.0f} s, {row['waves']} waves) | {row['trial_actions_per_s']:8.2f} "
                      f"trial-actions/s | {physics}"
                      f"{simulated}"
                      f"paper 2.16 s / ours = {row['speedup_vs_paper']:6.2f}x{ratio}", flush=True)
            if args.json:
                write_json(args.json, dict(device=device_name(), host_cpus=os.cpu_count(), args=vars(args), rows=rows))
    if args.target_seconds is not None:
        fits = largest_within(rows, args.target_seconds)
        for (engine, trials, k), row in fits.items():
            if row is None:
                print(f"{engine} {trials} trial(s) K {k}: no n_max of the sweep fits {args.target_seconds} s per action")
            else:
                print(f"{engine} {trials} trial(s) K {k}: n_max {row['iterations']} fits {args.target_seconds} s per action "
                      f"({row['seconds_per_action']:.3f} s; {row['iterations'] / 500:.1f}x the paper's n_max 500, which "
                      f"took it {PAPER_SECONDS_PER_ACTION} s)")
        if args.json:
            write_json(args.json, dict(device=device_name(), host_cpus=os.cpu_count(), args=vars(args), rows=rows,
                                       largest_within_target={f"{e}|{t}|{k}": None if r is None else r["iterations"]
                                                              for (e, t, k), r in fits.items()}))


def noop_push(world, arrays, state, action):
    """``--engine noop``: a transition that simulates nothing, so that a search's time is its own
    (tree, masks, rewards, rollout policy): the pusher jumps to its target, the objects stay, no
    contact. Blocked pushes and validity are judged as every engine judges them
    (`engines.common.finish_push`)."""
    blocked = world_lib.path_blocked(world, arrays, state.pusher_pose, action)
    end = world_lib.target_pose(world, state.pusher_pose, action)
    poses = jnp.concatenate([end[None], state.object_poses], 0)
    zero = jnp.zeros((), poses.dtype)
    return common.finish_push(world, state, blocked, poses, jnp.zeros((), bool), zero, zero)


def load_policies(names: list[str], p: argparse.ArgumentParser) -> list[tuple[str, object, object]]:
    """``--policies`` as ``(name, rollout, params)``: ``uniform`` is `episode.uniform_rollout`
    (no weights), any other name a learned policy (`policy.load_policy`), one clear error if it
    does not load."""
    out = []
    for name in names:
        if name == "uniform":
            out.append((name, E.uniform_rollout, None))
            continue
        from pushsort_jax import policy as policy_lib

        try:
            rollout, params = policy_lib.load_policy(name)
        except (ValueError, OSError) as err:
            p.error(f"--policies: {err}")
        out.append((name, rollout, params))
    return out


def parse_model(text: str) -> "E.PlannerConfig":
    """A ``--models`` entry as the `episode.PlannerConfig` fields it sets: ``PLANNING`` (the
    search's physics, `world.PhysicsConfig.parse`) or ``PLANNING|ROLLOUTS`` (the truncated rollouts'
    own physics besides: `episode.PlannerConfig.rollout_physics`)."""
    planning, _, rollouts = text.partition("|")
    return E.PlannerConfig(planning_physics=P.PhysicsConfig.parse(planning),
                           rollout_physics=P.PhysicsConfig.parse(rollouts) if rollouts else None)


def largest_within(rows: list[dict], seconds: float) -> dict:
    """``{(engine, trials, K): the row of the largest n_max with seconds_per_action <= seconds}`` (None if none).

    A row planned in another model than the exact one (``--models``) counts as engine ``"ENGINE[MODEL]"``.
    """
    fits = {}
    for row in rows:
        model = row.get("model", "exact")
        key = (row["engine"] if model == "exact" else f"{row['engine']}[{model}]", row["trials"], row["leaves"])
        best = fits.setdefault(key, None)
        if row["seconds_per_action"] <= seconds and (best is None or row["iterations"] > best["iterations"]):
            fits[key] = row
    return fits


def recorded_roots(folder: str, steps: list[int], p: argparse.ArgumentParser):
    """``(specs, world, roots)`` for ``--episode``: the first kept trial of a
    `benchmarks/failures.py` folder, and one root ``(arrays [1], state [1])`` per recorded step."""
    import failures

    data, meta, exp, task, _ = failures.load_kept(folder)
    spec = S.sample_scene(task.scene, seed=meta["seeds"][0])
    last = int(data["step"][0])
    if max(steps) > last or min(steps) < 0:
        p.error(f"--at-steps: the recorded trial has steps 0-{last}, got {' '.join(map(str, steps))}")
    world = world_lib.cached_world(world_lib.Layout.of(spec), exp.task_physics(task))
    arrays = stack([P.scene_arrays(spec)])
    roots = [(arrays, stack([world_lib.WorldState(object_poses=jnp.asarray(data["object_poses"][0, t]),
                                          pusher_pose=jnp.asarray(data["pusher_poses"][0, t]))]))
             for t in steps]
    print(f"planning from steps {' '.join(map(str, steps))} of {meta['task']} seed {meta['seeds'][0]} ({folder})", flush=True)
    return [spec], world, roots


def timed_callbacks(push_fn, worlds) -> list | None:
    """The host simulators of ``worlds`` on a host engine, each timing its callback
    (``host_seconds``, cumulative) from the next trace on; None on the other engines."""
    if not hasattr(push_fn, "simulator"):
        return None
    sims = list({id(s): s for s in (push_fn.simulator(w) for w in worlds)}.values())
    if not all(hasattr(sim, "host_push") for sim in sims):
        return None  # the Warp engine's simulator runs on the device: no host callback to time
    for sim in sims:
        if "host_push" in vars(sim):
            continue  # already timed

        def host_push(*a, _inner=sim.host_push, _sim=sim, **kw):
            t0 = time.perf_counter()
            try:
                return _inner(*a, **kw)
            finally:
                _sim.host_seconds += time.perf_counter() - t0

        sim.host_seconds, sim.host_push = 0.0, host_push
    return sims


def measure(world, models, engine, push_fn, roots, keys, k, iterations, trials, args, trees=1,
            rollouts=(("uniform", E.uniform_rollout, None),)) -> list[dict]:
    """One search per trial (vmapped, timed after compilation) and its pushes alone, per model.

    ``roots``: the ``(arrays, states)`` batches (``trials`` each) to plan from; a round times one
    search from each, and seconds per action is the mean over them.

    ``rollouts``: the ``(name, rollout, params)`` policies of `load_policies`; every model plans
    with each of them.

    ``trees > 1``: each trial plans with ``trees`` root-parallel trees of ``iterations``
    (`mcts.RootParallelMCTS`), whose pushes share every engine call (trials x trees x K wide).

    Each model's search gets the closed loop's model (`episode.planner_search_model`: it simulates in
    that model's world, its rollouts in `episode.rollout_world`, with the execution world's action mask). The models' timing rounds are
    interleaved (round r times every model once), so that a load on a shared machine falls on
    all of them alike; a model's seconds per action is the median of its rounds.
    """
    config = M.MCTSConfig(max_iterations=iterations, num_leaves=k, rollout_depth=args.depth)
    forest = M.RootParallelMCTS(config, num_trees=trees) if trees > 1 else None
    runs = []
    for (text, planner), (policy_name, rollout, params) in itertools.product(models, rollouts):
        plan_world, roll_world = E.planning_world(world, planner), E.rollout_world(world, planner)  # for the report
        clocks = timed_callbacks(push_fn, (plan_world, roll_world))  # before the search is traced

        def plan(a, s, key, params, planner=planner, rollout=rollout):
            model = E.planner_search_model(world, a, push_fn, planner, num_classes=args.classes)
            policy = rollout(params, plan_world, a)  # as episode.episode_step builds pi_roll
            if forest is None:
                out = M.search(model, config, key, s, policy)
                return out.action, out.best_reward, out.num_waves
            # The forest's trees run in lock step: one engine call per wave and step of the longest.
            outs = forest.searches(model, key, s, policy)
            plan = M.merge_roots(outs, config.variant)
            return plan.action, plan.best_reward, jnp.max(outs.num_waves)

        # The weights are an argument, not constants of the program (as in the closed loop).
        jitted = jax.jit(jax.vmap(plan, in_axes=(0, 0, 0, None)))
        search = lambda a, s, k, jitted=jitted, params=params: jitted(a, s, k, params)  # noqa: E731
        t0 = time.perf_counter()
        _, _, waves = jax.block_until_ready(search(*roots[0], keys))
        runs.append(dict(model=text, policy=policy_name, physics=planner.planning_physics, world=plan_world,
                         roll_world=roll_world, search=search,
                         compile_s=time.perf_counter() - t0, waves=int(np.max(np.asarray(waves))), times=[],
                         simulated=0, calls=0, clocks=clocks, host_s=0.0))
    counted = hasattr(push_fn, "num_simulated")  # the host engines count the pushes they simulate
    for r in range(args.repeats):
        round_keys = jax.random.split(jax.random.key(r + 1), trials)
        for run in runs:
            before = push_fn.num_simulated if counted else 0
            clock_before = sum(c.host_seconds for c in run["clocks"]) if run["clocks"] else 0.0
            t0 = time.perf_counter()
            for arrays, states in roots:
                _, _, waves = jax.block_until_ready(run["search"](arrays, states, round_keys))
                run["calls"] += int(np.max(np.asarray(waves))) * (1 + args.depth)
            run["times"].append((time.perf_counter() - t0) / len(roots))
            if run["clocks"]:
                run["host_s"] += sum(c.host_seconds for c in run["clocks"]) - clock_before
            run["simulated"] += push_fn.num_simulated - before if counted else 0
    rows = []
    for run in runs:
        search_s = float(np.median(run["times"]))
        # Pushes simulated per push the search asked for (blocked and skipped contact-free ones are not).
        simulated_share = run["simulated"] / (run["calls"] * trials * trees * k) if counted else None
        # The search's own pushes in the engine's host callback, per action (a round plans from every root
        # once); None where the engine has no host callback to time. Not clipped: a share above 1 is a bug.
        rounds = len(run["times"]) * len(roots)
        physics_s = run["host_s"] / rounds if run["clocks"] else None
        physics_share = physics_s / float(np.mean(run["times"])) if run["clocks"] else None
        rows.append(dict(engine=engine, model=run["model"], policy=run["policy"], substeps=run["physics"].num_substeps,
                         rollout_substeps=run["roll_world"].physics.num_substeps,
                         timestep=run["physics"].timestep, leaves=k, iterations=iterations, trees=trees, trials=trials,
                         seconds_per_action=search_s, round_seconds=run["times"],
                         trial_actions_per_s=trials / search_s, physics_share=physics_share,
                         compile_s=run["compile_s"], waves=run["waves"], physics_seconds=physics_s,
                         simulated_share=simulated_share,
                         speedup_vs_paper=PAPER_SECONDS_PER_ACTION / search_s,
                         episodes_per_hour=trials * 3600.0 / (search_s * args.steps)))
    uniform = [row for row in rows if row["policy"] == "uniform"]
    exact = [row for row in rows if row["model"] == "exact"]
    if len(rollouts) > 1 and uniform:
        for row in rows:
            row["slowdown_vs_uniform"] = row["seconds_per_action"] / uniform[0]["seconds_per_action"]
            _paired_ratios(row, np.asarray(row["round_seconds"]) / np.asarray(uniform[0]["round_seconds"]))
    elif exact:
        base = np.asarray(exact[0]["round_seconds"])
        for row in rows:
            row["speedup_vs_exact"] = exact[0]["seconds_per_action"] / row["seconds_per_action"]
            # Round r timed every model once, back to back: its ratio shares that round's load on a
            # shared host, so the ratios' median and quartiles say how far the median ratio can be trusted.
            _paired_ratios(row, base / np.asarray(row["round_seconds"]))
    return rows


def _paired_ratios(row: dict, paired: np.ndarray) -> None:
    """A row's per-round ratios to its baseline (round r timed every configuration once, back to
    back), with their median and quartiles."""
    row["paired_ratios"] = paired.tolist()
    row["paired_ratio_median"] = float(np.median(paired))
    row["paired_ratio_quartiles"] = [float(np.percentile(paired, 25)), float(np.percentile(paired, 75))]


if __name__ == "__main__":
    main()
