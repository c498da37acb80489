"""Algorithm 1 as the paper wrote it (studies/trap_test/ and studies/root_parallel/ say why): Table I's "Ours" with IsTrapped's improvement
test ON at the paper's nu = 0.05 (Sec. V-B, VI-A), on 20 cubes of 2 and of 3 classes.

"Ours" here is the paper's MCTS "with 8 threads" (Sec. VI-E) read as root parallelisation:
8 independent trees of Table I's setting (n_max 500 each, K 8, d_max 3, random rollouts),
merged at the root (`mcts.RootParallelMCTS`); g_hat is the best reward any tree saw. One tree
of 500 (configs/table1.py) stalls the trap test on 30 % of 20 x 2 (eval_table1_cpu cut at
nu 0.05); more search per action removed the stalls on the screening seeds
(studies/search_budget/study_budget.py: one tree of 2,000 sorted 16 of 16, seeds 0-15).

Reported on seeds the study configs never tuned on: run it with ``--seed-offset 100``
(the studies, studies/*/study_*.py, use seeds below 100):

    pushsort eval algorithm1 --engine mujoco --seed-offset 100 --trials 64 --tasks "20 objs, 2 classes" \\
        --batch-size 8 --out results/eval_algorithm1
    pushsort eval algorithm1 --engine mujoco --seed-offset 100 --trials 32 --tasks "20 objs, 3 classes" \\
        --batch-size 8 --out results/eval_algorithm1
"""

import dataclasses

from pushsort_jax.configs._common import cube_tasks, methods, paper_cells
from pushsort_jax.experiment import Experiment, Method
from pushsort_jax.mcts import RootParallelMCTS

(_ONE_TREE,) = methods(("Ours",), use_trap_test=True)

EXPERIMENT = Experiment(
    name="algorithm1",
    description="Algorithm 1 as written: Table I's Ours (n_max 500, K 8, d_max 3) on the paper's 8 threads as 8 "
                "root-parallel trees, with IsTrapped's improvement test on (nu 0.05) and the 15-action no-contact "
                "rule; 20 cubes, 2 and 3 classes; report on seeds from 100",
    tasks=cube_tasks((20,), (2, 3)),
    methods=(Method("Ours", dataclasses.replace(
        _ONE_TREE.planner, planner=RootParallelMCTS(_ONE_TREE.planner.planner, num_trees=8))),),
    paper=paper_cells([("20 objs, 2 classes", "Ours", 100, 36.1, 1.3), ("20 objs, 3 classes", "Ours", 98, 66.6, 2.3)]),
    batch_size=8,
)
