"""The planning-model sweep, continued: fewer substeps on top of the two exact-or-nearly shortcuts.

studies/planning_model/planning_sleep.py found that the exact model with its resting objects asleep and its
contact-free pushes skipped plans as well as the exact model (32 of 32 sorted, -1.1 +- 5.4
steps paired), 1.26-1.42x faster. Fewer substeps alone (studies/planning_model/planning_model.py,
planning_skip.py, planning_checked.py) cost 6-8 more steps at 14 substeps; this config asks
whether 21 or 18 substeps (18 or 15 of pushing, 3 of settling, the same 5 ms timestep, against 24 and 4) with both
shortcuts keep the exact model's success and steps.

Same planner (Table I's Ours, n_max 500, K 8, d_max 3, trap test off, nu applied afterwards), tasks,
scenes, seeds and batch as studies/planning_model/planning_model.py, so every cell pairs with Table I's "Ours"
(`eval_table1_cpu/`) seed by seed (`studies/_tools/paired.py`).

    pushsort eval planning_sleep_substeps --engine mujoco --trials 32 --tasks "20 objs, 2 classes" \\
        --methods "21 substeps, resting objects asleep, contact-free skipped" \\
        --out studies/planning_model/eval_planning_sleep_substeps
    pushsort eval planning_sleep_substeps --engine mujoco --trials 32 --tasks "20 objs, 2 classes" \\
        --methods "18 substeps, resting objects asleep, contact-free skipped" \\
        --out studies/planning_model/eval_planning_sleep_substeps_18

(Two directories of one config only so that the two cells could run side by side: a results directory is
locked by the run that writes it.)
"""

from pushsort_jax.configs._common import planning_method, planning_sweep

# name -> the planning model, as `PhysicsConfig.parse` reads it
MODELS = {
    "21 substeps, resting objects asleep, contact-free skipped":
        "push_steps=18,settle_steps=3,sleep_resting=true,skip_contact_free=true",
    "18 substeps, resting objects asleep, contact-free skipped":
        "push_steps=15,settle_steps=3,sleep_resting=true,skip_contact_free=true",
}
METHODS = tuple(planning_method(name, text) for name, text in MODELS.items())

EXPERIMENT = planning_sweep(
    "planning_sleep_substeps",
    "Table I's Ours (n_max 500, K 8, d_max 3, trap test off, nu applied afterwards) planning in a "
    "model of fewer substeps with its resting objects asleep and contact-free pushes skipped, "
    "executing in the default model; 20 cubes, 2 and 4 classes",
    METHODS,
)
