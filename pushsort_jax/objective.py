"""The sorting objective of Song, Haustein et al. (IROS 2020): Sorted(x), Eq. (2), and
the heuristic reward g(x), Eqs. (3)-(7).

Both functions handle one state and are pure and jit-able; vmap them over a batch of
states. `num_classes` fixes array shapes and is a static Python int. Shapes are checked
in Python (they are static), so a wrong shape raises a ValueError naming the argument.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pushsort_jax.geometry import _check_shape, convex_hull_distance
from pushsort_jax.pytree import pytree_dataclass

# Floor on the centre distances of Eqs. (4)-(6), in metres. It only matters when two
# class means (or a class mean and an obstacle centroid) coincide to within a micron,
# where the paper's g is -inf or undefined; far below anything physics resolves.
MIN_CENTER_DISTANCE = 1e-6


def _check_num_classes(num_classes) -> None:
    if not isinstance(num_classes, (int, np.integer)) or num_classes < 2:
        raise ValueError(f"num_classes must be a Python int >= 2, got {num_classes!r}")


def _check_classes(classes, num_objects: int) -> None:
    _check_shape("classes", classes, (num_objects,))
    if not jnp.issubdtype(jnp.result_type(classes), jnp.integer):
        raise ValueError(f"classes must hold integers, got dtype {jnp.result_type(classes)}")


def _log_one_minus_gaussian(squared_distance: jax.Array, lam) -> jax.Array:
    """ln(1 - exp(-lam * d^2)) of Eqs. (4)-(5), without cancellation, d^2 floored."""
    squared_distance = jnp.maximum(squared_distance, MIN_CENTER_DISTANCE**2)
    return jnp.log(-jnp.expm1(-lam * squared_distance))


def _class_means(centroids: jax.Array, classes: jax.Array, num_classes: int):
    """``([N, C] one-hot membership, [C] counts, [C, 2] means mu_i)``; an empty class's mean is 0."""
    membership = (jnp.asarray(classes)[:, None] == jnp.arange(num_classes)).astype(centroids.dtype)
    counts = membership.sum(axis=0)
    return membership, counts, (membership.T @ centroids) / jnp.maximum(counts, 1.0)[:, None]


@pytree_dataclass
class RewardTerms:
    """The terms of g(x) (Eqs. 3-6) for one state, so that research variants can recombine them.

    Attributes:
      e_self: ``[C]`` E_i^self (Eq. 3); 0 for a class without objects.
      e_other: ``[C, C]`` E_ij^other (Eq. 4) at ``[i, j]`` for j < i; 0 elsewhere.
      e_obst: ``[C]`` E_i^obst (Eq. 5), summed over the obstacles.
      d_cent: ``[]`` d_cent (Eq. 6), floored at MIN_CENTER_DISTANCE.
    """

    e_self: jax.Array
    e_other: jax.Array
    e_obst: jax.Array
    d_cent: jax.Array

    def combine(self) -> jax.Array:
        """g(x) of Eq. (7): (sum_i E_i^self + sum_{j<i} E_ij^other + E_i^obst) / d_cent."""
        return (jnp.sum(self.e_self) + jnp.sum(self.e_other) + jnp.sum(self.e_obst)) / self.d_cent


