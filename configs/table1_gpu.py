"""Table I with Algorithm 1 as written, every task and method, sized for one GPU.

The same six tasks and seven columns as configs/table1.py, with two changes that make the
"Ours" columns Algorithm 1 as the paper wrote it (configs/algorithm1.py says why):

* "Ours" is configs/algorithm1.py's method itself: 8 root-parallel trees of n_max 500 (the
  paper's 8 threads), K 8, d_max 3, IsTrapped's improvement test on (nu 0.05). Its cells share
  their config hash with algorithm1's, so `results/eval_algorithm1`'s trials can be adopted into
  a run on their engine (``--engine mujoco``; a cell's key names its engine, `evaluate.cell_key`).
* "Ours-avg" is the same with the "avg" exploitation term (Eq. 10).
* Every method but Greedy-one-step runs inside Algorithm 1's loop with the trap test on, as the
  paper's comparison does; nothing is applied afterwards. Greedy-one-step's g_hat is its best
  one-step reward, rarely 5 % above g(x), so the test ended all 600 of its trials at steps 0-12
  (median 0), where the paper reports 27 % sorted in 154 steps at 20 x 2
  (results/eval_table1_gpu_cpu_v0/; `baselines.GreedyOneStep` says to keep it off). It runs with
  the test off: the no-contact rule and the step cap end it.

A batch of 256 trials is what one GPU plans fastest (benchmarks/README.md, "Warp on a GPU"). A
cell has 100 trials, so ``--mix-tasks`` lets the three 20-cube tasks (2, 3 and 4 classes: one scene
layout) share one batch of 300 lanes, and the three 30-cube tasks another; on a CPU pass
``--batch-size 8``. The search runs in MuJoCo Warp and each executed push in MuJoCo C
(``--engine warp+mujoco``, `engines.resolve_pair`): with Warp alone, 5 of the first 10 trials to end
did so in Warp's penetration (results/eval_table1_gpu_warp/). Reported on seeds from 100, which no
study tuned on:

    pip install -e ".[cuda]"
    pushsort eval table1_gpu --engine warp+mujoco --seed-offset 100 --trials 100 --mix-tasks --batch-size 300 \\
        --methods Ours --tasks "20 objs, 2 classes" "20 objs, 3 classes" "20 objs, 4 classes" \\
        --time-budget 3600 --out results/eval_table1_gpu
"""

import dataclasses

from pushsort_jax.configs import table1
from pushsort_jax.configs._common import methods
from pushsort_jax.configs.algorithm1 import EXPERIMENT as ALGORITHM1
from pushsort_jax.experiment import Experiment, Method
from pushsort_jax.mcts import RootParallelMCTS

(_OURS,) = (m for m in ALGORITHM1.methods if m.name == "Ours")
_BASELINES = (methods(("Greedy-one-step",), use_trap_test=False)
              + methods(("Greedy-rollout", "MCTS-no-rollout", "ILS-3", "ILS-6", "Ours-avg"), use_trap_test=True))


def _eight_trees(method: Method) -> Method:
    return Method(method.name, dataclasses.replace(
        method.planner, planner=RootParallelMCTS(method.planner.planner, num_trees=8)))


EXPERIMENT = Experiment(
    name="table1_gpu",
    description="Table I with Algorithm 1 as written: every method inside Algorithm 1's loop with IsTrapped's "
                "improvement test on (nu 0.05), but Greedy-one-step (its one-step g_hat would end every trial at "
                "once); Ours and Ours-avg as 8 root-parallel trees of n_max 500 (the "
                "paper's 8 threads), K 8, d_max 3; 20 and 30 cubes, 2-4 classes; report on seeds from 100",
    tasks=table1.EXPERIMENT.tasks,
    methods=tuple(_eight_trees(m) if m.name == "Ours-avg" else m for m in _BASELINES) + (_OURS,),
    paper=table1.EXPERIMENT.paper,
    batch_size=256,
)
