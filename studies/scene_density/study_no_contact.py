"""Greedy-one-step without the no-contact rule, on Table I's 20 x 2 scenes.

Why: on every scene density of study_density, 93-99 of 100 Greedy-one-step trials ended after 15
actions without contact (Sec. VI-A's limit): where no push raises g(x), the pushes that touch
nothing tie at g(x) and the random tie-break (Sec. VI-B) picks one. The paper's greedy that
sorted took 154 steps on average. Here the limit is the step cap alone (1,000), so a trial ends
when it sorts or at the cap: if the paper's 27 % comes back, the limit is what ends ours. Same
scenes and seeds as study_density's packing-0.45 task (Table I's), so the trials pair:

    pushsort eval study_no_contact --engine mujoco --trials 100 --batch-size 100 \\
        --segment-actions 20 --out studies/scene_density/eval_study_no_contact
"""

import dataclasses

from pushsort_jax.configs._common import cube_tasks, methods
from pushsort_jax.configs.table1 import EXPERIMENT as TABLE1
from pushsort_jax.experiment import Experiment, Method, Task

(_GREEDY,) = methods(("Greedy-one-step",))
_TASK = Task("20 x 2, packing 0.45", cube_tasks((20,), (2,))[0].scene)

EXPERIMENT = Experiment(
    name="study_no_contact",
    description="Greedy-one-step (trap test off) on Table I's 20 x 2 scenes with the no-contact rule off: "
                "a trial ends sorted or at the 1,000-step cap",
    tasks=(_TASK,),
    methods=(Method("Greedy-one-step, no-contact rule off",
                    dataclasses.replace(_GREEDY.planner, max_no_contact=_GREEDY.planner.max_steps)),),
    paper={(_TASK.name, "Greedy-one-step, no-contact rule off"): TABLE1.paper["20 objs, 2 classes", "Greedy-one-step"]},
    batch_size=100,
)
