"""MJX against MuJoCo C after one push: the distribution of object-position errors.

Aimed pushes (`scene.aim_pusher`, action 0) on random dense scenes, batched through
`jax.vmap(push)`, compared with `mujoco_c.simulate_c` on the same MJCF (C: every contact).

    python benchmarks/fidelity.py --objects 8 --scenes 16 --json out/fidelity.json
"""

import argparse
import functools
import json
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import pushsort_jax as P
from pushsort_jax.pytree import stack
from pushsort_jax import scene as S
from pushsort_jax import world as W
from pushsort_jax.engines import mjx, mujoco_c


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--objects", type=int, default=8)
    p.add_argument("--scenes", type=int, default=16)
    p.add_argument("--max-geom-pairs", type=int, default=None)
    p.add_argument("--max-contact-points", type=int, default=None)
    p.add_argument("--json", default=None)
    args = p.parse_args()
    dist = S.SceneDistribution(num_objects=args.objects, num_classes=2, num_obstacles=1)
    specs = S.sample_aimed_scenes(dist, args.scenes)
    physics = P.PhysicsConfig(max_geom_pairs=args.max_geom_pairs, max_contact_points=args.max_contact_points)
    world = P.make_world(specs[0], physics)
    # The oracle: MuJoCo C on the same MJCF with every contact (culling is MJX-only).
    c_world = P.make_world(specs[0], P.PhysicsConfig())
    new, info = jax.jit(jax.vmap(functools.partial(mjx.push, world)))(
        stack([P.scene_arrays(s) for s in specs]), stack([P.initial_state(s) for s in specs]),
        jnp.zeros(len(specs), jnp.int32))
    errors, moved = [], []
    for i, spec in enumerate(specs):
        m = mujoco_c.mj_model_for(c_world, P.scene_arrays(spec))
        start = np.asarray(spec.pusher.pose, np.float64)
        end = np.asarray(W.target_pose(world, jnp.asarray(start, jnp.float32), 0), np.float64)
        out, _, _, _ = mujoco_c.simulate_c(c_world, m, mujoco.MjData(m), spec.object_poses, start, end)
        e = np.linalg.norm(np.asarray(new.object_poses[i])[:, :2] - out[1:, :2], axis=1)
        d = np.linalg.norm(out[1:, :2] - spec.object_poses[:, :2], axis=1)
        errors.append(e[d > 1e-4])  # objects that moved in C
        moved.append(int((d > 1e-4).sum()))
    e = np.concatenate(errors) * 1000
    q = np.percentile(e, [50, 90, 99, 100])
    print(f"device: {jax.devices()[0].platform}; culling max_geom_pairs={args.max_geom_pairs} "
          f"max_contact_points={args.max_contact_points}; {args.scenes} aimed pushes, {args.objects} objects, "
          f"{sum(moved)} moved objects; MJX-vs-C position error (mm): p50 {q[0]:.3f} p90 {q[1]:.3f} p99 {q[2]:.3f} max {q[3]:.3f}; "
          f"valid {int(info.valid.sum())}/{len(specs)}, contact {int(info.contact.sum())}/{len(specs)}")
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        json.dump(dict(errors_mm=e.tolist(), percentiles_mm=q.tolist()), open(args.json, "w"))


if __name__ == "__main__":
    main()
