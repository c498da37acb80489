"""Run (part of) an experiment config and print its summary table, without the plot.

For machines without matplotlib (the GPU device): ``pushsort eval`` is the same run plus
summary.md/csv/png; this prints the Markdown table to stdout instead.

    python benchmarks/run_eval.py table1 --out runs/table1 --trials 16 --engine mujoco \
        --tasks "20 objs, 2 classes" --methods Ours Greedy-one-step
"""

import argparse
import json
import os

from pushsort_jax import evaluate, experiment


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config")
    p.add_argument("--out", required=True)
    p.add_argument("--trials", type=int, default=None)
    p.add_argument("--seed-offset", type=int, default=0)
    p.add_argument("--engine", default=None)
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--tasks", nargs="+", default=None)
    p.add_argument("--methods", nargs="+", default=None)
    args = p.parse_args()
    exp = experiment.load_experiment(args.config)
    import jax

    d = jax.devices()[0]
    print(f"device: {getattr(d, 'device_kind', d.platform)} x{len(jax.devices())}, {os.cpu_count()} CPU cores", flush=True)
    try:
        evaluate.run(exp, args.out, trials=args.trials, seed_offset=args.seed_offset, engine=args.engine,
                     batch_size=args.batch_size, tasks=args.tasks, methods=args.methods)
    finally:
        for row in evaluate.summarize(exp, args.out):
            if row["trials"]:
                print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
