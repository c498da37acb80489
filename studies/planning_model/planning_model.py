"""The planning-model sweep: plan in a cheaper physics model than the one that executes
(`episode.PlannerConfig.planning_physics`, `rollout_physics`), judged by the task.

Table I's "Ours" (n_max 500, K 8, d_max 3) on 20 cubes of 2 and of 4 classes, one method per
planning model, every one on the same scenes and seeds and executing in the default model
(`world.PhysicsConfig()`: 24 + 4 substeps of 5 ms, 20 solver and line-search iterations).
"exact" plans in the execution model itself: Table I's "Ours" (the same cell as
`eval_table1_cpu/`'s, seeds 0-98). The trap test is as Table I runs it here (off; the summary
applies nu afterwards, exactly, `evaluate.with_trap_test`), so one run gives success with and
without IsTrapped. `benchmarks/planning_speed.py --models` times the same models' searches side
by side.

This is every candidate the sweep has tried: first fewer substeps, longer substeps and fewer
solver iterations everywhere (`FIRST`), then the families that grew from them, each of which has
a config of its own for its cells (studies/planning_model/planning_skip.py, planning_checked.py,
planning_margin.py, planning_sleep.py, planning_sleep_substeps.py, planning_rollouts.py). A cell
is the same cell under any config (`evaluate.adopt.cell_key`), so this config's folder takes the
trials the family configs ran instead of running them again:

    pushsort eval planning_model --engine mujoco --trials 32 --summary-only \
        --out studies/planning_model/eval_planning_model --adopt results/eval_table1_cpu \
        studies/planning_model/eval_planning_model_v0 results/eval_planning_{skip,checked,margin} \
        results/eval_planning_{sleep,sleep_substeps,sleep_substeps_18,rollouts}

The default becomes the cheapest model whose success is within one standard error of the exact
model's and whose steps are at most 5 % more.
"""

from pushsort_jax.studies.planning_model import (
    planning_checked,
    planning_margin,
    planning_rollouts,
    planning_skip,
    planning_sleep,
    planning_sleep_substeps,
)
from pushsort_jax.configs._common import planning_method, planning_sweep

# name -> the planning model, as `PhysicsConfig.parse` reads it ("exact": the execution model).
FIRST = {
    "exact": "exact",
    "21 substeps": "push_steps=18,settle_steps=3",
    "18 substeps": "push_steps=15,settle_steps=3",
    "14 substeps": "push_steps=12,settle_steps=2",
    "10 substeps": "push_steps=9,settle_steps=1",
    "14 substeps of 10 ms": "timestep=0.01,push_steps=12,settle_steps=2",
    "10 substeps of 10 ms": "timestep=0.01,push_steps=9,settle_steps=1",
    "14 substeps, 8 solver iterations": "push_steps=12,settle_steps=2,solver_iterations=8,ls_iterations=8",
}

EXPERIMENT = planning_sweep(
    "planning_model",
    "Table I's Ours (n_max 500, K 8, d_max 3, trap test off, nu applied afterwards) planning in a cheaper "
    "physics model than the default one that executes: every candidate tried; 20 cubes, 2 and 4 classes",
    (*(planning_method(name, text) for name, text in FIRST.items()),
     *planning_skip.METHODS, *planning_checked.METHODS, *planning_margin.METHODS,
     *planning_sleep.METHODS, *planning_sleep_substeps.METHODS, *planning_rollouts.METHODS),
)
