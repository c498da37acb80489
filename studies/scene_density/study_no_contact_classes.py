"""Greedy-one-step without the no-contact rule on Table I's 20-cube scenes of 3 and 4 classes.

study_no_contact.py's question on Table I's other 20-cube tasks: with the rule off, a trial ends
sorted or at the 1,000-step cap. Seeds below 100 (a study's); the paper's Greedy-one-step sorted
14 % (20 x 3) and 6 % (20 x 4), with the rule:

    pushsort eval study_no_contact_classes --engine mujoco --trials 100 --mix-tasks --batch-size 200 \\
        --segment-actions 20 --out studies/scene_density/eval_study_no_contact_classes
"""

from pushsort_jax.configs._common import cube_tasks
from pushsort_jax.configs.table1 import EXPERIMENT as TABLE1
from pushsort_jax.experiment import Experiment
from pushsort_jax.studies.scene_density.study_no_contact import EXPERIMENT as NO_CONTACT

(_METHOD,) = NO_CONTACT.methods
_TASKS = cube_tasks((20,), (3, 4))

EXPERIMENT = Experiment(
    name="study_no_contact_classes",
    description="Greedy-one-step (trap test off) on Table I's 20-cube scenes of 3 and 4 classes with the "
                "no-contact rule off: a trial ends sorted or at the 1,000-step cap",
    tasks=_TASKS,
    methods=(_METHOD,),
    paper={(t.name, _METHOD.name): TABLE1.paper[t.name, "Greedy-one-step"] for t in _TASKS},
    batch_size=200,
)
