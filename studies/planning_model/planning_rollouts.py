"""The planning-model sweep, continued: a cheaper model for the truncated rollouts alone.

Every iteration makes 1 + d_max pushes: one expansion, whose state the tree keeps and plans on
from, and d_max = 3 rollout steps, whose states only give the rollout's g_max (Eq. 8) and are
then dropped. studies/planning_model/planning_sleep_substeps.py found that fewer substeps everywhere lose
success or steps (21 substeps: +4.7 +- 5.4 steps; 18: 91 % against 97 %). Here the expansions
stay in the exact model with both exact-or-nearly shortcuts (studies/planning_model/planning_sleep.py:
resting objects asleep, contact-free pushes skipped), and only the rollouts' steps
(`PlannerConfig.rollout_physics`) take fewer substeps with the same shortcuts.

Same planner (Table I's Ours, n_max 500, K 8, d_max 3, trap test off, nu applied afterwards), tasks,
scenes, seeds and batch as studies/planning_model/planning_model.py, so every cell pairs with Table I's "Ours"
(`eval_table1_cpu/`) seed by seed (`studies/_tools/paired.py`).

    pushsort eval planning_rollouts --engine mujoco --trials 32 --tasks "20 objs, 2 classes" \\
        --methods "rollouts in 14 substeps" --out studies/planning_model/eval_planning_rollouts
"""

from pushsort_jax.configs._common import planning_method, planning_sweep

# The expansions' model: studies/planning_model/planning_sleep.py's, `pushsort solve`'s default on the C engine.
EXPANSIONS = "sleep_resting=true,skip_contact_free=true"

# name -> the rollouts' model, as `PhysicsConfig.parse` reads it
ROLLOUTS = {
    "rollouts in 14 substeps": "push_steps=12,settle_steps=2,sleep_resting=true,skip_contact_free=true",
    "rollouts in 21 substeps": "push_steps=18,settle_steps=3,sleep_resting=true,skip_contact_free=true",
}
METHODS = tuple(planning_method(name, EXPANSIONS, rollouts=text) for name, text in ROLLOUTS.items())

EXPERIMENT = planning_sweep(
    "planning_rollouts",
    "Table I's Ours (n_max 500, K 8, d_max 3, trap test off, nu applied afterwards) expanding in the "
    "default model with its resting objects asleep and contact-free pushes skipped, and rolling out "
    "in a model of fewer substeps with the same shortcuts, executing in the default model; 20 cubes, "
    "2 and 4 classes",
    METHODS,
)
