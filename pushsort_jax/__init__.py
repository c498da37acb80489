"""pushsort_jax: MCTS for planar non-prehensile push sorting (Song, Haustein et al., IROS 2020).

The public API; implementation modules sit behind it:

* `scene`     - scene specs and random scene distributions (Sec. II, VI-A)
* `world`     - MJCF, the actions and their validity (Sec. V-A)
* `geometry`, `objective` - convex-hull distances, g(x) and Sorted(x) (Eq. 1-7)
* `tree`, `mcts` - the search tree and batched-leaf MCTS (Sec. IV, V-C, Eq. 8-10), root-parallel
  trees (`RootParallelMCTS`, Sec. VI-E's threads); `Planner`, the protocol that MCTS and the
  baselines satisfy
* `episode`   - the closed loop of Algorithm 1 (Sec. V-B), one trial, vmappable
* `baselines` - the other planners of Table I (Sec. VI-B)
* `experiment`, `evaluate` - the experiments of Sec. VI: configs, batched sharded runs, summaries
* `engines`   - the physics engines of the push transition Gamma (MuJoCo C, MJX, Warp) and
  their shared push schedule (Sec. V-A); `push` is the MJX engine's
* `show`      - top-down pictures
* `errors`    - `InputError`, what `pushsort solve` and `pushsort eval` refuse before they run
"""

from pushsort_jax.baselines import GreedyOneStep, GreedyPolicy, GreedyRollout, IteratedLocalSearch
from pushsort_jax.engines.mjx import push
from pushsort_jax.episode import PlannerConfig, Problem, run_episode, solve
from pushsort_jax.evaluate import batch_stats, run_batch
from pushsort_jax.experiment import Experiment, Method, PaperResult, Task, load_experiment
from pushsort_jax.mcts import MCTSConfig, Planner, RootParallelMCTS
from pushsort_jax.objective import heuristic_reward, is_sorted
from pushsort_jax.scene import (
    ObjectSpec,
    ObstacleSpec,
    PusherSpec,
    SceneDistribution,
    SceneSpec,
    sample_scene,
)
from pushsort_jax.world import (
    NUM_ACTIONS,
    PhysicsConfig,
    PushInfo,
    SceneArrays,
    World,
    WorldState,
    action_mask,
    initial_state,
    make_world,
    scene_arrays,
)

__version__ = "0.1.0"

__all__ = [
    "Experiment",
    "GreedyOneStep",
    "GreedyPolicy",
    "GreedyRollout",
    "IteratedLocalSearch",
    "MCTSConfig",
    "Method",
    "PaperResult",
    "Planner",
    "PlannerConfig",
    "Problem",
    "RootParallelMCTS",
    "Task",
    "batch_stats",
    "load_experiment",
    "run_batch",
    "run_episode",
    "solve",
    "NUM_ACTIONS",
    "ObjectSpec",
    "ObstacleSpec",
    "PhysicsConfig",
    "PushInfo",
    "PusherSpec",
    "SceneArrays",
    "SceneDistribution",
    "SceneSpec",
    "World",
    "WorldState",
    "action_mask",
    "heuristic_reward",
    "initial_state",
    "is_sorted",
    "make_world",
    "push",
    "sample_scene",
    "scene_arrays",
]
