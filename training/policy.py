"""Stage 3 of the learned rollout policy (Sec. V-D): the ResNet rollout policy of Fig. 4.

    python training/policy.py --preset tiny --data runs/data --encoder runs/ae --out runs/policy
    python training/policy.py --preset full --data runs/data --encoder runs/ae --out runs/policy

Trains on the data of training/collect.py with the encoder of training/autoencoder.py frozen
(both of the same preset); writes config.json, checkpoints/ (the encoder included),
history.json and loss.png to --out; the same command resumes. The configuration is the
library's preset (`training.PRESETS`, which ``pushsort train policy`` runs too). To make a
recipe of your own, copy this file and change `config`, e.g.
``dataclasses.replace(training.PRESETS[preset].policy, epochs=60)``.
"""

import sys

from pushsort_jax import train_cli, training


def config(preset: str) -> training.PolicyTrainConfig:
    return training.PRESETS[preset].policy


if __name__ == "__main__":
    sys.exit(train_cli.run_recipe("policy", config, __doc__))
