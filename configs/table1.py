"""Table I: every method on 20 and 30 cubes of 2, 3 and 4 classes, n_max = 500 (Sec. VI-B)."""

from pushsort_jax.configs._common import cube_tasks, methods, paper_cells
from pushsort_jax.experiment import Experiment

METHODS = ("Greedy-one-step", "Greedy-rollout", "MCTS-no-rollout", "ILS-3", "ILS-6", "Ours-avg", "Ours")

# (success %, steps mean, steps s.e.m.) per column of METHODS, per task.
_PAPER = {
    "20 objs, 2 classes": [(27, 154.0, 10.7), (84, 41.4, 1.3), (87, 39.8, 1.6), (51, 178.2, 9.6), (76, 218.9, 14.9), (100, 46.4, 2.0), (100, 36.1, 1.3)],
    "30 objs, 2 classes": [(10, 231.2, 37.5), (41, 64.4, 3.3), (66, 65.7, 2.4), (22, 294.4, 17.4), (42, 368.0, 25.6), (97, 93.5, 3.5), (96, 77.5, 3.6)],
    "20 objs, 3 classes": [(14, 170.6, 20.7), (49, 61.3, 2.3), (54, 56.5, 2.0), (40, 232.2, 17.5), (62, 287.5, 14.6), (96, 81.0, 3.1), (98, 66.6, 2.3)],
    "30 objs, 3 classes": [(3, 291.3, 27.5), (17, 98.5, 5.1), (25, 99.2, 4.7), (10, 421.6, 30.5), (19, 535.0, 26.9), (88, 152.3, 5.6), (91, 131.5, 5.1)],
    "20 objs, 4 classes": [(6, 176.7, 15.1), (36, 74.4, 2.3), (43, 71.6, 2.8), (28, 262.1, 14.4), (57, 329.3, 16.3), (95, 94.7, 2.7), (97, 80.1, 2.3)],
    "30 objs, 4 classes": [(0, None, None), (2, 113.0, 13.4), (12, 108.1, 4.2), (4, 525.7, 10.3), (8, 726.5, 36.0), (85, 182.6, 5.0), (89, 162.6, 4.6)],
}

EXPERIMENT = Experiment(
    name="table1",
    description="Table I: baselines vs. Ours on 20 and 30 cubes, 2-4 classes, n_max 500, d_max 3, step cap 1000",
    tasks=cube_tasks((20, 30), (2, 3, 4)),
    methods=methods(METHODS),
    paper=paper_cells((t, m, *cell) for t, row in _PAPER.items() for m, cell in zip(METHODS, row)),
)
