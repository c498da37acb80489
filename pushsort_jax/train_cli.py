"""``pushsort train autoencoder|collect|policy|all|export``: the CLI of `training` (Sec. V-D).

`add_parsers(subparsers)` registers ``train`` with its commands on the ``pushsort`` parser of
`cli.py`. Each training command takes ``--preset tiny|full`` (`training.PRESETS`) and
``--out DIR``; flags override single fields of the preset. ``export`` writes a trained run's
weights to the one file a policy ships as (`policy.export_policy`). Rerunning a command with the same
``--out`` resumes it (training) or extends it (collection). Errors in flag values are one
line naming the flag; a bad checkpoint or data set is one line naming the file.
`run_recipe` is the entry of the repository's training/ recipes: one stage with a given config.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import sys
import time
from typing import Any, Callable


def _number(name: str, kind=int, minimum=None, below=None):
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be {'an integer' if kind is int else 'a number'}, got {text!r}")
        if minimum is not None and value < minimum:
            raise argparse.ArgumentTypeError(f"{name} must be at least {minimum}, got {value}")
        if below is not None and not value < below:
            raise argparse.ArgumentTypeError(f"{name} must be below {below}, got {value}")
        return value

    return parse


def _positive_float(name: str):
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}")
        if not value > 0:
            raise argparse.ArgumentTypeError(f"{name} must be positive, got {value}")
        return value

    return parse


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", choices=("tiny", "full"), default="tiny",
                   help="tiny: seconds on a CPU (what CI runs); full: the paper's scale, for a GPU (default tiny)")
    p.add_argument("--out", required=True, help="run directory; rerunning with the same one resumes")
    p.add_argument("--time-budget", type=_positive_float("--time-budget"), default=None, metavar="SECONDS",
                   help="stop (resumably) before the next epoch or batch would exceed this wall time")


def _override(config, **fields):
    return dataclasses.replace(config, **{k: v for k, v in fields.items() if v is not None})


def _fail(parser: argparse.ArgumentParser, err: Exception) -> int:
    print(f"{parser.prog}: error: {err}", file=sys.stderr)
    return 2


def _one_line_errors(command):
    """A bad checkpoint, data set or setting ends the command with one line naming it (exit 2);
    `policy.CheckpointError` is a ValueError."""

    @functools.wraps(command)
    def run(args, parser):
        try:
            return command(args, parser)
        except ValueError as err:
            return _fail(parser, err)

    return run


@_one_line_errors
def cmd_autoencoder(args, parser) -> int:
    """Train the autoencoder f of Fig. 3."""
    from pushsort_jax import training

    preset = training.PRESETS[args.preset].autoencoder
    config = _override(preset, num_images=args.images, batch_size=args.batch_size, learning_rate=args.lr,
                       epochs=args.epochs, seed=args.seed)
    return _autoencoder(config, args)


def _autoencoder(config, args) -> int:
    """Train the autoencoder with ``config`` into ``args.out``; print what it wrote."""
    from pushsort_jax import training

    result = training.train_autoencoder(config, args.out, time_budget=args.time_budget)
    print(f"wrote {args.out} (epochs {result['epochs_done']}; config.json, checkpoints/, history.json, loss.png)")
    return 0


@_one_line_errors
def cmd_collect(args, parser) -> int:
    """Record planning experience of the uniform rollout policy."""
    from pushsort_jax import engines, training

    preset = training.PRESETS[args.preset].collect
    error = engines.flag_error(args.engine, pair=True) if args.engine is not None else None
    if error:
        parser.error(error)
    planner = preset.planner
    try:
        planner = _override(planner, max_iterations=args.iterations, rollout_depth=args.depth, num_leaves=args.leaves)
    except ValueError as err:
        parser.error(f"--iterations/--leaves/--depth: {err}")
    config = _override(preset, trials=args.trials, batch_trials=args.batch_trials, engine=args.engine,
                       object_counts=tuple(args.objects) if args.objects else None, planner=planner,
                       max_steps=args.max_steps, scene_workers=args.scene_workers,
                       segment_actions=args.segment_actions)
    return _collect(config, args)


def _collect(config, args) -> int:
    """Collect planning data with ``config`` into ``args.out``; print what it wrote."""
    from pushsort_jax import training

    result = training.collect(config, args.out, time_budget=args.time_budget)
    print(f"wrote {len(result['shards'])} shard(s) to {args.out}: {result['episodes']} episodes, "
          f"{result['solved']} solved, {result['transitions']} transitions")
    return 0


@_one_line_errors
def cmd_policy(args, parser) -> int:
    """Train the ResNet-18 rollout policy with the encoder frozen."""
    from pushsort_jax import training

    preset = training.PRESETS[args.preset].policy
    config = _override(preset, batch_size=args.batch_size, learning_rate=args.lr, epochs=args.epochs, seed=args.seed)
    return _policy(config, args)


def _policy(config, args) -> int:
    """Train the policy with ``config`` into ``args.out``; print what it wrote."""
    from pushsort_jax import training

    result = training.train_policy(config, args.data, args.encoder, args.out, time_budget=args.time_budget)
    print(f"wrote {args.out} (epochs {result['epochs_done']}, {result['transitions']} transitions); "
          f"plan with it: policy.load_policy({args.out!r}); ship it: pushsort train export --run {args.out} --out FILE")
    if result["best"] is not None:
        print(f"least validation cross-entropy at epoch {result['best_epoch']}: {result['best']}; "
              f"ship it: pushsort train export --run {result['best']} --out FILE")
    return 0


def _inputs(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="directory written by `pushsort train collect`")
    p.add_argument("--encoder", required=True, help="directory written by `pushsort train autoencoder`")


# stage -> (runs the stage's config with the parsed --out, --time-budget, ...; adds the stage's input flags)
_STAGES = {"autoencoder": (_autoencoder, None), "collect": (_collect, None), "policy": (_policy, _inputs)}


def run_recipe(stage: str, config: Callable[[str], Any], description: str | None = None, argv=None) -> int:
    """The entry of a recipe in the repository's training/: one stage run with ``config(preset)``.

    Parses ``--preset``, ``--out`` and ``--time-budget`` (the policy stage also ``--data`` and
    ``--encoder``) as ``pushsort train STAGE`` does; a bad setting, checkpoint or data set ends
    it with one line (exit 2).
    """
    run, add_inputs = _STAGES[stage]
    parser = argparse.ArgumentParser(prog=f"training/{stage}.py", description=description,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    _common(parser)
    if add_inputs:
        add_inputs(parser)
    args = parser.parse_args(argv)
    try:
        return run(config(args.preset), args)
    except ValueError as err:
        return _fail(parser, err)


@_one_line_errors
def cmd_all(args, parser) -> int:
    """The three stages in order, into OUT/ae, OUT/data and OUT/policy (each resumable)."""
    from pushsort_jax import training

    presets = training.PRESETS[args.preset]
    ae, data, pol = (os.path.join(args.out, d) for d in ("ae", "data", "policy"))
    started = time.perf_counter()

    def left():
        return None if args.time_budget is None else max(1.0, args.time_budget - (time.perf_counter() - started))

    for stage, run in (("autoencoder", lambda: training.train_autoencoder(presets.autoencoder, ae, time_budget=left())),
                       ("collect", lambda: training.collect(presets.collect, data, time_budget=left()))):
        if run()["stopped_early"]:
            print(f"the time budget ran out in the {stage} stage; rerun the same command to go on")
            return 0
    result = training.train_policy(presets.policy, data, ae, pol, time_budget=left())
    print(f"wrote {ae}, {data} and {pol} (policy epochs {result['epochs_done']}); "
          f"plan with it: pushsort solve --policy {pol}; ship it: pushsort train export --run {pol} --out FILE")
    return 0


@_one_line_errors
def cmd_export(args, parser) -> int:
    """Write a trained policy's weights to one file (`policy.export_policy`)."""
    from pushsort_jax import policy as policy_lib

    try:
        info = policy_lib.export_policy(args.run, args.out, dtype=args.dtype)
    except policy_lib.CheckpointError as err:
        return _fail(parser, f"--run: {err}")
    except OSError as err:  # e.g. --out names a directory, or one that cannot be created
        return _fail(parser, f"--out: cannot write {args.out!r} ({err.strerror or err})")
    except ValueError as err:  # the library names its argument; say the flag
        field, _, reason = str(err).partition(": ")
        return _fail(parser, f"{EXPORT_FLAGS.get(field, field)}: {reason}")
    epoch = info["source"].get("epoch")
    print(f"wrote {args.out}: {info['parameters']:,} parameters as {info['dtype']}, {info['bytes'] / 1e6:.1f} MB"
          f"{f' (epoch {epoch} of {args.run})' if epoch is not None else ''}; plan with it: "
          f"pushsort solve --policy {args.out}")
    return 0


