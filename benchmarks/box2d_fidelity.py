"""How far our MuJoCo model ends from Box2D, the paper's engine, after one push, and which
MuJoCo setting comes closest.

Dense scenes with the pusher aimed at the clump (`scene.sample_aimed_scenes`), pushed once by
each of ``--actions`` (0: straight ahead; 1 and 7: the diagonals, where the two slide joints'
square friction differs most from Coulomb's disc), through `engines.box2d` (the reference) and
the MuJoCo C engine under each ``--variants`` setting (``default`` or `PhysicsConfig.parse`
text), in one run. Per variant, over the objects that moved in Box2D: the median, 95th
percentile and max position error (mm), the median yaw error (degrees), and how far the objects
moved in total against Box2D (the ratio of summed displacements), plus the invalid pushes of
each engine.

    python benchmarks/box2d_fidelity.py --objects 20 --scenes 32 --actions 0 1 7 \\
        --variants default ground_friction_hard=True ground_friction_directions=4 hinge_armature_ratio=1 \\
        --json benchmarks/results/box2d_fidelity_cpu.json
"""

from __future__ import annotations

import argparse
import functools
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import pushsort_jax as P  # noqa: E402
from pushsort_jax import scene as S  # noqa: E402
from pushsort_jax import world as W  # noqa: E402
from pushsort_jax.engines import box2d, mujoco_c  # noqa: E402
from pushsort_jax.pytree import stack  # noqa: E402

from gpu_engines import device_name, write_json  # noqa: E402


def run(world, push_fn, specs, actions):
    """Object poses ``[B, N, 3]`` after each (scene, action) push, and the PushInfo."""
    pairs = [(s, a) for s in specs for a in actions]
    args = (stack([P.scene_arrays(s) for s, _ in pairs]), stack([P.initial_state(s) for s, _ in pairs]),
            jnp.asarray([a for _, a in pairs], jnp.int32))
    new, info = jax.device_get(jax.jit(jax.vmap(functools.partial(push_fn, world)))(*args))
    return np.asarray(new.object_poses), info


def compare(poses, reference, start):
    """Errors of ``poses`` against ``reference`` over the objects that moved in the reference."""
    moved = np.linalg.norm(reference[..., :2] - start[..., :2], axis=-1) > 1e-4
    err = np.linalg.norm(poses[..., :2] - reference[..., :2], axis=-1)[moved] * 1e3
    dyaw = np.abs(np.angle(np.exp(1j * (poses[..., 2] - reference[..., 2]))))[moved]
    travel = np.linalg.norm(poses[..., :2] - start[..., :2], axis=-1).sum()
    travel_ref = np.linalg.norm(reference[..., :2] - start[..., :2], axis=-1).sum()
    return dict(moved_objects=int(moved.sum()), p50_mm=float(np.median(err)), p95_mm=float(np.percentile(err, 95)),
                max_mm=float(err.max()), yaw_p50_deg=float(np.degrees(np.median(dyaw))),
                travel_ratio=float(travel / travel_ref))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", type=int, default=20)
    p.add_argument("--scenes", type=int, default=32)
    p.add_argument("--actions", type=int, nargs="+", default=[0, 1, 7])
    p.add_argument("--variants", nargs="+", default=["default"])
    p.add_argument("--json", default=None)
    args = p.parse_args()
    if box2d.availability() is not None:
        sys.exit(f"box2d_fidelity.py: {box2d.availability()}")
    bad = [a for a in args.actions if not 0 <= a < P.NUM_ACTIONS]
    if bad:
        sys.exit(f"box2d_fidelity.py: error: --actions: {bad} are not actions 0..{P.NUM_ACTIONS - 1}")
    try:
        physics = {v: W.PhysicsConfig() if v == "default" else W.PhysicsConfig.parse(v) for v in args.variants}
    except ValueError as err:
        sys.exit(f"box2d_fidelity.py: error: --variants: {err}")
    specs = S.sample_aimed_scenes(S.SceneDistribution(num_objects=args.objects, num_classes=2), args.scenes)
    layout = W.Layout.of(specs[0])
    start = np.asarray([np.asarray(s.object_poses) for s in specs for _ in args.actions])
    reference, ref_info = run(W.make_world(layout, W.PhysicsConfig()), box2d.push, specs, args.actions)
    print(f"device: {device_name()}   {args.objects} objects, {args.scenes} aimed scenes x actions {args.actions}; "
          f"reference Box2D (invalid {int((~ref_info.valid).sum())}/{len(start)})")
    rows = []
    for name, phys in physics.items():
        poses, info = run(W.make_world(layout, phys), mujoco_c.push, specs, args.actions)
        row = dict(variant=name, invalid=int((~info.valid).sum()), **compare(poses, reference, start))
        rows.append(row)
        print(f"{name:40s} error p50 {row['p50_mm']:.2f} p95 {row['p95_mm']:.2f} max {row['max_mm']:.1f} mm, "
              f"yaw p50 {row['yaw_p50_deg']:.2f} deg, travel {row['travel_ratio']:.3f}x Box2D's, "
              f"invalid {row['invalid']}", flush=True)
        if args.json:
            write_json(args.json, dict(device=device_name(), objects=args.objects, scenes=args.scenes,
                                       actions=args.actions, box2d_invalid=int((~ref_info.valid).sum()), rows=rows))


if __name__ == "__main__":
    main()
