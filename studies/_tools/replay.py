"""Replay an eval's trials from its results lines: its executed actions through the engine that executed them.

`pushsort eval` writes each trial's executed actions (``actions``) and its end state
(``final_object_poses``, ``final_pusher_pose``) into its line. This script takes the trial's scene
from the results folder's scene file (the eval's own; drawn again by its seed where the file lacks it,
and the folder is left as it is), executes the
actions one by one with the executing engine of the line (``mujoco`` for ``warp+mujoco``: the search
ran in Warp, every executed push in MuJoCo C, which answers the same push the same way on any
machine), and checks the replay against the line: g(x) after every action (Eq. 7) against the
line's ``rewards``, and the end state against its poses. A GPU run's trials can then be looked at
on a CPU: the final state's picture (``OUT/final_seed<S>.png``), and the trajectories in
``OUT/trajectories.npz`` in `failures.py`'s format, so that `search_probe.py` searches the states a
trial stalled in again:

    python studies/_tools/replay.py results/eval_table1_gpu --task "20 objs, 3 classes" --method Ours \\
        --seeds 169 --out studies/root_parallel/replay_table1_gpu_20x3_seed169
    python studies/_tools/search_probe.py studies/root_parallel/replay_table1_gpu_20x3_seed169 --steps 15 18

A line written before the eval recorded its actions cannot be replayed (say so, one line). An
engine whose answers differ from run to run (Warp on a GPU) is replayed all the same, and the
check says where the replay parts from the line.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

from pushsort_jax import engines, experiment, show
from pushsort_jax.evaluate import results as results_lib
from pushsort_jax.evaluate.trials import _TaskScenes, lane_arrays
from pushsort_jax.failures import FailureReason
from pushsort_jax.reports import device_name

REWARD_RTOL = 1e-4
"""g(x) agrees to this relative tolerance: a mixed batch's lines computed it with the batch's class
count (empty classes add nothing to g but round-off, `objective.reward_terms`)."""

POSE_ATOL = 2e-6
"""The end state agrees to this (m, rad): the line keeps its poses to the micrometre."""


def replay_trial(step, g, scene_arrays, execute_arrays, state, actions):
    """``(object_poses [T + 1, N, 3], pusher_poses [T + 1, 3], rewards [T + 1], valid [T])`` of the
    state after each of ``actions``, as the closed loop (`episode.episode_step`) records them: an
    invalid push's state is recorded, and the trial ends there. ``step(execute_arrays, state,
    action)`` and ``g(scene_arrays, state)``: the executing push and the reward, jitted once for
    every trial of a task."""
    poses, pusher, rewards, valid = [state.object_poses], [state.pusher_pose], [g(scene_arrays, state)], []
    for a in actions:
        nxt, info = step(execute_arrays, state, jnp.int32(a))
        poses.append(nxt.object_poses)
        pusher.append(nxt.pusher_pose)
        rewards.append(g(scene_arrays, nxt))
        valid.append(bool(info.valid))
        if not info.valid:
            break
        state = nxt
    return (np.stack([np.asarray(p) for p in poses]), np.stack([np.asarray(p) for p in pusher]),
            np.asarray([float(r) for r in rewards]), np.asarray(valid))


def check(line: dict, poses, pusher, rewards) -> str | None:
    """None if the replay is the line's trial, else where it parts from it (one line)."""
    recorded = np.asarray(line["rewards"], np.float64)
    n = min(len(recorded), len(rewards))
    off = ~np.isclose(rewards[:n], recorded[:n], rtol=REWARD_RTOL, atol=1e-6)
    if off.any():
        t = int(np.argmax(off))
        return f"g(x) after action {t}: {rewards[t]:.6g} replayed, {recorded[t]:.6g} recorded"
    if len(rewards) != len(recorded):
        return f"{len(rewards) - 1} actions replayed, {len(recorded) - 1} recorded"
    end = np.asarray(line["final_object_poses"])
    gap = float(max(np.abs(poses[-1] - end).max(), np.abs(pusher[-1] - np.asarray(line["final_pusher_pose"])).max()))
    if gap > POSE_ATOL:
        return f"end state {gap:.2e} from the recorded one"
    return None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", help="a results folder of `pushsort eval` (results.jsonl, experiment.json, scenes-*.json)")
    p.add_argument("--task", required=True)
    p.add_argument("--method", default="Ours")
    p.add_argument("--seeds", type=int, nargs="+", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--config", default=None,
                   help="the config's name or .py path (default: the name in the folder's experiment.json)")
    args = p.parse_args(argv)
    if args.config is None:
        with open(os.path.join(args.folder, "experiment.json")) as f:
            args.config = json.load(f)["name"]
    try:
        exp = experiment.load_experiment(args.config)
    except ValueError as err:
        p.error(f"--config: {err}")
    name = exp.name
    task = next((t for t in exp.tasks if t.name == args.task), None)
    method = next((m for m in exp.methods if m.name == args.method), None)
    if task is None or method is None:
        p.error(f"--task/--method: {args.task!r} | {args.method!r} is no cell of config {name}")
    lines = {r["seed"]: r for r in results_lib.load_results(args.folder)
             if r["task"] == args.task and r["method"] == args.method}
    missing = [s for s in args.seeds if s not in lines]
    if missing:
        p.error(f"--seeds: no line of {args.task} | {args.method} for seeds {missing} in {args.folder}")
    old = [s for s in args.seeds if "actions" not in lines[s]]
    if old:
        p.error(f"--seeds: the lines of seeds {old} predate the recorded actions: they cannot be replayed")
    engine = {lines[s]["engine"] for s in args.seeds}
    if len(engine) > 1:
        p.error(f"--seeds: their lines ran on several engines ({', '.join(sorted(engine))}): replay one at a time")
    engine = engine.pop()
    if {lines[s]["config_hash"] for s in args.seeds} != {exp.digest(engine)}:
        print(f"note: the lines' config hash is not config {name}'s today ({exp.digest(engine)}); replaying with today's",
              file=sys.stderr)
    _, plan_push, execute_push = engines.resolve_pair(engine)
    push = execute_push or plan_push
    physics = exp.task_physics(task)
    # The folder's own scenes where its scene file has them, else drawn; the folder is not written.
    scenes = _TaskScenes.build(task, args.seeds, physics, cache_dir=args.folder, keep=False)
    world, config = scenes.world, method.planner
    step = jax.jit(lambda arrays, state, action: push(world, arrays, state, action))
    g = jax.jit(lambda arrays, state: config.reward_fn(world, arrays, state, num_classes=task.scene.num_classes,
                                                      lam=config.lam))

    os.makedirs(args.out, exist_ok=True)
    kept, parted = [], 0
    print(f"{name} | {args.task} | {args.method}: {len(args.seeds)} trial(s) of {args.folder}, executed on "
          f"{engine} and replayed on {engine.split('+')[-1]} ({device_name()})", flush=True)
    for seed in args.seeds:
        line, spec = lines[seed], scenes.specs[seed]
        arrays, states, _, execute = lane_arrays([(spec, seed, task.friction_noise)])
        one = lambda tree: jax.tree.map(lambda x: jnp.asarray(x[0]), tree)  # noqa: E731 - a batch of one
        poses, pusher, rewards, valid = replay_trial(step, g, one(arrays), one(execute), one(states), line["actions"])
        problem = check(line, poses, pusher, rewards)
        parted += problem is not None
        steps = len(line["actions"])
        show.save_png(os.path.join(args.out, f"final_seed{seed}.png"), spec, poses[-1], pusher[-1],
                      title=f"{args.task}, seed {seed}: {line['failure_reason']} after {steps} actions, "
                            f"g(x) = {rewards[-1]:.2f}")
        print(f"seed {seed}: {'sorted' if line['success'] else line['failure_reason']} after {steps} actions, "
              f"g(x) {rewards[0]:.2f} -> {rewards[-1]:.2f}; replay "
              f"{'= the eval trial' if problem is None else 'parts from the eval trial: ' + problem}", flush=True)
        kept.append(dict(step=steps, success=line["success"], failure=int(FailureReason.from_label(line["failure_reason"])),
                         object_poses=poses, pusher_poses=pusher, rewards=rewards,
                         improvements=np.asarray(line["improvements"], np.float32),
                         actions=np.asarray(line["actions"], np.int32)))
    _save(args.out, dict(config=args.config, digest=exp.digest(engine), task=args.task, method=args.method, seeds=args.seeds,
                         engine=engine, device=device_name(), replayed_from=args.folder), kept)
    print(f"wrote {os.path.join(args.out, 'trajectories.npz')} and {len(kept)} picture(s)"
          + (f"; {parted} replay(s) parted from the eval's trial" if parted else ""))
    return 1 if parted else 0


