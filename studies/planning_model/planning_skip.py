"""The planning-model sweep, continued: planning models that skip contact-free pushes
(`world.PhysicsConfig.skip_contact_free`).

A third to a half of a search's pushes keep clear of every object (`world.push_touches_nothing`,
the pusher's swept region against every object's footprint with 1 mm to spare). Simulated,
such a push leaves the objects within a fraction of a millimetre of where they were; a planning
model with ``skip_contact_free`` answers it so without simulating it, which the C engine turns
into time (`benchmarks/planning_speed.py --models`). The execution model simulates every push.

The first model pushes in 14 substeps of 7.5 ms (105 ms, the execution model 28 of 5 ms): of the
14-substep models, its objects travel as far as the execution model's (`benchmarks/model_agreement.py`: 1.004,
against 0.947 at 10 ms, whose checked cell sorted as often as the exact model but in 7.5 more
steps).
Same planner (Table I's Ours, n_max 500, K 8, d_max 3, trap test off, nu applied afterwards), tasks,
scenes, seeds and batch as studies/planning_model/planning_model.py; "checked" as in studies/planning_model/planning_checked.py
(the execution model vets the chosen push).

    pushsort eval planning_skip --engine mujoco --trials 32 --tasks "20 objs, 2 classes" \\
        --methods "14 substeps of 7.5 ms, checked, contact-free skipped" --out studies/planning_model/eval_planning_skip
"""

from pushsort_jax.configs._common import planning_method, planning_sweep

# name -> (the planning model as `PhysicsConfig.parse` reads it, whether the execution model vets the push)
MODELS = {
    "14 substeps of 7.5 ms, checked, contact-free skipped": (
        "timestep=0.0075,push_steps=12,settle_steps=2,skip_contact_free=true", True),
    "14 substeps of 10 ms, checked, contact-free skipped": (
        "timestep=0.01,push_steps=12,settle_steps=2,skip_contact_free=true", True),
    "exact, contact-free skipped": ("skip_contact_free=true", False),
    "18 substeps, checked, contact-free skipped": ("push_steps=15,settle_steps=3,skip_contact_free=true", True),
}
METHODS = tuple(planning_method(name, text, checked=checked) for name, (text, checked) in MODELS.items())

EXPERIMENT = planning_sweep(
    "planning_skip",
    "Table I's Ours (n_max 500, K 8, d_max 3, trap test off, nu applied afterwards) planning in physics "
    "models that answer contact-free pushes without simulating them, executing in the default model; "
    "20 cubes, 2 and 4 classes",
    METHODS,
)
