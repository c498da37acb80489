"""Scene density study: Table I's Greedy-one-step on 20 cubes of 2 classes at three densities.

Why: on Table I's scenes (`SceneDistribution.packing` 0.45: the 20 cubes placed at random in a
centred square 17 cm a side) Greedy-one-step sorted 1 of 100 trials where the paper reports 27 %
in 154 steps (results/eval_table1_gpu_cpu/): 599 of its 600 trials ended after 15 actions without
contact. The paper says "all objects are placed randomly in a 50cm x 50cm workspace" (Sec. VI-A).
If our clump is denser than the paper's scenes, a greedy pusher finds fewer pushes that raise
g(x) at once. Packing 0.2 spreads the cubes over a 25 cm square, 0.06 over 46 cm, about the whole
workspace. The 0.45 task is Table I's own scenes. Trap test off and the 1,000-step cap, as
configs/table1_gpu.py runs Greedy-one-step; seeds below 100 (a study's):

    pushsort eval study_density --engine mujoco --trials 100 --mix-tasks --batch-size 150 \\
        --segment-actions 10 --out studies/scene_density/eval_study_density
"""

from pushsort_jax.configs._common import cube_tasks, methods
from pushsort_jax.configs.table1 import EXPERIMENT as TABLE1
from pushsort_jax.experiment import Experiment, Task

PACKINGS = (0.45, 0.2, 0.06)
_TASKS = tuple(Task(f"20 x 2, packing {p}", t.scene)
               for p in PACKINGS for t in cube_tasks((20,), (2,), packing=p))

EXPERIMENT = Experiment(
    name="study_density",
    description="Greedy-one-step (trap test off) on 20 cubes of 2 classes placed at packing 0.45 (Table I's "
                "scenes), 0.2 and 0.06 (about the whole 50 cm workspace)",
    tasks=_TASKS,
    methods=methods(("Greedy-one-step",)),
    paper={(t.name, "Greedy-one-step"): TABLE1.paper["20 objs, 2 classes", "Greedy-one-step"] for t in _TASKS},
    batch_size=150,
)
