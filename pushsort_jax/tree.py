"""Fixed-capacity MCTS search tree stored as a pytree of arrays.

The tree of Algorithm 1 (Song, Haustein et al., IROS 2020, Sec. V-C) grows by
at most one node per iteration, so a search of ``n_max`` iterations never needs
more than ``n_max + 1`` nodes (the root plus one per iteration).  All per-node
data therefore lives in arrays with a static leading node axis of that
capacity, which keeps the search jit-able and vmap-able over independent
trials.  Node 0 is always the root; nodes are allocated in creation order, so a
child's index is always larger than its parent's.

Per node we keep what Sec. V-C asks for -- the compact state, the visit count
N(s) and the bounds V_upper(x), V_lower(x) of Eq. (8)-(9) -- plus the
bookkeeping the search needs (child index per action, action validity, parent,
action from the parent, own reward g(x), sum of backed-up returns for the
``avg`` tree policy, depth, and whether the subtree still has anything to
expand).

Only generic, algorithm-agnostic tree operations live here (creation, node
queries, writing new nodes, the Eq. (8)-(9) backup); the search itself is in
:mod:`pushsort_jax.mcts`.
"""

from __future__ import annotations

import math
import os
from typing import Any

import jax
import jax.numpy as jnp

from pushsort_jax.pytree import pytree_dataclass

#: ``children`` entry of an action that has not been expanded (yet).
UNEXPANDED = -1
#: ``children`` entry of an action claimed by an earlier slot of the current
#: wave of batched leaves.  Only ever present *inside* a wave; a tree returned
#: by the search never contains it.
PENDING = -2
#: ``parent`` / ``action`` of the root and of unused node slots.
NO_NODE = -1

State = Any


@pytree_dataclass
class Tree:
    """Search tree with a static capacity of ``C`` nodes and ``A`` actions.

    Rows ``>= num_nodes`` are unused; their contents are placeholders (the
    root's state, neutral statistics) so that gathering them is always safe.

    Attributes:
      states: the node states, i.e. the user's state pytree with a leading
        node axis ``[C, ...]``.  Unused rows hold copies of the root state,
        so every row is a *valid* state for the model.
      reward: ``f32[C]`` the node's own reward g(x).
      contact: ``bool[C]`` whether the transition into the node touched an
        object (``False`` for the root).
      parent: ``i32[C]`` parent node index, ``NO_NODE`` for the root.
      action: ``i32[C]`` action taken in the parent to reach the node,
        ``NO_NODE`` for the root.
      depth: ``i32[C]`` number of actions from the root.
      created_in_wave: ``i32[C]`` index of the wave of batched leaves in which
        the node was created (``-1`` for the root and unused rows).
      visit_count: ``i32[C]`` N(s), the number of returns backed up through
        the node.
      value_upper: ``f32[C]`` V_upper(x) of Eq. (8); ``-inf`` before the
        first backup.
      value_lower: ``f32[C]`` V_lower(x) of Eq. (9); ``+inf`` before the
        first backup.
      return_sum: ``f32[C]`` sum of the backed-up returns g_max (for the
        ``avg`` tree policy, "Ours-avg" in Table I).
      children: ``i32[C, A]`` child index per action, ``UNEXPANDED`` (-1) if
        none.
      action_valid: ``bool[C, A]`` validity of each action: the model's
        a-priori ``action_mask`` at node creation, AND-ed with ``False`` once an
        expansion found the transition invalid.  Untried actions count as
        valid.
      open_subtree: ``bool[C]`` whether the node or one of its descendants
        still has an untried valid action.  Selection never descends into a
        closed subtree (a dead end: it can produce no new node).
      num_nodes: ``i32[]`` number of used rows.
    """

    states: State
    reward: jax.Array
    contact: jax.Array
    parent: jax.Array
    action: jax.Array
    depth: jax.Array
    created_in_wave: jax.Array
    visit_count: jax.Array
    value_upper: jax.Array
    value_lower: jax.Array
    return_sum: jax.Array
    children: jax.Array
    action_valid: jax.Array
    open_subtree: jax.Array
    num_nodes: jax.Array

    @property
    def capacity(self) -> int:
        return self.reward.shape[-1]

    @property
    def num_actions(self) -> int:
        return self.children.shape[-1]


ROOT = 0