def reward_terms(centroids: jax.Array, classes: jax.Array, obstacle_centroids: jax.Array, *, num_classes: int,
                 lam) -> RewardTerms:
    """The terms of Eqs. (3)-(6); ``heuristic_reward`` is ``reward_terms(...).combine()``.

    Same arguments and conventions as `heuristic_reward`.
    """
    _check_shape("centroids", centroids, (None, 2))
    _check_classes(classes, np.shape(centroids)[0])
    _check_shape("obstacle_centroids", obstacle_centroids, (None, 2))
    _check_num_classes(num_classes)
    if isinstance(lam, (int, float)) and not lam > 0:
        raise ValueError(f"lam must be > 0, got {lam!r}")
    centroids = jnp.asarray(centroids)
    dtype = jnp.result_type(centroids, jnp.float32)
    centroids = centroids.astype(dtype)
    obstacle_centroids = jnp.asarray(obstacle_centroids, dtype)

    membership, counts, means = _class_means(centroids, classes, num_classes)
    present = counts > 0
    safe_counts = jnp.maximum(counts, 1.0)

    # Eq. (3).
    own_mean = membership @ means  # [N, 2]
    spread = jnp.sum((centroids - own_mean) ** 2, axis=-1)  # [N]
    self_terms = -lam * (membership.T @ spread) / safe_counts  # [C]

    # Eq. (4), each unordered pair once (j < i).
    mean_sq_dist = jnp.sum((means[:, None, :] - means[None, :, :]) ** 2, axis=-1)  # [C, C]
    both_present = present[:, None] & present[None, :]
    lower = jnp.tril(jnp.ones((num_classes, num_classes), bool), k=-1) & both_present
    other_terms = jnp.where(lower, _log_one_minus_gaussian(mean_sq_dist, lam), 0.0)

    # Eq. (5).
    obstacle_sq_dist = jnp.sum(
        (means[:, None, :] - obstacle_centroids[None, :, :]) ** 2, axis=-1
    )  # [C, M]
    obstacle_terms = jnp.where(
        present[:, None], _log_one_minus_gaussian(obstacle_sq_dist, lam), 0.0
    )

    # Eq. (6).
    off_diagonal = ~jnp.eye(num_classes, dtype=bool) & both_present
    d_cent = jnp.sqrt(jnp.min(jnp.where(off_diagonal, mean_sq_dist, jnp.inf)))
    d_cent = jnp.maximum(d_cent, MIN_CENTER_DISTANCE)

    return RewardTerms(
        e_self=jnp.where(present, self_terms, 0.0),
        e_other=other_terms,
        e_obst=jnp.sum(obstacle_terms, axis=-1),
        d_cent=d_cent,
    )


def heuristic_reward(
    centroids: jax.Array,
    classes: jax.Array,
    obstacle_centroids: jax.Array,
    *,
    num_classes: int,
    lam,
) -> jax.Array:
    """Heuristic reward g(x) of Eq. (7), from the terms of Eqs. (3)-(6).

    With mu_i the mean centroid of class c_i and p_i(x) = exp(-lam |x - mu_i|^2):

      Eq. (3)  E_i^self  = 1/|c_i| sum_{m in c_i} ln p_i(x_m)
                         = -lam/|c_i| sum_{m in c_i} |x_m - mu_i|^2  (ln of exp, exactly)
      Eq. (4)  E_ij^other = ln(1 - p_i(mu_j))
      Eq. (5)  E_i^obst  = sum_{o in O} ln(1 - p_i(x_o))
      Eq. (6)  d_cent    = min_{i != j} |mu_i - mu_j|
      Eq. (7)  g         = sum_i (E_i^self + sum_{j < i} E_ij^other + E_i^obst) / d_cent

    g < 0 for every state with two or more classes, and rises towards 0 as classes get
    compact and their centres move apart from each other and from the obstacles.

    The only deviation from the paper: the centre distances in Eqs. (4)-(6) are floored
    at MIN_CENTER_DISTANCE (1 micron), so that coinciding class means (or a class mean
    on an obstacle centroid) give a large negative but finite g instead of -inf or a
    division by zero; ln(1 - p) is evaluated as log(-expm1(-lam d^2)). Classes with no
    objects have no mean and are left out of every sum and of the minimum in Eq. (6);
    with fewer than two non-empty classes d_cent is +inf and g is 0.

    Args:
      centroids: [N, 2] object centroids x_m.
      classes: [N] int class index of each object, in [0, num_classes).
      obstacle_centroids: [M, 2] obstacle centroids x_o; M may be 0.
      num_classes: static number of classes |C| >= 2.
      lam: [] the Gaussian's precision lambda (> 0), may be traced.

    Returns:
      [] g(x).
    """
    return reward_terms(centroids, classes, obstacle_centroids, num_classes=num_classes, lam=lam).combine()


