"""Fig. 7 (simulation part): the real robot's 0.39 m x 0.25 m workspace with 2 x 6 and 3 x 5
cubes, Ours with n_max 500 (Sec. VI-D; the paper's simulation column, 100 trials)."""

from pushsort_jax.configs._common import methods, paper_cells
from pushsort_jax.experiment import Experiment, Task
from pushsort_jax.scene import SceneDistribution

_WORKSPACE = (0.39, 0.25)

EXPERIMENT = Experiment(
    name="fig7_workspace",
    description="Fig. 7 (simulation): 0.39 x 0.25 m workspace, 2 x 6 and 3 x 5 cubes, Ours n_max 500",
    tasks=(Task("2x6 cubes", SceneDistribution(num_objects=12, num_classes=2, workspace=_WORKSPACE)),
           Task("3x5 cubes", SceneDistribution(num_objects=15, num_classes=3, workspace=_WORKSPACE))),
    methods=methods(("Ours",)),
    paper=paper_cells([("2x6 cubes", "Ours", 96, 31.5, 1.2), ("3x5 cubes", "Ours", 99, 23.9, 0.6)]),
)