def init_tree(
    root_state: State,
    root_reward: jax.Array,
    root_action_mask: jax.Array,
    capacity: int,
) -> Tree:
    """Creates a tree holding only the root.

    The root starts unvisited (N = 0, V_upper = -inf, V_lower = +inf): every
    backup passes through it, so after the search N(root) is the number of
    iterations that created a node.
    """
    root_action_mask = jnp.asarray(root_action_mask, bool)
    num_actions = root_action_mask.shape[-1]
    states = jax.tree.map(
        lambda x: jnp.broadcast_to(jnp.asarray(x)[None], (capacity,) + jnp.shape(x)),
        root_state,
    )
    return Tree(
        states=states,
        reward=jnp.zeros((capacity,), jnp.float32).at[ROOT].set(root_reward),
        contact=jnp.zeros((capacity,), bool),
        parent=jnp.full((capacity,), NO_NODE, jnp.int32),
        action=jnp.full((capacity,), NO_NODE, jnp.int32),
        depth=jnp.zeros((capacity,), jnp.int32),
        created_in_wave=jnp.full((capacity,), -1, jnp.int32),
        visit_count=jnp.zeros((capacity,), jnp.int32),
        value_upper=jnp.full((capacity,), -jnp.inf, jnp.float32),
        value_lower=jnp.full((capacity,), jnp.inf, jnp.float32),
        return_sum=jnp.zeros((capacity,), jnp.float32),
        children=jnp.full((capacity, num_actions), UNEXPANDED, jnp.int32),
        action_valid=jnp.zeros((capacity, num_actions), bool).at[ROOT].set(
            root_action_mask
        ),
        open_subtree=jnp.zeros((capacity,), bool).at[ROOT].set(
            jnp.any(root_action_mask)
        ),
        num_nodes=jnp.asarray(1, jnp.int32),
    )


def tree_bytes(root_state: State, num_actions: int, capacity: int) -> int:
    """Bytes of the `Tree` that `init_tree` builds for this state and capacity, from its
    array shapes (`jax.eval_shape`: nothing is allocated). ``root_state`` may hold
    `jax.ShapeDtypeStruct`s. Every array but ``num_nodes`` has a leading node axis, so the
    bytes are affine in the capacity: measured at capacities 1 and 2 (a huge capacity would
    not fit jax's int32 indices)."""

    def measure(c):
        shape = jax.eval_shape(
            lambda state, reward, mask: init_tree(state, reward, mask, c),
            root_state,
            jax.ShapeDtypeStruct((), jnp.float32),
            jax.ShapeDtypeStruct((num_actions,), jnp.bool_),
        )
        return sum(math.prod(x.shape) * x.dtype.itemsize for x in jax.tree.leaves(shape))

    one, two = measure(1), measure(2)
    per_node = two - one
    return one + per_node * (capacity - 1)


def untried_actions(tree: Tree, node: jax.Array) -> jax.Array:
    """``bool[A]``: valid actions of ``node`` neither expanded nor claimed."""
    return tree.action_valid[node] & (tree.children[node] == UNEXPANDED)


def is_fully_expanded(tree: Tree, node: jax.Array) -> jax.Array:
    """Algorithm 1's "Node is fully expanded": no untried valid action left.

    Inside a wave, actions claimed by earlier slots count as tried: by the end
    of the wave each of them is either a child or known to be invalid.
    """
    return ~jnp.any(untried_actions(tree, node))


