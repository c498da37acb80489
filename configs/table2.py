"""Table II: Ours with dynamic iterations (n_min 500, n_max 1500, nu_t 0.2) on 20-40 cubes of
2, 3 and 4 classes (Sec. VI-C)."""

from pushsort_jax import episode, mcts
from pushsort_jax.configs._common import cube_tasks, paper_cells
from pushsort_jax.experiment import Experiment, Method

_OBJECTS = (20, 25, 30, 35, 40)
_PAPER = {  # classes: [(success %, steps, sem) per object count]
    2: [(100, 34.6, 1.8), (99, 56.5, 2.7), (97, 72.2, 3.0), (89, 98.0, 4.9), (84, 121.0, 6.0)],
    3: [(99, 65.5, 2.3), (95, 85.4, 3.7), (94, 113.4, 4.6), (87, 146.5, 5.9), (77, 185.6, 9.3)],
    4: [(99, 78.5, 2.7), (94, 109.9, 3.9), (90, 159.6, 6.2), (78, 202.6, 8.4), (71, 234.2, 11.0)],
}

EXPERIMENT = Experiment(
    name="table2",
    description="Table II: Ours, n_min 500 / n_max 1500 / nu_t 0.2, d_max 3, 20-40 cubes, 2-4 classes, step cap 1000",
    tasks=cube_tasks(_OBJECTS, (2, 3, 4)),
    methods=(Method("Ours", episode.PlannerConfig(
        planner=mcts.MCTSConfig(min_iterations=500, max_iterations=1500, improvement_threshold=0.2, num_leaves=8),
        max_steps=1000, use_trap_test=False)),),
    paper=paper_cells((f"{n} objs, {c} classes", "Ours", *cell)
                      for c, row in _PAPER.items() for n, cell in zip(_OBJECTS, row)),
)
