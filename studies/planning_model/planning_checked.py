"""The planning-model sweep, continued: a cheap model ranks, the accurate model vets the next push
(`episode.PlannerConfig.check_action`).

The sweep's best-agreeing cheap model, 14 substeps of 10 ms (studies/planning_model/planning_model.py), plans
within 6 steps of the exact model, but 5 of its 32 trials end in ``invalid_state``: the executed
push carried a cube out of the workspace where the planning model had it stop inside. A 1 cm
edge margin in the planning model (studies/planning_model/planning_margin.py) does not stop the cases where the
cheap model errs by more (11-14 mm in two of them). Here the search runs in the cheap model as
before, and before each action all 10 actions are pushed once in the accurate model; a chosen
action invalid there is replaced by the best-scored valid one (10 pushes a step, against the
search's ~2,000). Same planner (Table I's Ours, n_max 500, K 8, d_max 3, trap test off, nu applied
afterwards), tasks, scenes, seeds and batch as studies/planning_model/planning_model.py.

    pushsort eval planning_checked --engine mujoco --trials 32 --tasks "20 objs, 2 classes" \\
        --out studies/planning_model/eval_planning_checked
"""

from pushsort_jax.configs._common import planning_method, planning_sweep

MODELS = {
    "14 substeps of 10 ms, checked": "timestep=0.01,push_steps=12,settle_steps=2",
}
METHODS = tuple(planning_method(name, text, checked=True) for name, text in MODELS.items())

EXPERIMENT = planning_sweep(
    "planning_checked",
    "Table I's Ours (n_max 500, K 8, d_max 3, trap test off, nu applied afterwards) planning in a cheaper "
    "physics model, every chosen action checked in the default model before it executes there; 20 cubes, "
    "2 and 4 classes",
    METHODS,
)
