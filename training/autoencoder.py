"""Stage 1 of the learned rollout policy (Sec. V-D): the autoencoder f of Fig. 3.

    python training/autoencoder.py --preset tiny --out runs/ae   # seconds on a CPU after compiling
    python training/autoencoder.py --preset full --out runs/ae   # the paper's 120k images, on a GPU

Writes config.json, checkpoints/, history.json and loss.png to --out; the same command resumes.
The configuration is the library's preset (`training.PRESETS`, which ``pushsort train
autoencoder`` runs too). To make a recipe of your own, copy this file and change `config`,
e.g. ``dataclasses.replace(training.PRESETS[preset].autoencoder, epochs=20)``.
"""

import sys

from pushsort_jax import train_cli, training


def config(preset: str) -> training.AutoencoderTrainConfig:
    return training.PRESETS[preset].autoencoder


if __name__ == "__main__":
    sys.exit(train_cli.run_recipe("autoencoder", config, __doc__))
