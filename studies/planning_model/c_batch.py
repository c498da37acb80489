"""The C engine's two ways to step a batch of pushes: ``mujoco.rollout`` against ``mujoco.batch.Batch``.

The same aimed pushes (`scene.sample_aimed_scenes`), the same trial models
(`mujoco_c.trial_model`) and the same mocap controls (`common.host_mocap_controls`), on the
same thread count, in interleaved rounds (median of each):

* ``rollout``: `mujoco_c.Simulator.simulate`, what the engine does (one ``Rollout.rollout``
  call over all pushes, the controls of every substep given up front);
* ``batch``: ``mujoco.batch.Batch`` with the trial models set per simulation; the mocap
  pose of each substep is written for all simulations, then ``step()`` advances them all.

Also checks that both end in the same final poses. Prints env-steps/s of both and the ratio.

    python studies/planning_model/c_batch.py --objects 20 --pushes 256 --threads 2 --json out/c_batch.json
"""

from __future__ import annotations

import argparse
import os
import time

import mujoco
import numpy as np
from mujoco import batch as mj_batch

import pushsort_jax as P
from pushsort_jax import scene as S
from pushsort_jax import world as W
from pushsort_jax.engines import common, mujoco_c

from pushsort_jax.reports import write_json


def inputs(world, specs, sim: mujoco_c.Simulator):
    f32 = lambda x: np.asarray(x, np.float32)
    models, objects, start, end = [], [], [], []
    for s in specs:
        a = P.scene_arrays(s)
        models.append(sim.model_for(f32(a.obstacle_poses), f32(a.obstacle_half_extents), f32(a.friction_scale)))
        objects.append(s.object_poses.astype(np.float32))
        start.append(np.asarray(s.pusher.pose, np.float64))
        end.append(np.asarray(W.target_pose(world, np.asarray(s.pusher.pose, np.float32), 0), np.float64))
    return models, np.stack(objects), np.stack(start), np.stack(end)


def batch_pushes(world, batch: mj_batch.Batch, models, objects, start, end) -> np.ndarray:
    """Final ``qpos [B, nq]`` of the pushes, stepped substep by substep on ``batch``."""
    controls = common.host_mocap_controls(common.substep_fractions(world.physics), start, end)  # [B, S, 7]
    batch.reset(stage=mujoco.mjtStage.mjSTAGE_NONE.value)
    batch.qpos = np.concatenate([start, objects.reshape(len(start), -1)], 1)
    for k in range(controls.shape[1]):
        batch.mocap_pos = controls[:, k, None, :3]
        batch.mocap_quat = controls[:, k, None, 3:]
        batch.step()
    return np.array(batch.qpos)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", type=int, default=20)
    p.add_argument("--pushes", type=int, default=256)
    p.add_argument("--threads", type=int, default=os.cpu_count())
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--json", default=None)
    args = p.parse_args()
    specs = S.sample_aimed_scenes(S.SceneDistribution(num_objects=args.objects, num_classes=2), args.pushes)
    world = W.make_world(specs[0])
    sim = mujoco_c.Simulator(world, nthread=args.threads)
    models, objects, start, end = inputs(world, specs, sim)
    batch = mj_batch.Batch(sim.base_model, nsim=len(models), nthread=args.threads)
    batch.set_models(models)
    steps = len(models) * world.physics.num_substeps
    times = {"rollout": [], "batch": []}
    for _ in range(args.rounds):
        t0 = time.perf_counter()
        rollout_poses = sim.simulate(models, objects, start, end)[0]
        times["rollout"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        qpos = batch_pushes(world, batch, models, objects, start, end)
        times["batch"].append(time.perf_counter() - t0)
    diff = float(np.abs(qpos.reshape(rollout_poses.shape) - rollout_poses).max())
    rate = {k: steps / float(np.median(v)) for k, v in times.items()}
    device = f"CPU, {os.cpu_count()} cores"
    print(f"device: {device}   {args.objects} objects, {args.pushes} aimed pushes, {args.threads} threads, "
          f"{args.rounds} interleaved rounds")
    for k, r in rate.items():
        print(f"{k:8s}: {r / 1e3:8.1f} k env-steps/s (median; best {steps / min(times[k]) / 1e3:.1f} k)")
    print(f"batch / rollout = {rate['batch'] / rate['rollout']:.2f}x; largest final qpos difference {diff:.3g}")
    if args.json:
        write_json(args.json, dict(device=device, objects=args.objects, pushes=args.pushes, threads=args.threads,
                                   env_steps_per_s=rate, seconds=times, ratio_batch_over_rollout=rate["batch"] / rate["rollout"],
                                   max_qpos_difference=diff))
    sim.close()


if __name__ == "__main__":
    main()
