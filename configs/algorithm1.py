"""Algorithm 1 as the paper wrote it (issue 25): Table I's "Ours" with IsTrapped's improvement
test ON at the paper's nu = 0.05 (Sec. V-B, VI-A), on 20 cubes of 2 and of 3 classes.

Reported on seeds the study configs never tuned on: run it with ``--seed-offset 100``
(the studies, configs/study_fidelity.py and study_friction.py, use seeds below 100):

    pushsort eval algorithm1 --engine mujoco --seed-offset 100 --trials 64 --tasks "20 objs, 2 classes" \\
        --out benchmarks/results/eval_algorithm1
    pushsort eval algorithm1 --engine mujoco --seed-offset 100 --trials 32 --tasks "20 objs, 3 classes" \\
        --out benchmarks/results/eval_algorithm1
"""

from pushsort_jax.configs._common import cube_tasks, methods, paper_cells
from pushsort_jax.experiment import Experiment

EXPERIMENT = Experiment(
    name="algorithm1",
    description="Algorithm 1 as written: Table I's Ours (n_max 500, K 8, d_max 3) with IsTrapped's improvement test on "
                "(nu 0.05) and the 15-action no-contact rule; 20 cubes, 2 and 3 classes; report on seeds from 100",
    tasks=cube_tasks((20,), (2, 3)),
    methods=methods(("Ours",), use_trap_test=True),
    paper=paper_cells([("20 objs, 2 classes", "Ours", 100, 36.1, 1.3), ("20 objs, 3 classes", "Ours", 98, 66.6, 2.3)]),
    batch_size=16,
)
