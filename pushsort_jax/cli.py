"""The `pushsort` command line: a thin layer over library functions."""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import sys
import time

ENGINE_HELP = ("physics: auto (default: Warp on a GPU where it is installed, else MuJoCo C), mujoco, mjx "
               "or warp")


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


def _library_error(parser, err: ValueError, flags: dict) -> None:
    """The library's ValueError names its field first (``field: ...`` or ``field must ...``);
    one line naming the flag of that field instead (``flags``: field -> flag), exit 2."""
    message = str(err)
    field = re.match(r"\w+", message)
    if field and field.group() in flags:
        message = flags[field.group()] + message[field.end():]
    parser.error(message)


def _default(cls, name: str):
    """The default of field ``name`` of dataclass ``cls``: the CLI's defaults come from there."""
    (field,) = [f for f in dataclasses.fields(cls) if f.name == name]
    return field.default


CLI_OBJECTS = 10  # fewer than SceneDistribution's 20: `pushsort solve` is a first try
CLI_ITERATIONS = 200  # fewer than MCTSConfig's (the paper's) 500, for the same reason
CLI_LEAVES = 8  # more than MCTSConfig's 1: waves of 8 leaves are faster on a GPU


def _scene_args(p: argparse.ArgumentParser) -> None:
    from pushsort_jax.scene import SceneDistribution as D

    p.add_argument("--objects", type=_positive_int("--objects"), default=CLI_OBJECTS,
                   help=f"number of objects (default {CLI_OBJECTS}, the CLI's; SceneDistribution.num_objects is "
                        f"{_default(D, 'num_objects')})")
    p.add_argument("--classes", type=_positive_int("--classes"), default=_default(D, "num_classes"),
                   help="number of classes, 2..objects (default: SceneDistribution.num_classes, %(default)s)")
    p.add_argument("--obstacles", type=int, default=_default(D, "num_obstacles"),
                   help="number of obstacles, 0..3 (default: SceneDistribution.num_obstacles, %(default)s)")
    p.add_argument("--u-share", type=float, default=_default(D, "u_share"),
                   help="fraction of U-shaped objects in [0, 1] (default: SceneDistribution.u_share, %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")


def _distribution(args, parser):
    """The `SceneDistribution` of the scene flags; its own checks, one line naming the flag."""
    from pushsort_jax.scene import SceneDistribution

    if args.obstacles > 3:  # the CLI's limit (Fig. 5/6 use 1..3), not the dataclass's
        parser.error(f"--obstacles must be in [0, 3], got {args.obstacles}")
    try:
        return SceneDistribution(
            num_objects=args.objects, num_classes=args.classes, num_obstacles=args.obstacles, u_share=args.u_share
        )
    except ValueError as err:
        _library_error(parser, err, {"num_objects": "--objects", "num_classes": "--classes",
                                     "num_obstacles": "--obstacles", "u_share": "--u-share"})


def _engine(args, parser, *, pair: bool = False):
    """``(name, push_fn)`` of ``--engine`` (with ``pair``, `engines.resolve_pair`'s ``(label,
    plan_push, execute_push)``, a pair PLAN+EXECUTE taken too), or a one-line error naming the flag."""
    from pushsort_jax import engines

    error = engines.flag_error(args.engine, pair=pair)
    if error:
        parser.error(error)
    return (engines.resolve_pair if pair else engines.resolve_engine)(args.engine)