def existing_children(tree: Tree, node: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Returns ``(exists bool[A], safe_index i32[A])`` of ``node``'s children.

    ``safe_index`` replaces missing children by the root so that it can be
    used for gathering; callers must mask with ``exists``.
    """
    kids = tree.children[node]
    exists = kids >= 0
    return exists, jnp.where(exists, kids, ROOT)


def node_is_open(tree: Tree, node: jax.Array) -> jax.Array:
    """Recomputes ``open_subtree[node]`` from the node and its children."""
    exists, kids = existing_children(tree, node)
    return jnp.any(untried_actions(tree, node)) | jnp.any(
        exists & tree.open_subtree[kids]
    )


def gather_states(tree: Tree, nodes: jax.Array) -> State:
    """States of ``nodes`` (any index shape)."""
    return jax.tree.map(lambda x: x[nodes], tree.states)


def write_nodes(
    tree: Tree,
    index: jax.Array,
    states: State,
    reward: jax.Array,
    contact: jax.Array,
    parent: jax.Array,
    action: jax.Array,
    action_mask: jax.Array,
    wave: jax.Array,
) -> Tree:
    """Writes a batch of ``B`` new (not yet linked, unvisited) nodes.

    Entries whose ``index`` is out of range (e.g. ``capacity``) are dropped,
    which is how callers skip batch lanes that create no node.  Linking into
    the parent's ``children`` and the first backup are separate steps.
    """
    drop = dict(mode="drop")
    action_mask = jnp.asarray(action_mask, bool)
    return tree.replace(
        states=jax.tree.map(
            lambda buf, x: buf.at[index].set(x, **drop), tree.states, states
        ),
        reward=tree.reward.at[index].set(reward, **drop),
        contact=tree.contact.at[index].set(contact, **drop),
        parent=tree.parent.at[index].set(parent, **drop),
        action=tree.action.at[index].set(action, **drop),
        depth=tree.depth.at[index].set(tree.depth[parent] + 1, **drop),
        created_in_wave=tree.created_in_wave.at[index].set(wave, **drop),
        visit_count=tree.visit_count.at[index].set(0, **drop),
        value_upper=tree.value_upper.at[index].set(-jnp.inf, **drop),
        value_lower=tree.value_lower.at[index].set(jnp.inf, **drop),
        return_sum=tree.return_sum.at[index].set(0.0, **drop),
        children=tree.children.at[index].set(UNEXPANDED, **drop),
        action_valid=tree.action_valid.at[index].set(action_mask, **drop),
        open_subtree=tree.open_subtree.at[index].set(
            jnp.any(action_mask, axis=-1), **drop
        ),
    )


def path_mask(tree: Tree, node: jax.Array) -> jax.Array:
    """``bool[C]``: ``node`` and all its ancestors.

    The loop carries only the mask (not the tree), so that under ``vmap`` the
    per-step cost stays O(C).
    """

    def not_past_root(carry):
        n, _ = carry
        return n >= 0

    def climb(carry):
        n, mask = carry
        return tree.parent[n], mask.at[n].set(True)

    start = jnp.asarray(node, jnp.int32)
    _, mask = jax.lax.while_loop(
        not_past_root, climb, (start, jnp.zeros((tree.capacity,), bool))
    )
    return mask


def backup(tree: Tree, paths: jax.Array, g_max: jax.Array, reopen: jax.Array) -> Tree:
    """Backs a batch of returns up along their paths (Eq. (8)-(9)).

    ``paths[b]`` (``bool[B, C]``) marks the nodes from lane b's leaf up to the
    root; an all-False row is a disabled lane.  On every node s of a path:
    N(s) += 1, V_upper = max(V_upper, g_max) (Eq. 8), V_lower = min(V_lower,
    g_max) (Eq. 9), and g_max is added to ``return_sum`` (``avg`` variant).
    The updates commute (up to the rounding order of ``return_sum``), so doing
    all B at once equals backing them up one after the other.  ``reopen[b]``
    (the new leaf's ``open_subtree``) is OR-ed into its ancestors: a new leaf
    with valid actions re-opens a path that claims inside a wave may have
    closed.
    """
    paths = jnp.asarray(paths, bool)
    g = jnp.asarray(g_max, jnp.float32)[:, None]
    return tree.replace(
        visit_count=tree.visit_count + jnp.sum(paths, axis=0, dtype=jnp.int32),
        value_upper=jnp.maximum(
            tree.value_upper, jnp.max(jnp.where(paths, g, -jnp.inf), axis=0)
        ),
        value_lower=jnp.minimum(
            tree.value_lower, jnp.min(jnp.where(paths, g, jnp.inf), axis=0)
        ),
        return_sum=tree.return_sum + jnp.sum(jnp.where(paths, g, 0.0), axis=0),
        open_subtree=tree.open_subtree | jnp.any(paths & reopen[:, None], axis=0),
    )


def backup_leaf(tree: Tree, leaf: jax.Array, g_max: jax.Array) -> Tree:
    """Backs one return up from ``leaf`` to the root (Eq. (8)-(9))."""
    return backup(
        tree,
        path_mask(tree, leaf)[None],
        jnp.asarray(g_max, jnp.float32)[None],
        tree.open_subtree[leaf][None],
    )


def close_upwards(tree: Tree, node: jax.Array, enabled: jax.Array) -> Tree:
    """Re-establishes ``open_subtree`` on the path above ``node`` after a claim.

    Recomputes the flag at ``node``; if the subtree became closed, the parent
    may have become closed too, and so on.  Stops at the first node that stays
    open (its ancestors are unaffected).  Only the flags are loop-carried.
    """

    def keep_going(carry):
        _, _, go = carry
        return go

    def recompute(carry):
        n, is_open, _ = carry
        still_open = node_is_open(tree.replace(open_subtree=is_open), n)
        is_open = is_open.at[n].set(still_open)
        up = tree.parent[n]
        return up, is_open, (~still_open) & (up >= 0)

    _, is_open, _ = jax.lax.while_loop(
        keep_going,
        recompute,
        (jnp.asarray(node, jnp.int32), tree.open_subtree, jnp.asarray(enabled)),
    )
    return tree.replace(open_subtree=is_open)


def reroot(tree: Tree, node: jax.Array, max_nodes: int) -> Tree:
    """The subtree of ``node`` as a tree of its own, rooted at index 0 (tree reuse, Sec. VII).

    Nodes keep their creation order, so parents still precede children. At most the first
    ``max_nodes`` nodes of the subtree are kept (the search then has room for its own
    iterations); a dropped node's action becomes untried again in its parent, and the
    ancestors keep the statistics its backups left (they were real simulations). Every
    row outside the result is reset to the new root's state and neutral values, as in
    `init_tree`. ``node`` must be an existing node.
    """
    capacity = tree.capacity
    node = jnp.asarray(node, jnp.int32)
    index = jnp.arange(capacity)
    used = index < tree.num_nodes

    # Children have larger indices than parents: one pass in index order finds the subtree.
    def mark(i, inside):
        here = (i == node) | ((i > node) & inside[jnp.maximum(tree.parent[i], 0)] & (tree.parent[i] >= 0))
        return inside.at[i].set(here & used[i])

    inside = jax.lax.fori_loop(0, capacity, mark, jnp.zeros(capacity, bool))
    rank = jnp.cumsum(inside) - 1
    keep = inside & (rank < max_nodes)
    num = jnp.sum(keep, dtype=jnp.int32)
    new_index = jnp.where(keep, rank, NO_NODE).astype(jnp.int32)
    # order[k] = old index of new row k (rows >= num take the old node: the new root's state).
    order = jnp.argsort(jnp.where(keep, rank, capacity + index))
    order = jnp.where(index < num, order, node)
    valid_row = index < num

    def take(x, fill):
        x = x[order]
        shape = (capacity,) + (1,) * (x.ndim - 1)
        return jnp.where(valid_row.reshape(shape), x, fill)

    old_children = tree.children[order]
    mapped = jnp.where(old_children >= 0, new_index[jnp.maximum(old_children, 0)], old_children)
    children = jnp.where(valid_row[:, None], jnp.where(mapped == NO_NODE, UNEXPANDED, mapped), UNEXPANDED)
    parent = jnp.where(valid_row & (index > 0), new_index[jnp.maximum(tree.parent[order], 0)], NO_NODE)
    root_mask = tree.action_valid[node]
    action_valid = jnp.where(valid_row[:, None], tree.action_valid[order], False).at[ROOT].set(root_mask)
    out = Tree(
        states=jax.tree.map(lambda x: x[order], tree.states),
        reward=take(tree.reward, 0.0),
        contact=take(tree.contact, False).at[ROOT].set(False),
        parent=parent.astype(jnp.int32),
        action=jnp.where(valid_row & (index > 0), tree.action[order], NO_NODE).astype(jnp.int32),
        depth=jnp.where(valid_row, tree.depth[order] - tree.depth[node], 0).astype(jnp.int32),
        created_in_wave=jnp.where(valid_row, tree.created_in_wave[order], -1).at[ROOT].set(-1),
        visit_count=take(tree.visit_count, 0),
        value_upper=take(tree.value_upper, -jnp.inf),
        value_lower=take(tree.value_lower, jnp.inf),
        return_sum=take(tree.return_sum, 0.0),
        children=children.astype(jnp.int32),
        action_valid=action_valid,
        open_subtree=jnp.zeros(capacity, bool),
        num_nodes=num,
    )

    # open_subtree bottom-up (children after parents, so a reverse pass suffices).
    def reopen(k, is_open):
        i = capacity - 1 - k
        return is_open.at[i].set(valid_row[i] & node_is_open(out.replace(open_subtree=is_open), i))

    return out.replace(open_subtree=jax.lax.fori_loop(0, capacity, reopen, jnp.zeros(capacity, bool)))


# Memory: what a search's trees may take (`mcts.MCTSConfig.check_memory`).

def device_or_first(device=None):
    return jax.devices()[0] if device is None else device


def gib(num_bytes: float) -> str:
    return f"{num_bytes / 2**30:.1f} GiB"


def free_memory_bytes(device=None) -> int | None:
    """Free memory of ``device`` (default: the first): ``bytes_limit - bytes_in_use`` of its
    ``memory_stats()`` where the backend reports them (GPU, TPU), else the host's available
    physical memory (CPU); None if neither is known."""

    stats = None
    try:
        stats = device_or_first(device).memory_stats()
    except Exception:  # backends without memory statistics
        stats = None
    if stats and "bytes_limit" in stats:
        return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
    try:  # MemAvailable counts the page cache the kernel would give back; free pages do not
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None
