"""Selection and backup values of the search: the tree policy of Eq. (10), its exploitation terms
("Ours": V_upper of Eq. (8); "Ours-avg": the mean return), the greedy root action a*, and the
relative improvement of IsTrapped (Sec. V-B).

Backup keeps, per node, N, V_upper = max(V_upper, g_max) (Eq. 8) and V_lower = min(V_lower,
g_max) (Eq. 9) (`tree.Tree`, `wave`); selection reads them here::

    Q(x, a_i) = (V_upper(x_i) - V_lower(x)) / (V_upper(x) - V_lower(x))
                + C * sqrt(2 ln N(s) / N(s_i)),           C = 1 / sqrt(2)

* Tie-breaking: deterministic, lowest action index, both in selection
  (``argmax``) and, after higher visit count, in the greedy root action.
* Zero-width bounds: if V_upper(x) == V_lower(x) (every return seen below x
  was identical, or x has no return yet) the normalised exploitation term is
  defined as 1 for every child: each child attained the parent's upper bound.
  This keeps Q(A) in [0, 1], NaN-free, and lets the exploration term decide.
* Greedy root action a*: the existing root child with the highest
  exploitation term (for ``max`` the highest V_upper, for ``avg`` the highest
  mean return), ties broken by more visits, then lowest index.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from pushsort_jax import tree as tree_lib
from pushsort_jax.tree import Tree

# ---------------------------------------------------------------------------
# Tree policy, Eq. (10)
# ---------------------------------------------------------------------------

#: ``(tree, node i32[], child_index i32[A]) -> f32[A]``: the exploitation term
#: of Eq. (10) for each child of ``node``.  ``child_index`` holds the root (0)
#: where no child exists; those entries are ignored by the caller.
ExploitationFn = Callable[[Tree, jax.Array, jax.Array], jax.Array]


def normalize_by_node_bounds(values: jax.Array, tree: Tree, node: jax.Array) -> jax.Array:
    """``(values - V_lower(x)) / (V_upper(x) - V_lower(x))`` for node x.

    Where the width is not positive (all returns below x equal, or none yet)
    the result is 1: see "Zero-width bounds" in the module docstring.
    """
    return normalize(values, tree.value_lower[node], tree.value_upper[node])


def normalize(values: jax.Array, low: jax.Array, high: jax.Array) -> jax.Array:
    """``(values - low) / (high - low)``, 1 where the width is not positive."""
    width = high - low
    ok = width > 0
    return jnp.where(ok, (values - low) / jnp.where(ok, width, 1.0), 1.0)


def max_exploitation(tree: Tree, node: jax.Array, child_index: jax.Array) -> jax.Array:
    """Eq. (10) exploitation term: normalised V_upper of the children ("Ours")."""
    return normalize_by_node_bounds(tree.value_upper[child_index], tree, node)


def mean_exploitation(tree: Tree, node: jax.Array, child_index: jax.Array) -> jax.Array:
    """"Ours-avg": normalised mean return of the children instead of V_upper."""
    visits = jnp.maximum(tree.visit_count[child_index], 1).astype(jnp.float32)
    return normalize_by_node_bounds(tree.return_sum[child_index] / visits, tree, node)


#: Named exploitation terms for ``MCTSConfig.variant``.  New tree policies can
#: be registered here or passed directly as a callable ``variant``.
EXPLOITATION_TERMS: dict[str, ExploitationFn] = {
    "max": max_exploitation,
    "avg": mean_exploitation,
}


def tree_policy_scores(
    tree: Tree,
    node: jax.Array,
    exploration: float,
    exploitation_fn: ExploitationFn = max_exploitation,
    virtual_visits: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Eq. (10) for every action of ``node``.

    Returns ``(scores f32[A], exists bool[A])``; scores of missing children are
    meaningless and must be masked with ``exists``.  ``virtual_visits``
    (``i32[C]``) are added to N in the exploration term only.
    """
    exists, kids = tree_lib.existing_children(tree, node)
    visits = tree.visit_count
    if virtual_visits is not None:
        visits = visits + virtual_visits
    parent_visits = jnp.maximum(visits[node], 1).astype(jnp.float32)
    child_visits = jnp.maximum(visits[kids], 1).astype(jnp.float32)
    explore = jnp.float32(exploration) * jnp.sqrt(
        jnp.float32(2.0) * jnp.log(parent_visits) / child_visits
    )
    return exploitation_fn(tree, node, kids) + explore, exists


def select_child(
    tree: Tree,
    node: jax.Array,
    exploration: float,
    exploitation_fn: ExploitationFn = max_exploitation,
    virtual_visits: jax.Array | None = None,
) -> jax.Array:
    """pi_tree: the open child of ``node`` maximising Eq. (10).

    Ties go to the lowest action index.  Children whose subtree is closed are
    skipped.  The result is meaningless if ``node`` has no open child.
    """
    scores, exists = tree_policy_scores(tree, node, exploration, exploitation_fn, virtual_visits)
    kids = tree.children[node]
    selectable = exists & tree.open_subtree[jnp.where(exists, kids, 0)]
    action = jnp.argmax(jnp.where(selectable, scores, -jnp.inf))
    return kids[action]


def root_exploitation(tree: Tree, exploitation_fn: ExploitationFn) -> tuple[jax.Array, jax.Array]:
    """Q(A) at the root: Eq. (10) without exploration, 0 where no child."""
    exists, kids = tree_lib.existing_children(tree, tree_lib.ROOT)
    q = exploitation_fn(tree, jnp.asarray(tree_lib.ROOT), kids)
    return jnp.where(exists, q, 0.0), exists


def greedy_action(tree: Tree, exploitation_fn: ExploitationFn) -> jax.Array:
    """a*: highest root exploitation term, then most visits, then lowest index.

    Returns -1 if the root has no child.
    """
    q, exists = root_exploitation(tree, exploitation_fn)
    _, kids = tree_lib.existing_children(tree, tree_lib.ROOT)
    return greedy_index(q, exists, tree.visit_count[kids])


def greedy_index(q: jax.Array, exists: jax.Array, visits: jax.Array) -> jax.Array:
    """The existing action of highest ``q``, then most ``visits``, then lowest index; -1 if none."""
    best = jnp.max(jnp.where(exists, q, -jnp.inf))
    action = jnp.argmax(jnp.where(exists & (q == best), visits, -1))
    return jnp.where(jnp.any(exists), action, -1).astype(jnp.int32)


def relative_improvement(best_reward: jax.Array, root_reward: jax.Array) -> jax.Array:
    """(g_hat - g(x0)) / |g(x0)| (Sec. V-B, VI-C).

    For g(x0) == 0 (never the case for Eq. (7), which is negative) any gain
    counts as infinite improvement and no gain as 0.
    """
    gain = best_reward - root_reward
    scale = jnp.abs(root_reward)
    return jnp.where(
        scale > 0,
        gain / jnp.where(scale > 0, scale, 1.0),
        jnp.where(gain > 0, jnp.inf, 0.0),
    )


# ---------------------------------------------------------------------------
# Search
# ---------------------------------------------------------------------------
