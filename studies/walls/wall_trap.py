"""Cubes at the workspace's edges in a kept trajectory, against each search's improvement.

A pusher confined to the workspace cannot get between an edge and a cube that lies closer to it
than the pusher is thick, so such a cube can only be pushed along that edge (or not at all once
cubes of the other class surround it). This script reads the trajectories that
`studies/_tools/failures.py` keeps (``trajectories.npz``) and prints, every ``--every`` actions of each
trial: how many cubes are out of the pusher's reach at an edge (gap to the edge smaller than the
pusher's depth, 2 cm), the smallest gap, g(x) and the search's improvement (g_hat - g(x)) / |g(x)|;
``--png`` draws the states at ``--steps``.

    python studies/walls/wall_trap.py studies/trap_test/failures_table1_20x2_cpu --every 8 \
        --steps 0 16 40 80 --png studies/walls/wall_trap_table1_20x2_seed17.png

Reads results only (no simulation); any device.
"""

from __future__ import annotations

import argparse

import numpy as np

from pushsort_jax.studies._tools import failures
from pushsort_jax import scene as scene_lib


def edge_gaps(object_poses: np.ndarray, workspace, half_side: float) -> np.ndarray:
    """``[..., N]`` gap (m) between each cube's footprint and the nearest workspace edge
    (the axis-aligned bound of the rotated cube)."""
    yaw = object_poses[..., 2]
    reach = half_side * (np.abs(np.cos(yaw)) + np.abs(np.sin(yaw)))  # half width of the rotated square
    w, h = workspace
    gap_x = w / 2 - np.abs(object_poses[..., 0]) - reach
    gap_y = h / 2 - np.abs(object_poses[..., 1]) - reach
    return np.minimum(gap_x, gap_y)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", help="a studies/_tools/failures.py output folder (with trajectories.npz)")
    p.add_argument("--every", type=int, default=8, help="print every this many actions (default 8)")
    p.add_argument("--steps", type=int, nargs="*", default=[], help="actions to draw with --png")
    p.add_argument("--png", default=None)
    args = p.parse_args()
    data, meta, exp, task, _ = failures.load_kept(args.folder)
    depth = 2 * scene_lib.PUSHER_HALF_EXTENTS[0]
    half_side = scene_lib.shape_radius("cube") / np.sqrt(2.0)
    print(f"{meta['config']} | {meta['task']} | {meta['method']}, seeds {meta['seeds']}: a cube is out of the "
          f"pusher's reach at an edge when its gap to the edge is under the pusher's depth, {100 * depth:.0f} cm")
    for i, seed in enumerate(meta["seeds"]):
        steps = int(data["step"][i])
        gaps = edge_gaps(data["object_poses"][i, : steps + 1], task.scene.workspace, half_side)
        print(f"seed {seed}: {steps} actions, sorted {bool(data['success'][i])}")
        print("  step  at-edge  min gap (cm)      g(x)  improvement")
        for t in range(0, steps + 1, args.every):
            imp = f"{data['improvements'][i, t]:11.3f}" if t < steps else "          -"
            print(f"  {t:4d}  {int((gaps[t] < depth).sum()):7d}  {100 * gaps[t].min():12.2f}  "
                  f"{data['rewards'][i, t]:8.2f}  {imp}")
    if args.png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from pushsort_jax import show

        seed = meta["seeds"][0]
        spec = scene_lib.sample_scene(task.scene, seed=seed)  # the trial's scene, as pushsort eval draws it
        fig, axes = plt.subplots(1, len(args.steps), figsize=(4 * len(args.steps), 4.2))
        for ax, t in zip(np.atleast_1d(axes), args.steps):
            gaps = edge_gaps(data["object_poses"][0, t], task.scene.workspace, half_side)
            show.draw_state(ax, spec, data["object_poses"][0, t], data["pusher_poses"][0, t],
                            title=f"seed {seed}, step {t}: g = {data['rewards'][0, t]:.2f}, "
                                  f"{int((gaps < depth).sum())} cube(s) at an edge")
        fig.tight_layout()
        fig.savefig(args.png, dpi=80)
        print(f"wrote {args.png}")


if __name__ == "__main__":
    main()