def wall_terms(centroids: jax.Array, classes: jax.Array, workspace: tuple[float, float], *, num_classes: int,
               lam) -> jax.Array:
    """``[C]`` Eq. (5) with the workspace's four walls as obstacles: our variant, not the paper's.

      E_i^wall = sum_{w in walls} ln(1 - exp(-lam d_w(mu_i)^2)),

    with d_w(mu_i) the distance of the class mean to wall w (the wall's nearest point plays
    the obstacle centroid x_o of Eq. 5). It falls as a class centre nears a wall, so a
    search that adds it to E_i^obst keeps clusters off the walls, where the pusher cannot
    get behind an object (studies/walls/README.md: a cube pinned against a
    wall inside another class's cluster is a trap beyond the search horizon). Give it its
    own, larger ``lam`` than g's, so that it only acts within a few centimetres of a wall.
    Classes without objects give 0.

    Args:
      centroids: [N, 2] object centroids; classes: [N] int class index in [0, num_classes).
      workspace: static ``(width, height)``; the workspace is centred on the origin.
      num_classes: static number of classes |C| >= 2.
      lam: [] the walls' Gaussian precision (> 0), may be traced.
    """
    _check_shape("centroids", centroids, (None, 2))
    _check_classes(classes, np.shape(centroids)[0])
    _check_num_classes(num_classes)
    width, height = workspace
    if not (width > 0 and height > 0):
        raise ValueError(f"workspace: sizes must be positive, got {workspace!r}")
    if isinstance(lam, (int, float)) and not lam > 0:
        raise ValueError(f"lam: must be > 0, got {lam!r}")
    centroids = jnp.asarray(centroids)
    centroids = centroids.astype(jnp.result_type(centroids, jnp.float32))
    _, counts, means = _class_means(centroids, classes, num_classes)
    half = jnp.asarray([width / 2, height / 2], centroids.dtype)
    # Distances to the walls at -w/2, +w/2 (x) and -h/2, +h/2 (y); a mean outside is at 0.
    to_walls = jnp.maximum(jnp.concatenate([half - means, means + half], axis=-1), 0.0)  # [C, 4]
    terms = jnp.sum(_log_one_minus_gaussian(to_walls**2, lam), axis=-1)
    return jnp.where(counts > 0, terms, 0.0)


def is_sorted(
    footprints: jax.Array,
    classes: jax.Array,
    obstacle_footprints: jax.Array,
    *,
    num_classes: int,
    eps,
) -> jax.Array:
    """Sorted(x) of Eq. (2): every two class hulls, and every class hull and obstacle,
    are more than eps apart.

      Eq. (2)  Sorted(x) <=> min_{i != j} d_c(CH(i, x), CH(j, x)) > eps
                             and min_i d_c(CH(i, x), O) > eps,

    with d_c of Eq. (1) the exact distance between the convex hulls (see
    geometry.convex_hull_distance), CH(i, x) the hull of every footprint vertex of class
    c_i, and O the union of the obstacles, each a convex polygon of its own. A class
    with no objects has an empty hull, at distance +inf from everything.

    Args:
      footprints: [N, V, 2] footprint vertices of each object. An object with fewer
        than V vertices repeats one; a non-convex object may list the vertices of its
        convex parts, since only the class hull matters.
      classes: [N] int class index of each object, in [0, num_classes).
      obstacle_footprints: [M, 4, 2] obstacle corners (any vertex count works); M may be 0.
      num_classes: static number of classes |C| >= 2.
      eps: [] separation threshold epsilon in metres (0.05 in the paper), may be traced.

    Returns:
      [] bool, Sorted(x).
    """
    _check_shape("footprints", footprints, (None, None, 2))
    num_objects, num_vertices, _ = np.shape(footprints)
    _check_classes(classes, num_objects)
    _check_shape("obstacle_footprints", obstacle_footprints, (None, None, 2))
    _check_num_classes(num_classes)
    dtype = jnp.result_type(footprints, jnp.float32)
    points = jnp.asarray(footprints, dtype).reshape(num_objects * num_vertices, 2)
    point_classes = jnp.repeat(jnp.asarray(classes), num_vertices)
    class_masks = point_classes[None, :] == jnp.arange(num_classes)[:, None]  # [C, N*V]

    first, second = np.triu_indices(num_classes, k=1)
    pair_distances = jax.vmap(convex_hull_distance, in_axes=(None, 0, None, 0))(
        points, class_masks[first], points, class_masks[second]
    )
    sorted_ = jnp.all(pair_distances > eps)

    num_obstacles, obstacle_vertices, _ = np.shape(obstacle_footprints)
    # vmap over an empty axis is avoided; with no obstacles the second clause of Eq. (2)
    # holds trivially.
    if num_obstacles > 0:
        obstacle_footprints = jnp.asarray(obstacle_footprints, dtype)
        obstacle_mask = jnp.ones((obstacle_vertices,), bool)
        to_obstacles = jax.vmap(convex_hull_distance, in_axes=(None, None, 0, None))
        obstacle_distances = jax.vmap(to_obstacles, in_axes=(None, 0, None, None))(
            points, class_masks, obstacle_footprints, obstacle_mask
        )  # [C, M]
        sorted_ = sorted_ & jnp.all(obstacle_distances > eps)
    return sorted_
