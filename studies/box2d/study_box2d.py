"""The transition-model screen: Algorithm 1 as written (trap test on, nu = 0.05) planning and
executing in Box2D, the paper's engine (`engines.box2d`), instead of MuJoCo.

Everything else is Table I's "Ours" as in the other screens (n_max 500, K 8, d_max 3, batch 16),
on the same scenes and seeds: only the transition model changes. The MuJoCo row on the same seeds
is `eval_table1_cpu/` cut at nu = 0.05 afterwards. Box2D simulates one push at a time on one
host thread (about 2 ms a push with the search, studies/box2d/README.md), so a 16-trial cell takes about half an hour on a CPU core.
"""

import dataclasses

from pushsort_jax.configs._common import algorithm1_screen
from pushsort_jax.experiment import Task
from pushsort_jax.scene import SceneDistribution

EXPERIMENT = dataclasses.replace(
    algorithm1_screen(
        "study_box2d",
        "Algorithm 1 as written (trap test on, nu 0.05): Table I's Ours (n_max 500, K 8, d_max 3), 20 cubes x 2 "
        "classes, planning and executing in Box2D (the paper's engine) instead of MuJoCo",
        (Task("20 x 2, Box2D", SceneDistribution(num_objects=20, num_classes=2)),),
    ),
    engine="box2d",
)
