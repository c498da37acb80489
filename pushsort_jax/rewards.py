"""The objective on a world state: g(x) of Eq. (7) (`reward`, and `WallReward`, our variant with
the walls counted in E_obst), Sorted(x) of Eq. (2) (`sorted_state`), with lambda's default.
`objective` computes them from positions, classes and footprints; this module reads those off a
`world.WorldState` and its trial's `world.SceneArrays`.
"""

from __future__ import annotations

import dataclasses

import jax

from pushsort_jax import objective
from pushsort_jax import world as world_lib
from pushsort_jax.world import SceneArrays, World, WorldState

DEFAULT_LAMBDA = 100.0
"""lambda of p_i(x) = exp(-lambda ||x - mu_i||^2) (Sec. V-A), positions in metres.

The paper gives no value. 100 m^-2 puts p_i at 1/e 10 cm from a class mean: about the radius
of a sorted cluster of 10-20 cubes, so E_self separates compact from spread classes while
E_other still sees classes 10-30 cm apart. See benchmarks/ for the measured effect.
"""


def reward(world: World, arrays: SceneArrays, state: WorldState, *, num_classes: int, lam: float) -> jax.Array:
    """g(x) of Eq. (7) for a world state."""
    return objective.heuristic_reward(
        state.object_poses[:, :2], arrays.classes, arrays.obstacle_poses[:, :2], num_classes=num_classes, lam=lam
    )


@dataclasses.dataclass(frozen=True)
class WallReward:
    """g(x) of Eq. (7) with the walls counted in E_obst (`objective.wall_terms`): a research
    variant for `PlannerConfig.reward_fn`, not the paper's reward.

    g_wall(x) = sum_i (E_i^self + sum_{j<i} E_ij^other + E_i^obst + E_i^wall) / d_cent.

    Attributes:
      lam_wall: the walls' lambda in m^-2. The default, 400, puts p at 1/e 5 cm from a wall:
        a class mean costs -1.51 per wall at 2.5 cm, -0.46 at 5 cm and -0.02 at 10 cm (before
        the division by d_cent), so clusters stay about where g puts them, only off the walls.
    """

    lam_wall: float = 400.0

    def __post_init__(self):
        if not self.lam_wall > 0:
            raise ValueError(f"lam_wall: must be positive, got {self.lam_wall!r}")

    def __call__(self, world: World, arrays: SceneArrays, state: WorldState, *, num_classes: int,
                 lam: float) -> jax.Array:
        centroids = state.object_poses[:, :2]
        terms = objective.reward_terms(centroids, arrays.classes, arrays.obstacle_poses[:, :2],
                                       num_classes=num_classes, lam=lam)
        walls = objective.wall_terms(centroids, arrays.classes, world.layout.workspace, num_classes=num_classes,
                                     lam=self.lam_wall)
        return dataclasses.replace(terms, e_obst=terms.e_obst + walls).combine()


def sorted_state(world: World, arrays: SceneArrays, state: WorldState, *, num_classes: int, eps: float) -> jax.Array:
    """Sorted(x) of Eq. (2) for a world state."""
    return objective.is_sorted(
        world_lib.object_footprints(world, state), arrays.classes, world_lib.obstacle_footprints(arrays),
        num_classes=num_classes, eps=eps,
    )
