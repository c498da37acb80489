"""Greedy-policy, Table I's missing column (Sec. VI-B): execute the action the learned rollout
policy ranks first, with no search. The paper leaves it out of Table I because "it fails in
all the problems"; here it runs on 20 cubes of 2 classes with the shipped policy.

No look-ahead means no g_hat, so IsTrapped's improvement test stays off; a trial ends sorted,
invalid, after 15 actions without contact, or at Table I's 1,000-step cap. Reported on seeds
from 100; on the CPU:

    pushsort eval greedy_policy --engine mujoco --seed-offset 100 --trials 100 --batch-size 100 \\
        --time-budget 3600 --out results/eval_greedy_policy
"""

from pushsort_jax.configs._common import cube_tasks, methods, paper_cells
from pushsort_jax.experiment import Experiment, Method

(_GREEDY,) = methods(("Greedy-policy",))

EXPERIMENT = Experiment(
    name="greedy_policy",
    description="Greedy-policy (Sec. VI-B): the shipped learned policy's top-ranked action, no search; 20 cubes, "
                "2 classes, step cap 1000, trap test off; report on seeds from 100",
    tasks=cube_tasks((20,), (2,)),
    methods=(Method("Greedy-policy", _GREEDY.planner, policy="learned"),),
    paper=paper_cells([("20 objs, 2 classes", "Greedy-policy", 0, None, None)]),
    batch_size=100,
)