def cmd_show(args, parser) -> int:
    """Draw a random scene, then a few greedy one-step pushes, to a PNG and a GIF."""
    dist = _distribution(args, parser)
    if args.pushes < 0:
        parser.error(f"--pushes must be non-negative, got {args.pushes}")
    from pushsort_jax import show
    from pushsort_jax.demo import greedy_pushes
    from pushsort_jax.scene import sample_scene

    from pushsort_jax import files

    try:
        files.make_dir(args.out)
        spec = sample_scene(dist, seed=args.seed)
    except ValueError as err:
        _library_error(parser, err, {"out": "--out", "seed": "--seed"})
    png = os.path.join(args.out, "scene.png")
    show.save_png(png, spec, title=f"{spec.num_objects} objects, {spec.num_classes} classes, seed {args.seed}")
    print(f"wrote {png}")
    if args.pushes == 0:
        return 0
    engine, push_fn = _engine(args, parser)
    print(f"engine: {engine}")
    t0 = time.perf_counter()
    frames = greedy_pushes(spec, args.pushes, push_fn=push_fn, on_step=lambda row: print(
        f"step {row['step']:3d}  action {row['action']}  g(x) {row['reward']:+.4f}  "
        f"sorted {row['sorted']}  contact {row['contact']}  valid {row['valid']}  {row['seconds']:.2f}s", flush=True))
    gif = os.path.join(args.out, "pushes.gif")
    show.save_gif(gif, spec, frames["object_poses"], frames["pusher_poses"],
                  [f"step {i}  g={g:+.3f}" for i, g in enumerate(frames["rewards"])])
    summary = {k: frames[k] for k in ("rewards", "sorted", "actions")}
    summary["seconds"] = time.perf_counter() - t0
    files.write_json(os.path.join(args.out, "pushes.json"), summary)
    print(f"wrote {gif}")
    return 0


SOLVE_FLAGS = {"max_iterations": "--iterations", "num_leaves": "--leaves", "rollout_depth": "--depth",
               "num_trees": "--trees", "check_action": "--check-action",
               "variant": "--variant", "lam": "--lam", "max_steps": "--max-steps", "policy": "--policy",
               "out": "--out", "seed": "--seed", "physics": "--planning-physics",
               "planning_physics": "--planning-physics",
               "rollout_physics": "--rollout-physics"}  # library field -> flag of `pushsort solve`


# `pushsort solve`'s planning model on the C engine when --planning-physics is not given: the execution
# model with its resting objects asleep and contact-free pushes skipped (studies/planning_model/planning_sleep.py: on 32
# paired seeds it sorted Table I's 20 x 2 100 % against the exact model's 97 %, in 1.1 fewer steps, and its
# 20 x 4 93.8 % as the exact model did, in 1.7 more; it plans 1.73x faster at one tree and 1.69x with 8 trees:
# benchmarks/results/planning_model_cpu.json).
# MJX and Warp step whole batches, so neither shortcut saves them anything.
HOST_PLANNING_PHYSICS = "sleep_resting=true,skip_contact_free=true"

# Its truncated rollouts stay in that model by default. Rolling them out in 14 substeps with the same shortcuts
# (`--rollout-physics push_steps=12,settle_steps=2,sleep_resting=true,skip_contact_free=true`, studies/planning_model/planning_rollouts.py)
# plans 1.6-1.9x faster than the exact model at one tree (benchmarks/results/planning_model_cpu.json) and sorted Table I's
# 20 x 2 as the exact model did (32 paired seeds: 96.9 %, 0.0 +- 4.6 more steps), but not its 20 x 4: 87.5 % of 32
# against the exact model's 93.8 % on the same seeds (4 lost, 2 gained) and 17.0 +- 5.9 more steps (+18 %).


