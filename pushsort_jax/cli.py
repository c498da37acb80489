"""The `pushsort` command line: a thin layer over library functions."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def _positive_int(name):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}")
        if value < 1:
            raise argparse.ArgumentTypeError(f"{name} must be at least 1, got {value}")
        return value

    return parse


def _scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--objects", type=_positive_int("--objects"), default=10, help="number of objects (default 10)")
    p.add_argument("--classes", type=_positive_int("--classes"), default=2, help="number of classes, 2..objects (default 2)")
    p.add_argument("--obstacles", type=int, default=0, help="number of obstacles (default 0)")
    p.add_argument("--u-share", type=float, default=0.0, help="fraction of U-shaped objects in [0, 1] (default 0)")
    p.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")


def _distribution(args, parser):
    from pushsort_jax.scene import SceneDistribution

    if args.classes < 2 or args.classes > args.objects:
        parser.error(f"--classes must be in [2, --objects={args.objects}], got {args.classes}")
    if args.obstacles < 0 or args.obstacles > 3:
        parser.error(f"--obstacles must be in [0, 3], got {args.obstacles}")
    if not 0.0 <= args.u_share <= 1.0:
        parser.error(f"--u-share must be in [0, 1], got {args.u_share}")
    try:
        return SceneDistribution(
            num_objects=args.objects, num_classes=args.classes, num_obstacles=args.obstacles, u_share=args.u_share
        )
    except ValueError as err:
        parser.error(str(err))


def cmd_show(args, parser) -> int:
    """Draw a random scene, then a few greedy one-step pushes, to a PNG and a GIF."""
    dist = _distribution(args, parser)
    if args.pushes < 0:
        parser.error(f"--pushes must be non-negative, got {args.pushes}")
    from pushsort_jax import show
    from pushsort_jax.demo import greedy_pushes
    from pushsort_jax.scene import sample_scene

    os.makedirs(args.out, exist_ok=True)
    try:
        spec = sample_scene(dist, seed=args.seed)
    except ValueError as err:
        parser.error(str(err))
    png = os.path.join(args.out, "scene.png")
    show.save_png(png, spec, title=f"{spec.num_objects} objects, {spec.num_classes} classes, seed {args.seed}")
    print(f"wrote {png}")
    if args.pushes == 0:
        return 0
    print("engine: mjx (MuJoCo MJX on the default JAX device)")
    t0 = time.perf_counter()
    frames = greedy_pushes(spec, args.pushes, on_step=lambda row: print(
        f"step {row['step']:3d}  action {row['action']}  g(x) {row['reward']:+.4f}  "
        f"sorted {row['sorted']}  contact {row['contact']}  valid {row['valid']}  {row['seconds']:.2f}s", flush=True))
    gif = os.path.join(args.out, "pushes.gif")
    show.save_gif(gif, spec, frames["object_poses"], frames["pusher_poses"],
                  [f"step {i}  g={g:+.3f}" for i, g in enumerate(frames["rewards"])])
    summary = {k: frames[k] for k in ("rewards", "sorted", "actions")}
    summary["seconds"] = time.perf_counter() - t0
    with open(os.path.join(args.out, "pushes.json"), "w") as f:
        json.dump(summary, f, indent=1)
    print(f"wrote {gif}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="pushsort", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("show", help="draw a random scene and a few greedy pushes (PNG + GIF)")
    _scene_args(p)
    p.add_argument("--pushes", type=int, default=6, help="greedy one-step pushes to simulate (default 6)")
    p.add_argument("--out", default="out", help="output directory (default out/)")
    p.set_defaults(func=cmd_show)
    args = parser.parse_args(argv)
    return args.func(args, p)


if __name__ == "__main__":
    sys.exit(main())
