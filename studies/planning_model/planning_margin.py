"""The planning-model sweep, continued: a cheap planning model that keeps a safety distance from the
workspace's edge (`world.PhysicsConfig.edge_margin`).

The sweep's best-agreeing cheap model, 14 substeps of 10 ms (studies/planning_model/planning_model.py; per push
top-1 agreement 0.95 with the execution model, benchmarks/results/model_agreement_cpu.txt), carries
objects about 5 % shorter than the execution model. Its trials that fail end in
``invalid_state``: the executed push carried a cube out of the workspace where the planning model
had it stop inside. Here the planning model also counts a push invalid that carries an object to
within 1 cm of an edge (about the model's p95 error of one push), so the search keeps that
distance; execution is unchanged (the default model, no margin). Same planner (Table I's Ours,
n_max 500, K 8, d_max 3, trap test off, nu applied afterwards), tasks, scenes, seeds and batch as
studies/planning_model/planning_model.py, so its cells pair with that sweep's trial for trial.

    pushsort eval planning_margin --engine mujoco --trials 32 --tasks "20 objs, 2 classes" \\
        --out studies/planning_model/eval_planning_margin
"""

from pushsort_jax.configs._common import planning_method, planning_sweep

MODELS = {
    "14 substeps of 10 ms, 1 cm edge margin": "timestep=0.01,push_steps=12,settle_steps=2,edge_margin=0.01",
}
METHODS = tuple(planning_method(name, text) for name, text in MODELS.items())

EXPERIMENT = planning_sweep(
    "planning_margin",
    "Table I's Ours (n_max 500, K 8, d_max 3, trap test off, nu applied afterwards) planning in a cheaper "
    "physics model with a 1 cm safety margin from the workspace's edge, executing in the default model; "
    "20 cubes, 2 and 4 classes",
    METHODS,
)