def cmd_solve(args, parser) -> int:
    """Sort one random scene with MCTS (Algorithm 1) and write result.json and episode.gif."""
    dist = _distribution(args, parser)
    from pushsort_jax import episode, mcts as mcts_lib, solving
    from pushsort_jax.errors import InputError

    from pushsort_jax.world import PhysicsConfig

    engine = _engine(args, parser, pair=True)[0]  # solve also takes a pair PLAN+EXECUTE
    text = args.planning_physics
    if text is None:  # the planning engine's default model
        text = HOST_PLANNING_PHYSICS if engine.split("+")[0] == "mujoco" else "exact"
    try:  # the dataclasses check the values; their field names become the flags
        planning = PhysicsConfig.parse(text)
    except ValueError as err:
        _library_error(parser, err, SOLVE_FLAGS)
    try:  # None: the rollouts run in the planning model (PlannerConfig.rollout_physics)
        rollouts = None if args.rollout_physics in (None, "planning") else PhysicsConfig.parse(args.rollout_physics)
    except ValueError as err:
        _library_error(parser, err, dict(SOLVE_FLAGS, physics="--rollout-physics"))
    try:
        search = mcts_lib.MCTSConfig(max_iterations=args.iterations, num_leaves=args.leaves,
                                     rollout_depth=args.depth, variant=args.variant)
        # --trees 1 is the single tree itself, not a one-tree merge: the same search, the same keys.
        planner = search if args.trees == 1 else mcts_lib.RootParallelMCTS(search, num_trees=args.trees)
        config = episode.PlannerConfig(
            planner=planner,
            lam=args.lam,
            use_trap_test=args.trap_test,
            max_steps=args.max_steps,
            planning_physics=None if planning == PhysicsConfig() else planning,
            check_action=args.check_action,
            rollout_physics=rollouts,
        )
    except ValueError as err:
        _library_error(parser, err, SOLVE_FLAGS)
    try:
        result = solving.solve_and_save(dist, config, args.out, seed=args.seed, engine=engine, policy=args.policy,
                                        log=lambda line: print(line, flush=True))
    except InputError as err:  # the library names its argument; say the flag
        _library_error(parser, err, SOLVE_FLAGS)
    status = "sorted" if result["success"] else f"failed ({result['failure_reason']})"
    print(f"{status} after {result['steps']} steps; {result['planning_seconds_per_action']:.2f} s planning per action; "
          f"wrote {result['paths']['result']} and {result['paths']['gif']}")
    return 0 if result["success"] else 1


def format_config_list(groups: dict[str, dict[str, str]]) -> str:
    """`pushsort eval --list`: the paper's experiments, then the studies' configs, one study a line."""
    lines = ["The paper's experiments (configs/):", "  " + " ".join(groups.get("paper", {})), "",
             "Studies (studies/STUDY/, each with its README):"]
    studies = {group.removeprefix("study "): names for group, names in groups.items() if group != "paper"}
    width = max(map(len, studies), default=0)
    lines += [f"  {study:<{width}}  {' '.join(names)}" for study, names in studies.items()]
    return "\n".join(lines)