def _save(out: str, meta: dict, kept: list[dict]) -> None:
    """`failures.py`'s trajectories.npz: the `failures.KEPT` fields, axis 0 the seeds, padded to the longest."""
    from pushsort_jax.studies._tools import failures

    horizon = max(len(k["rewards"]) for k in kept)

    def pad(x, n, fill=0):
        x = np.asarray(x)
        return np.concatenate([x, np.full((n - len(x),) + x.shape[1:], fill, x.dtype)]) if len(x) < n else x

    arrays = dict(
        step=np.asarray([k["step"] for k in kept], np.int32),
        success=np.asarray([k["success"] for k in kept]),
        failure=np.asarray([k["failure"] for k in kept], np.int32),
        object_poses=np.stack([pad(k["object_poses"], horizon) for k in kept]),
        pusher_poses=np.stack([pad(k["pusher_poses"], horizon) for k in kept]),
        rewards=np.stack([pad(k["rewards"], horizon) for k in kept]),
        improvements=np.stack([pad(k["improvements"], horizon) for k in kept]),
        contacts=np.zeros((len(kept), horizon - 1), bool),  # not in the lines
        actions=np.stack([pad(k["actions"], horizon - 1, -1) for k in kept]),
    )
    assert set(arrays) == set(failures.KEPT)
    failures.save_kept(os.path.join(out, "trajectories.npz"), meta, arrays)


if __name__ == "__main__":
    sys.exit(main())
