"""Why trials of one cell fail: trajectories, final-state pictures, and deeper searches at the stuck state.

Runs the trials of one (task, method) cell of a config as one `evaluate.run_batch` program
(the eval harness's own scenes and keys, so seed s here starts as trial s of `pushsort eval`;
the two agree action for action until one search tips the other way, most likely on float
rounding, which differs between programs of other batch shapes: table1's 20 x 2 seed 17 agreed
for 47 actions, then this tool's run sorted and the eval's failed), keeps the whole trajectories
in ``OUT/trajectories.npz`` (a rerun with the same arguments loads them instead of simulating
again), and prints per trial:

* success, steps, the failure reason, the final reward g(x) (Eq. 7);
* the longest run of actions without contact (the paper's limit is 15, Sec. VI-A) and the
  share of actions that touched an object;
* how many searches found less than 1 % and less than 5 % relative improvement
  (g_hat - g(x)) / |g(x)|, the quantity of IsTrapped (Sec. V-B): a stuck trial shows long
  runs of them at its end.

For each failed trial it also moves the object farthest from its class mean towards that mean
(teleported) and prints g(x) and Sorted(x) along the way: whether the reward points out the
remedy. It draws every trial's final state to ``OUT/final_seed<S>.png``. For each failed trial it
then repeats the search from the state where the trial ended with bigger budgets
(``--probe NxD``: n_max N, d_max D) and prints the improvement each finds. A budget that
finds a clear improvement where n_max 500 found none says more search would free the trial;
one that finds none says the state is a trap beyond the horizon.

    python studies/_tools/failures.py table1 --task "30 objs, 4 classes" --method Ours --seeds 0 1 2 3 \\
        --engine mujoco --probe 500x3 2000x3 8000x3 500x6 --out studies/walls/failures_table1_30x4_cpu

``--checkpoint`` takes the trials from an eval's in-flight checkpoint (``inflight-*.npz`` in its results
folder) instead of simulating them: the eval's own trajectories, without the parting above. A lane keeps
the trial it finished last until the eval's next segment refills it, so copy the file while the seed is
there (the eval rewrites it every segment). A trial still in flight there is probed at its last state,
as a failed one is:

    python studies/_tools/failures.py algorithm1 --task "20 objs, 3 classes" --seeds 100 --engine mujoco \\
        --checkpoint inflight-copy.npz --probe 2000x3 --out studies/root_parallel/failures_algorithm1_20x3_cpu
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from pushsort_jax.reports import device_name, write_json
from pushsort_jax import engines, episode, experiment, mcts, scene, show
from pushsort_jax import world as world_lib
from pushsort_jax.evaluate import inflight, trials

KEPT = ("step", "success", "failure", "object_poses", "pusher_poses", "rewards", "improvements", "contacts", "actions")
"""The `episode.EpisodeState` fields kept in trajectories.npz (the rest is search-internal)."""


def load_kept(folder: str):
    """``(arrays, meta, experiment, task, method)`` of an output folder of this script: its
    ``trajectories.npz`` (the `KEPT` fields per trial, axis 0 the seeds of ``meta["seeds"]``) and
    the config cell it ran. For the scripts that read the trajectories (wall_trap.py,
    search_probe.py)."""
    data = dict(np.load(os.path.join(folder, "trajectories.npz"), allow_pickle=False))
    meta = json.loads(str(data.pop("meta")))
    exp = experiment.load_experiment(meta["config"])
    task = next(t for t in exp.tasks if t.name == meta["task"])
    method = next(m for m in exp.methods if m.name == meta["method"])
    return data, meta, exp, task, method


def save_kept(path: str, meta: dict, kept: dict) -> None:
    """Write trajectories.npz atomically (a stopped run leaves no half-written file)."""
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, meta=json.dumps(meta), **kept)
    os.replace(tmp, path)


def longest_run(flags: np.ndarray) -> int:
    """Length of the longest run of True in a 1-d bool array."""
    best = run = 0
    for f in flags:
        run = run + 1 if f else 0
        best = max(best, run)
    return best


def trial_report(out: dict, b: int, seed: int) -> dict:
    """The figures of trial ``b`` (see the module docstring)."""
    steps = int(out["step"][b])
    failure = episode.FailureReason(int(out["failure"][b]))
    improvements = out["improvements"][b, :failure.searches(steps)]  # with the search that ended the trial
    contacts = out["contacts"][b, :steps]
    return dict(
        seed=seed, success=bool(out["success"][b]), steps=steps, failure_reason=failure.label,
        initial_reward=float(out["rewards"][b, 0]), final_reward=float(out["rewards"][b, steps]),
        longest_no_contact=longest_run(~contacts), contact_share=float(contacts.mean()) if steps else 0.0,
        searches_under_1pct=int((improvements < 0.01).sum()), searches_under_5pct=int((improvements < 0.05).sum()),
    )


def stray_what_if(spec, object_poses, pusher_pose, lam: float, steps=(0.05, 0.10, 0.15, 0.20)) -> dict:
    """g(x) and Sorted(x) if the object farthest from its class mean were moved straight towards
    that mean by each of ``steps`` metres short of it, then onto it (teleported: collisions
    ignored). A steep rise says the reward points the way and the trial is stuck on reaching
    the object."""
    world = world_lib.cached_world(world_lib.Layout.of(spec), world_lib.PhysicsConfig())
    arrays = world_lib.scene_arrays(spec)
    classes = np.array([o.class_id for o in spec.objects])
    poses = np.asarray(object_poses, np.float32)
    means = np.stack([poses[classes == c, :2].mean(0) for c in range(spec.num_classes)])
    offsets = poses[:, :2] - means[classes]
    stray = int(np.argmax(np.linalg.norm(offsets, axis=1)))
    distance = float(np.linalg.norm(offsets[stray]))
    direction = -offsets[stray] / distance

    rows = []
    for step in (0.0, *(s for s in steps if s < distance), distance):
        moved = poses.copy()
        moved[stray, :2] += step * direction
        state = world_lib.WorldState(object_poses=jnp.asarray(moved), pusher_pose=jnp.asarray(pusher_pose))
        rows.append(dict(moved_m=step,
                         reward=float(episode.reward(world, arrays, state, num_classes=spec.num_classes, lam=lam)),
                         sorted=bool(episode.sorted_state(world, arrays, state, num_classes=spec.num_classes,
                                                          eps=spec.eps))))
    return dict(object=stray, class_id=int(classes[stray]), distance_to_mean_m=distance, rows=rows)


def kept_from_checkpoint(path: str, exp, engine: str, task: str, method: str, seeds: list[int]) -> dict:
    """The `KEPT` fields of ``seeds`` (axis 0 in their order) read from an in-flight checkpoint of
    `pushsort eval` (an ``inflight-*.npz`` of its results folder): the eval's own trajectories,
    action for action, where a rerun here may part from them after some actions (module docstring).

    A lane holds the trial it runs, or the one it finished last until the next segment gives it
    another; the checkpoint must be of this config, task and method (its recorded hash).
    """
    try:
        saved, arrays = inflight.read_inflight(path)
    except (OSError, ValueError, KeyError) as err:
        raise SystemExit(f"--checkpoint: {path} is not an in-flight checkpoint of pushsort eval ({err})")
    # A batch of several tasks (`pushsort eval --mix-tasks`) names them all, and each lane's in lane_tasks.
    lane_tasks = saved.get("lane_tasks") or [saved.get("task")] * len(saved["array_seeds"])
    for key, want, there in (("task", task, set(lane_tasks)), ("method", method, {saved.get("method")}),
                             ("config_hash", exp.digest(engine), {saved.get("config_hash")})):
        if want not in there:
            raise SystemExit(f"--checkpoint: {path} holds {key} {saved.get(key)!r}, not {want!r} "
                             f"(config {exp.name}, engine {engine})")
    lanes, held = saved["lanes"], saved["array_seeds"]
    ours = [lane_tasks[b] == task for b in range(len(held))]
    picked = []
    for seed in seeds:
        # A finished lane's scene stays in array_seeds (and its trajectory in the arrays) until refilled.
        found = [b for b, s in enumerate(held)
                 if ours[b] and s == seed and (lanes[b] == seed or bool(arrays["done"][b]))]
        if not found:
            there = sorted({s for b, s in enumerate(held) if ours[b] and (lanes[b] == s or bool(arrays["done"][b]))})
            raise SystemExit(f"--seeds: {seed} is in no lane of {path}; it holds seeds {there}")
        picked.append(found[0])
    kept = {k: arrays[k][picked] for k in KEPT}
    kept["wall_seconds"] = np.asarray(max(saved["clock"][b][0] for b in picked))
    return kept


def parse_probe(text: str) -> tuple[int, int]:
    try:
        n, d = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise SystemExit(f"--probe: want NxD (n_max x d_max, e.g. 2000x3), got {text!r}")
    if n < 1 or d < 0:
        raise SystemExit(f"--probe: n_max must be >= 1 and d_max >= 0, got {text!r}")
    return n, d


def probe(spec, config: episode.PlannerConfig, base: mcts.MCTSConfig, push_fn, state, budgets, keys: int,
          physics: world_lib.PhysicsConfig) -> list[dict]:
    """Search ``state`` again with each (n_max, d_max) of ``budgets`` (one tree of ``base`` each) and ``keys``
    PRNG keys, in the model the trial's own search had (`episode.planner_search_model`; ``physics`` executes)."""
    world = world_lib.cached_world(world_lib.Layout.of(spec), physics)
    model = episode.planner_search_model(world, world_lib.scene_arrays(spec), push_fn, config, num_classes=spec.num_classes)
    rows = []
    for n, d in budgets:
        config = dataclasses.replace(base, max_iterations=n, min_iterations=None, rollout_depth=d, reuse_tree=False)
        search = jax.jit(lambda key, s, c=config: mcts.search(model, c, key, s))
        for k in range(keys):
            t0 = time.perf_counter()
            res = jax.block_until_ready(search(jax.random.key(k), state))
            row = dict(n_max=n, d_max=d, key=k, improvement=float(res.improvement), best_reward=float(res.best_reward),
                       root_reward=float(res.root_reward), action=int(res.action), seconds=time.perf_counter() - t0)
            rows.append(row)
            print(f"    n_max {n:5d} d_max {d}  key {k}: improvement {row['improvement']:7.4f}  "
                  f"g_hat {row['best_reward']:8.3f}  {row['seconds']:.1f} s{' incl. compile' if k == 0 else ''}", flush=True)
    return rows


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", help="config name (e.g. table1) or path")
    p.add_argument("--task", required=True)
    p.add_argument("--method", default="Ours")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    p.add_argument("--engine", default="auto")
    p.add_argument("--probe", nargs="*", default=["500x3", "2000x3", "8000x3", "500x6"],
                   help="search budgets NxD tried again at each failed trial's last state")
    p.add_argument("--probe-keys", type=int, default=2, help="PRNG keys per probe budget")
    p.add_argument("--checkpoint", default=None, metavar="NPZ",
                   help="read the trials from this in-flight checkpoint of `pushsort eval` (an inflight-*.npz of its "
                        "results folder) instead of simulating them: the eval's own trajectories")
    p.add_argument("--out", required=True, help="directory for trajectories.npz, report.json, final_seed*.png")
    args = p.parse_args()

    exp = experiment.load_experiment(args.config)
    tasks = {t.name: t for t in exp.tasks}
    methods = {m.name: m for m in exp.methods}
    if args.task not in tasks:
        raise SystemExit(f"--task: {args.task!r} is not a task of {exp.name}; choose from {sorted(tasks)}")
    if args.method not in methods:
        raise SystemExit(f"--method: {args.method!r} is not a method of {exp.name}; choose from {sorted(methods)}")
    budgets = [parse_probe(t) for t in args.probe]
    task, method = tasks[args.task], methods[args.method]
    config, params = trials.method_config(method)
    engine_name, push_fn = engines.resolve_engine(args.engine)
    specs = [scene.sample_scene(task.scene, s) for s in args.seeds]
    os.makedirs(args.out, exist_ok=True)
    meta = dict(config=exp.name, digest=exp.digest(engine_name), task=args.task, method=args.method, seeds=args.seeds,
                engine=engine_name, device=device_name())
    if args.checkpoint:
        meta["checkpoint"] = os.path.basename(args.checkpoint)
    path = os.path.join(args.out, "trajectories.npz")
    cached = None
    if os.path.exists(path):
        cached = dict(np.load(path, allow_pickle=False))
        if json.loads(str(cached.pop("meta"))) != meta:
            cached = None  # another config, cell, seeds, engine or device: simulate again
    if cached is None and args.checkpoint:
        cached = kept_from_checkpoint(args.checkpoint, exp, engine_name, args.task, args.method, args.seeds)
        save_kept(path, meta, cached)
    if cached is None:
        print(f"{args.task} | {args.method}: {len(specs)} trials on {engine_name} ({meta['device']}) ...", flush=True)
        t0 = time.perf_counter()
        out = trials.run_batch(specs, config, seeds=args.seeds, engine=engine_name, policy_params=params,
                               physics=exp.task_physics(task), friction_noise=task.friction_noise)
        wall = time.perf_counter() - t0
        cached = {k: np.asarray(getattr(out, k)) for k in KEPT}
        cached["wall_seconds"] = np.asarray(wall)
        save_kept(path, meta, cached)
    wall = float(cached["wall_seconds"])
    if args.checkpoint:
        print(f"{args.task} | {args.method}, {len(specs)} trials from {args.checkpoint} (the eval's own run)")
    else:
        print(f"{args.task} | {args.method}, {len(specs)} trials, {engine_name} on {meta['device']}: {wall:.0f} s "
              f"for the batch (the trials run in lock step)")

    reports = []
    print(f"{'seed':>5} {'sorted':>6} {'steps':>5} {'failure':>14} {'g end':>8} {'no-contact run':>14} "
          f"{'contact':>7} {'imp<1%':>6} {'imp<5%':>6}")
    for b, (seed, spec) in enumerate(zip(args.seeds, specs)):
        r = trial_report(cached, b, seed)
        reports.append(r)
        print(f"{seed:5d} {str(r['success']):>6} {r['steps']:5d} {r['failure_reason']:>14} {r['final_reward']:8.2f} "
              f"{r['longest_no_contact']:14d} {r['contact_share']:7.0%} {r['searches_under_1pct']:6d} "
              f"{r['searches_under_5pct']:6d}")
        t = r["steps"]
        show.save_png(os.path.join(args.out, f"final_seed{seed}.png"), spec, cached["object_poses"][b, t],
                      cached["pusher_poses"][b, t],
                      title=f"seed {seed}: {'sorted' if r['success'] else r['failure_reason']} after {t} steps")
    for b, r in enumerate(reports):
        if r["success"] or not budgets:
            continue
        t = r["steps"]
        print(f"seed {r['seed']}: the search again at its last state (step {t}, g {r['final_reward']:.3f}):")
        state = world_lib.WorldState(object_poses=jnp.asarray(cached["object_poses"][b, t]),
                                     pusher_pose=jnp.asarray(cached["pusher_poses"][b, t]))
        what_if = stray_what_if(specs[b], cached["object_poses"][b, t], cached["pusher_poses"][b, t], config.lam)
        r["stray_what_if"] = what_if
        print(f"    object {what_if['object']} (class {what_if['class_id']}) lies {what_if['distance_to_mean_m'] * 100:.0f} cm "
              f"from its class mean; moved towards it (teleported): " + ", ".join(
                  f"{w['moved_m'] * 100:.0f} cm g {w['reward']:.2f}{' sorted' if w['sorted'] else ''}" for w in what_if["rows"]))
        planner = config.planner
        if isinstance(planner, mcts.RootParallelMCTS):
            planner = planner.search  # the budgets are one tree's
        if not isinstance(planner, mcts.MCTSConfig):
            print("    (not an MCTS method: no probe)")
            continue
        r["probe"] = probe(specs[b], config, planner, push_fn, state, budgets, args.probe_keys, exp.task_physics(task))
    write_json(os.path.join(args.out, "report.json"), dict(meta, wall_seconds=wall, trials=reports))


if __name__ == "__main__":
    main()