def cmd_eval(args, parser) -> int:
    """Run an experiment config's trials (resumable), then write its summary.

    Exit status: 0 done; 2 a bad input (one line naming the flag or the config file's line;
    ``--debug`` raises it instead, with its traceback); 3 stopped with trials left (the same
    command continues); 4 the --out folder is in use by another run (`evaluate.lock`: one line
    naming that run's process; the same command continues once it ends; nothing was written).
    """
    from pushsort_jax import evaluate, experiment
    from pushsort_jax.errors import InputError, OutDirLocked

    flags = {"out": "--out", "engine": "--engine", "batch_size": "--batch-size", "trials": "--trials",
             "seed_offset": "--seed-offset", "segment_actions": "--segment-actions", "time_budget": "--time-budget",
             "tasks": "--tasks", "methods": "--methods", "adopt": "--adopt"}

    def refuse(err: ValueError):
        if args.debug:
            raise err  # its traceback, and the one of its cause (a config's SyntaxError, ...)
        _library_error(parser, err, flags)

    if args.list:
        print(format_config_list(experiment.config_groups()))
        return 0
    if args.config is None:
        parser.error("the following arguments are required: config (or --list)")

    try:
        exp = experiment.load_experiment(args.config)
    except ValueError as err:
        refuse(err)
    if args.combine:
        if args.adopt or args.summary_only:
            parser.error("--combine writes one table of existing folders to --out: it takes no --adopt or --summary-only")
        try:
            paths = evaluate.write_combined(exp, args.combine, args.out or os.path.join("runs", f"{exp.name}_combined.md"))
        except ValueError as err:
            _library_error(parser, err, dict(flags, folder="--combine"))
        print(f"wrote {', '.join(paths.values())}")
        return 0
    out = args.out or os.path.join("runs", exp.name)
    given = [args.coordinator is not None, args.num_processes is not None, args.process_id is not None]
    if any(given) and not all(given):
        parser.error("--coordinator, --num-processes and --process-id go together (or use --distributed alone)")
    import jax

    if all(given):
        if not 0 <= args.process_id < args.num_processes:
            parser.error(f"--process-id must be in [0, --num-processes={args.num_processes}), got {args.process_id}")
        jax.distributed.initialize(coordinator_address=args.coordinator, num_processes=args.num_processes,
                                   process_id=args.process_id)
    elif args.distributed:
        jax.distributed.initialize()  # cluster auto-detection (SLURM, Open MPI, ...)

    from pushsort_jax import engines

    engine = args.engine or exp.engine
    try:
        engine_name = engines.resolve_pair(engine)[0]
        subset = evaluate.select(exp, args.tasks, args.methods)
        if args.summary_only:
            evaluate.prepare_out_dir(out, exp, exp.digest(engine_name), engine_name)
    except ValueError as err:
        refuse(err)
    # Taken by evaluate.adopt or evaluate.run once it has checked its inputs, held through the
    # summary, given back at the end (or by the kernel, whatever ends the process). --summary-only
    # alone takes none: it writes no results, so it may summarize a running eval's lines so far.
    lock = evaluate.OutDirLock(out)
    if args.adopt and jax.process_count() > 1:
        parser.error("--adopt: runs in one process (adopt first, then start the processes)")
    try:
        if args.adopt or not args.summary_only:
            try:
                if args.adopt:
                    adopted = evaluate.adopt(exp, out, args.adopt, trials=args.trials, seed_offset=args.seed_offset,
                                             engine=engine, tasks=args.tasks, methods=args.methods, lock=lock)
                    print(f"adopted {len(adopted)} trials from {', '.join(args.adopt)}", flush=True)
                if not args.summary_only:
                    evaluate.run(exp, out, trials=args.trials, seed_offset=args.seed_offset, engine=engine,
                                 batch_size=args.batch_size, tasks=args.tasks, methods=args.methods,
                                 segment_actions=args.segment_actions, time_budget=args.time_budget,
                                 mix_tasks=args.mix_tasks, lock=lock, scene_workers=None,  # processes on a many-core host
                                 log=lambda line: print(line, flush=True))  # once the values are checked
            except OutDirLocked as err:  # not a usage error: no usage line, a status of its own
                if args.debug:
                    raise
                message = str(err)  # "out: D is in use by another run (pid ...); the same command continues ..."
                print(f"{parser.prog}: error: {re.sub(r'^out:', '--out:', message)}", file=sys.stderr)
                return 4
            except InputError as err:  # evaluate.run checks every value first; a later ValueError keeps its traceback
                refuse(err)
        if jax.process_index() == 0:
            paths = evaluate.write_summary(exp, out)
            with open(paths["md"]) as f:
                print(f.read())
            print(f"wrote {', '.join(paths.values())}")
    finally:
        lock.release()
    if args.summary_only:
        return 0
    seeds = range(args.seed_offset, args.seed_offset + (args.trials or exp.trials))
    left = sum(map(len, evaluate.pending_trials(subset, evaluate.load_results(out), seeds).values()))
    if left:  # stopped by --time-budget: a script can tell an unfinished run from a finished one
        print(f"{left} trials of this command still to run; the same command continues them", file=sys.stderr)
        return 3
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="pushsort", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("show", help="draw a random scene and a few greedy pushes (PNG + GIF)")
    _scene_args(p)
    p.add_argument("--pushes", type=int, default=6, help="greedy one-step pushes to simulate (default 6)")
    p.add_argument("--engine", default="auto", help=ENGINE_HELP)
    p.add_argument("--out", default="out", help="output directory (default out/)")
    p.set_defaults(func=cmd_show, subparser=p)
    p = sub.add_parser("solve", help="sort one random scene with MCTS (Algorithm 1)")
    _scene_args(p)
    from pushsort_jax import episode, mcts as mcts_lib

    M, P = mcts_lib.MCTSConfig, episode.PlannerConfig
    p.add_argument("--iterations", type=int, default=CLI_ITERATIONS,
                   help=f"MCTS iterations n_max per action (default {CLI_ITERATIONS}, the CLI's, for a quick first run; "
                        f"MCTSConfig.max_iterations, the paper's, is {_default(M, 'max_iterations')})")
    p.add_argument("--leaves", type=int, default=CLI_LEAVES,
                   help=f"leaves K expanded per wave (default {CLI_LEAVES}, the CLI's; MCTSConfig.num_leaves is "
                        f"{_default(M, 'num_leaves')})")
    p.add_argument("--depth", type=int, default=_default(M, "rollout_depth"),
                   help="rollout depth d_max (default: MCTSConfig.rollout_depth, %(default)s)")
    p.add_argument("--trees", type=int, default=1,
                   help="independent search trees per action, merged at the root (mcts.RootParallelMCTS: the paper's "
                        "8 threads read as 8 trees of --iterations each; configs/algorithm1.py runs 8 x 500) "
                        "(default 1: one tree)")
    p.add_argument("--variant", default=_default(M, "variant"),
                   help="tree policy: max (Ours) or avg (Ours-avg) (default: MCTSConfig.variant, %(default)s)")
    p.add_argument("--lam", type=float, default=_default(P, "lam"),
                   help="lambda of the reward (default: PlannerConfig.lam, %(default)s)")
    p.add_argument("--trap-test", action=argparse.BooleanOptionalAction, default=_default(P, "use_trap_test"),
                   help="stop when a search improves g by less than nu = 5%% (IsTrapped as in Algorithm 1; "
                        "default: PlannerConfig.use_trap_test, off)")
    p.add_argument("--max-steps", type=int, default=_default(P, "max_steps"),
                   help="step cap (default: PlannerConfig.max_steps, %(default)s)")
    p.add_argument("--engine", default="auto",
                   help=ENGINE_HELP + ", or a pair PLAN+EXECUTE that plans with one and executes with the other, "
                        "e.g. warp+mujoco")
    p.add_argument("--planning-physics", default=None, metavar="FIELD=VALUE,...",
                   help="plan in a cheaper physics model than the one that executes (PlannerConfig.planning_physics), "
                        "given as world.PhysicsConfig fields that differ from the default, e.g. "
                        "'push_steps=12,settle_steps=2', or 'exact' for the execution model itself; the executed action "
                        "and the reported states keep the default model (default: with --engine mujoco, "
                        f"'{HOST_PLANNING_PHYSICS}', the execution model with its resting objects asleep and "
                        "contact-free pushes skipped, which sorts as well and plans faster; on the other engines the "
                        "execution model)")
    p.add_argument("--rollout-physics", default=None, metavar="FIELD=VALUE,...",
                   help="simulate the truncated rollouts' steps alone in this physics model "
                        "(PlannerConfig.rollout_physics; the same syntax as --planning-physics, or 'planning' for "
                        "the planning model's); expansions stay in the planning model, e.g. "
                        "'push_steps=12,settle_steps=2,sleep_resting=true,skip_contact_free=true', 14 substeps with the "
                        "shortcuts: faster, but on 20 cubes of 4 classes it sorts less often and in more steps "
                        "(default: the planning model's)")
    p.add_argument("--check-action", action=argparse.BooleanOptionalAction, default=_default(P, "check_action"),
                   help="with --planning-physics: push every action once in the execution model before executing and "
                        "replace a chosen action that is invalid there by the best valid one "
                        "(PlannerConfig.check_action; default off)")
    p.add_argument("--policy", default=None, metavar="NAME_OR_PATH",
                   help="learned rollout policy (Sec. V-D): 'learned' (the one shipped with the package, where one "
                        "ships), a file of `pushsort train export` or a run directory of `pushsort train policy`; "
                        "default: uniform random")
    p.add_argument("--out", default="out", help="output directory (default out/)")
    p.set_defaults(func=cmd_solve, subparser=p)
    p = sub.add_parser("eval", help="run an experiment config (configs/NAME.py): batched, sharded, resumable")
    p.add_argument("config", nargs="?", default=None,
                   help="config name (the paper's in configs/, e.g. table1, smoke; a study's in studies/STUDY/; "
                        "--list names them) or a path to a .py config")
    p.add_argument("--list", action="store_true",
                   help="list the shipped configs, the paper's experiments apart from the studies', and exit")
    p.add_argument("--trials", type=int, default=None, help="trials per cell (default: the config's, 100 for the paper's)")
    p.add_argument("--seed-offset", type=int, default=0, help="first trial seed (default 0)")
    p.add_argument("--out", default=None,
                   help="output directory (default runs/CONFIG); one run at a time: a folder another run writes to "
                        "is refused (exit status 4), and the same command continues once that run ends")
    p.add_argument("--engine", default=None,
                   help="physics engine: mjx, mujoco, warp, box2d or auto, or a pair PLAN+EXECUTE that plans with "
                        "one and executes with the other, e.g. warp+mujoco (default: the config's)")
    p.add_argument("--batch-size", type=int, default=None,
                   help="lanes: trials that run at once; a finished trial's lane takes the next one (default: the config's)")
    p.add_argument("--segment-actions", type=int, default=8,
                   help="actions between checkpoints of the trials in flight (default 8; results do not depend on it)")
    p.add_argument("--time-budget", type=float, default=None, metavar="SECONDS",
                   help="stop before a segment that would end past SECONDS (predicted by the last segment's time; "
                        "one always runs), trials in flight saved; the same command "
                        "continues (exit status 3 while trials remain, so `until pushsort eval ...; do :; done` runs to the end)")
    p.add_argument("--tasks", nargs="+", default=None, metavar="TASK",
                   help='only these tasks, in this order (quote each: --tasks "20 objs, 2 classes")')
    p.add_argument("--mix-tasks", action="store_true",
                   help="a method's tasks of one scene layout (object shapes, physics, eps; e.g. 20 cubes of 2, 3 and 4 "
                        "classes, or of 1, 2 and 3 obstacles: a scene's spare obstacle slots are parked far away) "
                        "share one batch's lanes, so that --batch-size 300 runs three such cells of 100 trials at "
                        "once: a GPU plans more trials per second in a larger batch")
    p.add_argument("--methods", nargs="+", default=None, metavar="METHOD", help="only these methods, in this order")
    p.add_argument("--adopt", nargs="+", default=None, metavar="DIR",
                   help="first copy from these results folders the trials of cells equal to this config's (the same "
                        "task, method, physics and engine, under any config's name; `evaluate.adopt`), for this "
                        "command's seeds, each line marked with where it came from; then run what is left")
    p.add_argument("--combine", nargs="+", default=None, metavar="DIR",
                   help="write one table of the config's cells from these results folders, each of one engine (e.g. "
                        "Ours on a GPU, a baseline on the CPU), to --out (a .md file, its .csv beside; default "
                        "runs/CONFIG_combined.md), each cell naming its folder; run nothing")
    p.add_argument("--summary-only", action="store_true",
                   help="only (re)write the summary of existing results (with --adopt: adopt, then write it; run nothing)")
    p.add_argument("--distributed", action="store_true",
                   help="multi-host: jax.distributed.initialize() with cluster auto-detection (SLURM, Open MPI)")
    p.add_argument("--coordinator", default=None, help="multi-host: HOST:PORT of process 0 (with the next two)")
    p.add_argument("--num-processes", type=int, default=None, help="multi-host: number of processes")
    p.add_argument("--process-id", type=int, default=None, help="multi-host: this process's index")
    p.add_argument("--debug", action="store_true",
                   help="a refused input (a config file that does not import, a bad flag) raises with its Python "
                        "traceback instead of one line")
    p.set_defaults(func=cmd_eval, subparser=p)
    from pushsort_jax import train_cli

    train_cli.add_parsers(sub)
    args = parser.parse_args(argv)
    return args.func(args, args.subparser)


if __name__ == "__main__":
    sys.exit(main())