EXPORT_FLAGS = {"dtype": "--dtype", "path": "--out", "policy": "--run"}  # export_policy's argument -> flag


def add_parsers(subparsers) -> None:
    """Register ``train autoencoder|collect|policy|all|export`` on the ``pushsort`` sub-command set."""
    train = subparsers.add_parser("train", help="train the learned rollout policy (Sec. V-D)")
    stages = train.add_subparsers(dest="stage", required=True)

    p = stages.add_parser("autoencoder", help="train the state encoder f: I(x) -> x~ (Fig. 3)")
    _common(p)
    p.add_argument("--epochs", type=_number("--epochs", minimum=1), help="epochs in total (more than before continues)")
    p.add_argument("--images", type=_number("--images", minimum=1), help="training images per epoch (full: 120000)")
    p.add_argument("--batch-size", type=_number("--batch-size", minimum=1))
    p.add_argument("--lr", type=_positive_float("--lr"), help="learning rate")
    p.add_argument("--seed", type=_number("--seed", minimum=0))
    p.set_defaults(func=cmd_autoencoder, subparser=p)

    p = stages.add_parser("collect", help="record (x, x_R, Q(A)) of solved episodes with the uniform rollout policy")
    _common(p)
    p.add_argument("--trials", type=_number("--trials", minimum=1), help="trials per cube count in total (more extends)")
    p.add_argument("--objects", type=_number("--objects", minimum=2), nargs="+", help="cube counts (full: 16 20 24)")
    p.add_argument("--batch-trials", type=_number("--batch-trials", minimum=1), help="lanes: trials planned at once (a lane takes the next seed when its trial ends)")
    p.add_argument("--iterations", type=_number("--iterations", minimum=1), help="n_max of the planner")
    p.add_argument("--leaves", type=_number("--leaves", minimum=1), help="K, leaves per wave")
    p.add_argument("--depth", type=_number("--depth", minimum=0), help="d_max, rollout depth")
    p.add_argument("--max-steps", type=_number("--max-steps", minimum=1), help="step cap of an episode")
    p.add_argument("--engine", help="physics: mujoco (default), mjx, warp, box2d or auto, or a pair PLAN+EXECUTE that "
                                    "searches with one and executes with the other (warp+mujoco on a GPU)")
    p.add_argument("--scene-workers", type=_number("--scene-workers", minimum=-1),
                   help="processes sampling scenes (0: none, -1: one per CPU)")
    p.add_argument("--segment-actions", type=_number("--segment-actions", minimum=1),
                   help="actions per segment of a batch: its trials in flight are saved after each (default 8)")
    p.set_defaults(func=cmd_collect, subparser=p)

    p = stages.add_parser("policy", help="train the ResNet-18 rollout policy on collected data (Fig. 4)")
    _common(p)
    _inputs(p)
    p.add_argument("--epochs", type=_number("--epochs", minimum=1), help="epochs in total (more than before continues)")
    p.add_argument("--batch-size", type=_number("--batch-size", minimum=1))
    p.add_argument("--lr", type=_positive_float("--lr"), help="learning rate")
    p.add_argument("--seed", type=_number("--seed", minimum=0))
    p.set_defaults(func=cmd_policy, subparser=p)

    p = stages.add_parser("all", help="autoencoder, collect and policy in one command (into OUT/ae, OUT/data, OUT/policy)")
    _common(p)
    p.set_defaults(func=cmd_all, subparser=p)

    from pushsort_jax.policies import SHIPPED_POLICIES  # not policy.py: it imports flax, seconds per command

    shipped = SHIPPED_POLICIES["learned"]
    p = stages.add_parser("export", help="write a trained policy's weights (no optimiser state) to one file to ship",
                          description="Write the encoder, ResNet weights and batch-norm statistics of a policy run "
                                      "(its last checkpoint), with the architecture, to one msgpack file. To ship it "
                                      f"as 'learned' (pushsort solve --policy learned), write it to "
                                      f"pushsort_jax/policies/{shipped} of the source checkout.")
    p.add_argument("--run", required=True, metavar="DIR",
                   help="run directory of `pushsort train policy` (or an exported file, to change its dtype)")
    p.add_argument("--out", required=True, metavar="FILE", help=f"the file to write (e.g. pushsort_jax/policies/{shipped})")
    p.add_argument("--dtype", default="float16",
                   help="storage dtype: float16 (default; half the bytes of float32, refused if a weight exceeds its "
                        "range), bfloat16 or float32 (policy.EXPORT_DTYPES); loaded weights are float32 again")
    p.set_defaults(func=cmd_export, subparser=p)


def main(argv=None) -> int:
    """Stand-alone entry (``python -m pushsort_jax.train_cli train ...``); ``pushsort train`` is the same."""
    parser = argparse.ArgumentParser(prog="pushsort")
    sub = parser.add_subparsers(dest="command", required=True)
    add_parsers(sub)
    args = parser.parse_args(argv)
    return args.func(args, args.subparser)


if __name__ == "__main__":
    sys.exit(main())
