"""Table III: friction noise N(0, p c_f) on each object's ground friction in the executed
model only, p in {0, 0.5, 0.75}; Ours with n_max 500 on 20 and 30 cubes of 2-4 classes
(Sec. VI-D)."""

from pushsort_jax.configs._common import methods, paper_cells
from pushsort_jax.experiment import Experiment, Task
from pushsort_jax.scene import SceneDistribution

_LEVELS = ((0.0, "no noise"), (0.5, "mild"), (0.75, "severe"))
_PAPER = {  # (objects, classes): [(success %, steps, sem) per noise level]
    (20, 2): [(100, 36.1, 1.3), (100, 36.1, 1.2), (99, 39.6, 2.0)],
    (30, 2): [(96, 77.5, 3.6), (97, 78.1, 3.2), (97, 81.8, 3.9)],
    (20, 3): [(98, 66.6, 2.3), (96, 71.9, 2.9), (95, 83.2, 3.7)],
    (30, 3): [(91, 131.5, 5.1), (91, 144.5, 7.0), (91, 151.2, 6.5)],
    (20, 4): [(97, 80.1, 2.3), (95, 83.2, 3.7), (98, 83.7, 3.6)],
    (30, 4): [(89, 162.6, 4.6), (89, 182.7, 6.6), (82, 195.9, 8.7)],
}


def _name(n, c, label):
    return f"{n} objs, {c} classes, {label}"


EXPERIMENT = Experiment(
    name="table3_noise",
    description="Table III: Ours, n_max 500, with friction noise p in {0, 0.5, 0.75} in the executed model only",
    tasks=tuple(Task(_name(n, c, label), SceneDistribution(num_objects=n, num_classes=c), friction_noise=p)
                for (n, c) in _PAPER for p, label in _LEVELS),
    methods=methods(("Ours",)),
    paper=paper_cells((_name(n, c, label), "Ours", *cell)
                      for (n, c), row in _PAPER.items() for (p, label), cell in zip(_LEVELS, row)),
)
