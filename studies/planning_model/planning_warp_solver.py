"""The planning-model sweep on a GPU: Algorithm 1 as written (configs/algorithm1.py's Ours: 8 trees of
n_max 500, K 8, d_max 3, the trap test on) searching in MuJoCo Warp with 4 Newton and 4 line-search
iterations a substep instead of 20 and 20, every executed push MuJoCo C's with the defaults
(``--engine warp+mujoco``).

On Warp's CPU backend those 4 + 4 iterations left Warp's answers about as far from MuJoCo C's as its
defaults do (p99 15.2 mm against 11.3 over 4,096 dense pushes), where MuJoCo C itself diverges at 8
(benchmarks/README.md, "Fewer solver iterations for Warp's search"). Whether it is faster is a GPU's
question (`benchmarks/planning_speed.py --engine warp --trees 8 --models exact
"solver_iterations=4,ls_iterations=4"`); whether it plans as well is this config's, on the 20-cube tasks of
configs/table1_gpu.py, paired seed by seed with results/eval_table1_gpu/ (seeds from 100):

    pip install -e ".[cuda]"
    pushsort eval planning_warp_solver --engine warp+mujoco --seed-offset 100 --trials 100 --mix-tasks \\
        --batch-size 300 --time-budget 3600 --out studies/planning_model/eval_planning_warp_solver
    python studies/_tools/paired.py --base "results/eval_table1_gpu|20 objs, 2 classes|Ours" \\
        --cell "studies/planning_model/eval_planning_warp_solver|20 objs, 2 classes|Ours, Warp solver 4 + 4"
"""

import dataclasses

from pushsort_jax.configs._common import cube_tasks
from pushsort_jax.configs.algorithm1 import EXPERIMENT as ALGORITHM1
from pushsort_jax.experiment import Experiment, Method
from pushsort_jax.world import PhysicsConfig

(_OURS,) = (m for m in ALGORITHM1.methods if m.name == "Ours")

EXPERIMENT = Experiment(
    name="planning_warp_solver",
    description="Algorithm 1 as written (8 trees of n_max 500, K 8, d_max 3, trap test on) searching in MuJoCo "
                "Warp with 4 Newton and 4 line-search iterations a substep (defaults 20 and 20), executing in "
                "MuJoCo C with the defaults (--engine warp+mujoco); 20 cubes, 2-4 classes; seeds from 100",
    tasks=cube_tasks((20,), (2, 3, 4)),
    methods=(Method("Ours, Warp solver 4 + 4", dataclasses.replace(
        _OURS.planner, planning_physics=PhysicsConfig(solver_iterations=4, ls_iterations=4))),),
    batch_size=300,
)
