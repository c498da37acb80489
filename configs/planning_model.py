"""Issue 26's sweep: plan in a cheaper physics model than the one that executes
(`episode.PlannerConfig.planning_physics`), judged by the task.

Table I's "Ours" (n_max 500, K 8, d_max 3) on 20 cubes of 2 and of 4 classes, one method per
planning model, every one on the same scenes and seeds and executing in the default model
(`world.PhysicsConfig()`: 24 + 4 substeps of 5 ms, 20 solver and line-search iterations).
"exact" plans in the execution model itself: Table I's "Ours" (the same planner and config hash
of its cell, so at batch 16 `eval_table1_cpu/`'s trials are its trials, seeds 0-98). The trap test is as Table I runs
it here (off; the summary applies nu afterwards, exactly, `evaluate.with_trap_test`), so one run
gives success with and without IsTrapped. `benchmarks/planning_speed.py --models` times the same
models' searches side by side.

The default becomes the cheapest model whose success is within one standard error of the exact
model's and whose steps are at most 5 % more.
"""

import dataclasses

from pushsort_jax.configs._common import cube_tasks, methods
from pushsort_jax.experiment import Experiment, Method
from pushsort_jax.world import PhysicsConfig

# name -> the planning model, as `PhysicsConfig.parse` reads it ("exact": the execution model).
MODELS = {
    "exact": "exact",
    "21 substeps": "push_steps=18,settle_steps=3",
    "18 substeps": "push_steps=15,settle_steps=3",
    "14 substeps": "push_steps=12,settle_steps=2",
    "10 substeps": "push_steps=9,settle_steps=1",
    "14 substeps of 10 ms": "timestep=0.01,push_steps=12,settle_steps=2",
    "10 substeps of 10 ms": "timestep=0.01,push_steps=9,settle_steps=1",
    "14 substeps, 8 solver iterations": "push_steps=12,settle_steps=2,solver_iterations=8,ls_iterations=8",
}


def planning_method(name: str, text: str) -> Method:
    (ours,) = methods(("Ours",))
    physics = PhysicsConfig.parse(text)
    planning = None if text == "exact" else physics
    return Method(name, dataclasses.replace(ours.planner, planning_physics=planning))


EXPERIMENT = Experiment(
    name="planning_model",
    description="Table I's Ours (n_max 500, K 8, d_max 3, trap test off, nu applied afterwards) planning in a cheaper "
                "physics model than the default one that executes; 20 cubes, 2 and 4 classes",
    tasks=cube_tasks((20,), (2, 4)),
    methods=tuple(planning_method(name, text) for name, text in MODELS.items()),
    batch_size=16,
)
