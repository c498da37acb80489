"""Stage 2 of the learned rollout policy (Sec. V-D): planning data of the uniform rollout policy.

    python training/collect.py --preset tiny --out runs/data   # 4 trials of 6 cubes on a CPU
    python training/collect.py --preset full --out runs/data   # 300 trials each of 16, 20, 24 cubes

Writes collect.json and one shard per batch of trials to --out; the same command adds only the
scene seeds no shard holds yet. The configuration is the library's preset (`training.PRESETS`,
which ``pushsort train collect`` runs too). To make a recipe of your own, copy this file and
change `config`, e.g. ``dataclasses.replace(training.PRESETS[preset].collect, trials=600)``.
"""

import sys

from pushsort_jax import train_cli, training


def config(preset: str) -> training.CollectConfig:
    return training.PRESETS[preset].collect


if __name__ == "__main__":
    sys.exit(train_cli.run_recipe("collect", config, __doc__))
