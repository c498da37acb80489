"""The planning-model sweep, continued: the exact model with its resting objects asleep
(`world.PhysicsConfig.sleep_resting`), alone and with contact-free pushes skipped.

In a push most objects rest and nothing touches them. MuJoCo C then puts them to sleep from the
push's first substep and skips them in every stage of the step until something awake touches them
(the committed cells ran when MuJoCo let them sleep after 10 substeps at rest; both give the
simulated push up to round-off). Such an object feels no force, so it would not have moved: the
push comes out as simulated up to the solver's round-off (1e-12 m, tests/test_sleep_resting.py). The first model is therefore the
exact model, computed faster; its cell checks that on the task, trial by trial, against Table I's
"Ours" on the same seeds (`eval_table1_cpu/`). The second one also answers contact-free pushes
without simulating them (studies/planning_model/planning_skip.py), which leaves resting objects where they were
where the simulation moves them by tenths of a millimetre.

Same planner (Table I's Ours, n_max 500, K 8, d_max 3, trap test off, nu applied afterwards), tasks,
scenes, seeds and batch as studies/planning_model/planning_model.py. `benchmarks/planning_speed.py --models
sleep_resting=true sleep_resting=true,skip_contact_free=true` times them.

    pushsort eval planning_sleep --engine mujoco --trials 16 --tasks "20 objs, 2 classes" \\
        --methods "exact, resting objects asleep" --out studies/planning_model/eval_planning_sleep
"""

from pushsort_jax.configs._common import planning_method, planning_sweep

# name -> the planning model, as `PhysicsConfig.parse` reads it
MODELS = {
    "exact, resting objects asleep": "sleep_resting=true",
    "exact, resting objects asleep, contact-free skipped": "sleep_resting=true,skip_contact_free=true",
}
METHODS = tuple(planning_method(name, text) for name, text in MODELS.items())

EXPERIMENT = planning_sweep(
    "planning_sleep",
    "Table I's Ours (n_max 500, K 8, d_max 3, trap test off, nu applied afterwards) planning in the "
    "default physics model with its resting objects asleep (MuJoCo C's sleeping), alone and with "
    "contact-free pushes skipped, executing in the default model; 20 cubes, 2 and 4 classes",
    METHODS,
)
