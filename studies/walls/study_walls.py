"""Walls study: Table I's "Ours" against the same planner searching g with the walls
counted as obstacles (`episode.WallReward`, our variant of Eq. 5, not the paper's).

Why: the one 30-cube, 4-class failure analysed so far (results/README.md, "why a
30-cube, 4-class trial fails") is a cube pushed against the bottom wall in the first 15 actions,
around which the planner then built another class's cluster; no search up to n_max 8000 or
d_max 6 finds a way out. Keeping class centres off the walls should keep clusters from forming
there. The tasks and seeds are Table I's (same scenes), so each trial pairs with table1's
"Ours" trial of the same seed; "20 objs, 2 classes" checks that the easy cell does not suffer.
Settings as Table I: n_max 500, K 8, d_max 3, trap test off (nu applied afterwards), step cap 1000.
"""

import dataclasses

from pushsort_jax import episode
from pushsort_jax.configs._common import cube_tasks, methods
from pushsort_jax.configs.table1 import EXPERIMENT as TABLE1
from pushsort_jax.experiment import Experiment, Method

_OURS = methods(("Ours",))[0]
_TASKS = cube_tasks((30,), (4,)) + cube_tasks((20,), (2,))

EXPERIMENT = Experiment(
    name="study_walls",
    description="Ours vs. Ours with the walls in E_obst (lam_wall 400), Table I's scenes and settings",
    tasks=_TASKS,
    methods=(_OURS, Method("Ours, walls", dataclasses.replace(_OURS.planner, reward_fn=episode.WallReward()))),
    paper={(t.name, m): TABLE1.paper[t.name, "Ours"] for t in _TASKS for m in ("Ours", "Ours, walls")},
)
