"""The batched wave of the search: K leaves selected, expanded with one vmapped model step,
rolled out (truncated, at most d_max steps) as one vmapped batch per step, and backed up together
(Algorithm 1's MCTS loop body, K = ``MCTSConfig.num_leaves`` iterations at a time), with the
search's model of the world (`SearchModel`) that a wave steps.

Each wave selects up to K = ``num_leaves`` leaves, expands them with ONE
``jax.vmap(model.step)``, runs the K truncated rollouts as one vmapped batch
per rollout step, and backs the K returns up.  One iteration is one selected
leaf, so ``n_max`` iterations cost ``n_max`` leaves whatever K is.  Inside a
wave, selection is sequential over the K slots (a ``lax.scan``; no physics):

* Claimed (node, action) pairs: a slot claims the (node, action) it will
  expand (``children[node, action] = PENDING``).  Later slots of the wave see
  it as tried, so the K expansions of a wave are distinct, and a node whose
  remaining actions are all claimed counts as fully expanded: later slots may
  descend into its *existing* children (never into pending ones).  By the end
  of the wave every claimed action is indeed tried, so Algorithm 1's rule
  "fully expand a node before expanding any of its children" holds at wave
  granularity (and child indices stay ordered: every child of a node has a
  smaller index than any of its grandchildren).
* Virtual loss rule: after a slot has selected its path root -> expansion
  node, every node on that path (expansion node included) gets one pending
  virtual visit.  Later slots of the same wave use N(s) + virtual(s) in place
  of N(s) in the exploration term of Eq. (10), both for the parent and the
  child; the exploitation term is left untouched (it uses only real returns).
  Virtual visits are discarded at the end of the wave, when the real backups
  replace them.  With K = 1 no virtual visit is ever seen by a selection, so
  the search is exactly sequential MCTS.
* Masked slots: a slot is inactive if the iteration budget of the current
  block is used up (so a wave never overshoots ``n_min``/``n_max`` when K does
  not divide them) or if nothing reachable is left to expand (the root's
  subtree is closed, possibly only because of this wave's claims; since
  claims only accumulate, all later slots of the wave are then inactive too).
  Inactive slots are not counted as iterations; they still occupy their lane
  of the vmapped physics, on a valid placeholder state (the root's), and
  their results are discarded.  Lanes whose expansion was invalid likewise
  "roll out" from their parent's state, discarded.
* Backups: the K returns of a wave are backed up at once along their paths
  (selection path + new node).  N, max and min commute, so this equals K
  one-by-one backups (``return_sum`` only up to float rounding order).

* Invalid expansions: if the expansion's transition is invalid the action is
  marked invalid in the parent, no node is added and nothing is backed up;
  the iteration still counts (a simulation was spent) and is reported in
  ``num_invalid_expansions``.
* Rollouts: an invalid step ends the rollout and its state is not counted; a
  state without any valid action (``action_mask`` all False) ends it too.

PRNG key schedule (reproduced by ``tests/mcts_reference.py``)
-------------------------------------------------------------
``expansion_key, rollout_key = split(key)``; for wave ``w`` and slot ``i``:
the expansion action is ``categorical(fold_in(fold_in(expansion_key, w), i),
logits)`` with logits 0 on untried valid actions and -inf elsewhere; rollout
step ``t`` of lane ``i`` uses ``policy_key, action_key =
split(fold_in(fold_in(fold_in(rollout_key, w), i), t))``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Protocol

import jax
import jax.numpy as jnp

from pushsort_jax import tree as tree_lib
from pushsort_jax.pytree import assert_shape, pytree_dataclass
from pushsort_jax.tree import Tree
from pushsort_jax.ucb import ExploitationFn, select_child

State = Any


@pytree_dataclass
class Transition:
    """Result of one push of one instance.

    Attributes:
      state: the next state.  Never enters the tree or a rollout unless
        ``valid``.
      reward: ``f32[]`` g(next state).
      contact: ``bool[]`` whether the pusher touched an object.
      valid: ``bool[]`` whether the next state is valid (Sec. II: no
        intersections, no collisions with obstacles, within bounds).
    """

    state: State
    reward: jax.Array
    contact: jax.Array
    valid: jax.Array


@dataclasses.dataclass(frozen=True)
class SearchModel:
    """The environment, as seen by the search; frozen and hashable.

    All callables are written for ONE instance.  The search applies
    ``jax.vmap(step)`` once per wave over the K expansions and once per rollout
    step over the K rollouts, so ``step`` may be a host callback with a
    batched vmap method.

    Attributes:
      num_actions: |A| (10 in the paper: 8 translations, 2 rotations).
      step: ``(state, action i32[]) -> Transition`` (the model Gamma).  It must
        accept any action index in ``[0, num_actions)``: lanes that are inactive
        (results discarded) still run, on a valid state, with a placeholder
        action that may be a-priori invalid.
      reward: ``state -> f32[]``, the reward signal g(x) (Eq. 7).  Only used for
        the root; other rewards come from ``Transition.reward``.
      action_mask: ``state -> bool[num_actions]``, cheap a-priori validity
        (e.g. the pusher would leave the workspace).
      rollout_step: Gamma for the steps of the truncated rollouts only, or None for
        ``step``. Rollout states never enter the tree: they only give g_max (Eq. 8), so a
        cheaper model may serve them while expansions, whose states the tree keeps and
        searches on from, use ``step``.
    """

    num_actions: int
    step: Callable[[State, jax.Array], Transition]
    reward: Callable[[State], jax.Array]
    action_mask: Callable[[State], jax.Array]
    rollout_step: Callable[[State, jax.Array], Transition] | None = None

    def __post_init__(self):
        n = self.num_actions
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise ValueError(f"num_actions must be a positive int, got {self.num_actions!r}")
        for name in ("step", "reward", "action_mask"):
            if not callable(getattr(self, name)):
                raise ValueError(f"{name} must be callable")
        if self.rollout_step is not None and not callable(self.rollout_step):
            raise ValueError(f"rollout_step must be callable or None, got {self.rollout_step!r}")


#: ``(key, state, valid_mask bool[A]) -> f32[A]`` logits (unnormalised log
#: probabilities) over actions for ONE instance; the search vmaps it over the K
#: rollouts.  Invalid actions are masked to -inf by the search, so a policy
#: need not do it.  A policy that outputs probabilities can return
#: ``jnp.log(p)``.
RolloutPolicy = Callable[[jax.Array, State, jax.Array], jax.Array]


def uniform_rollout_policy(key: jax.Array, state: State, valid_mask: jax.Array) -> jax.Array:
    """pi_roll^0: uniform over the valid actions (the search masks the rest)."""
    del key, state
    return jnp.zeros(valid_mask.shape, jnp.float32)



class WaveConfig(Protocol):
    """What a wave reads of its search's config (`mcts.MCTSConfig` is one)."""

    num_leaves: int
    rollout_depth: int
    exploration: float

    @property
    def exploitation_fn(self) -> ExploitationFn: ...


def where_tree(condition: jax.Array, on_true: State, on_false: State) -> State:
    """Per-lane ``where`` over a batched state pytree (lane axis first)."""

    def pick(a, b):
        c = condition.reshape(condition.shape + (1,) * (a.ndim - condition.ndim))
        return jnp.where(c, a, b)

    return jax.tree.map(pick, on_true, on_false)


def masked_categorical(key: jax.Array, logits: jax.Array, mask: jax.Array) -> jax.Array:
    return jax.random.categorical(key, jnp.where(mask, logits, -jnp.inf)).astype(jnp.int32)


def select_wave(
    tree: Tree,
    config: WaveConfig,
    wave_key: jax.Array,
    remaining: jax.Array,
) -> tuple[Tree, jax.Array, jax.Array, jax.Array, jax.Array]:
    """Sequentially selects and claims up to K leaves (see module docstring).

    Returns the tree with claims applied and, per slot, the expansion node,
    the claimed action, whether the slot is active and its path
    (``bool[K, C]``, root to expansion node; all False if inactive).
    """
    exploitation_fn = config.exploitation_fn
    virtual0 = jnp.zeros((tree.capacity,), jnp.int32)

    def select_slot(carry, slot):
        tree, virtual, num_active = carry
        active = tree.open_subtree[tree_lib.ROOT] & (num_active < remaining)

        def descend_further(c):
            node, _ = c
            return active & tree_lib.is_fully_expanded(tree, node)

        def descend(c):
            node, path = c
            child = select_child(tree, node, config.exploration, exploitation_fn, virtual)
            return child, path.at[node].set(True)

        # Only (node, path) are loop-carried: under vmap over trials each step
        # then costs O(C), not a select over the whole tree.
        node, path = jax.lax.while_loop(
            descend_further,
            descend,
            (jnp.asarray(tree_lib.ROOT, jnp.int32), jnp.zeros((tree.capacity,), bool)),
        )
        path = path.at[node].set(True) & active
        action = masked_categorical(
            jax.random.fold_in(wave_key, slot),
            jnp.zeros((tree.num_actions,), jnp.float32),
            tree_lib.untried_actions(tree, node),
        )
        action = jnp.where(active, action, 0)
        claimed = jnp.where(active, tree_lib.PENDING, tree.children[node, action])
        tree = tree.replace(children=tree.children.at[node, action].set(claimed))
        tree = tree_lib.close_upwards(tree, node, active)
        # Virtual loss: one pending visit on every node of this slot's path,
        # seen by the later slots of the wave only.
        virtual = virtual + path.astype(jnp.int32)
        num_active = num_active + active.astype(jnp.int32)
        return (tree, virtual, num_active), (node, action, active, path)

    (tree, _, _), (nodes, actions, active, paths) = jax.lax.scan(
        select_slot,
        (tree, virtual0, jnp.asarray(0, jnp.int32)),
        jnp.arange(config.num_leaves),
    )
    return tree, nodes, actions, active, paths


def truncated_rollouts(
    model: SearchModel,
    config: WaveConfig,
    rollout_policy: RolloutPolicy,
    wave_key: jax.Array,
    start_states: State,
    start_reward: jax.Array,
    alive: jax.Array,
) -> jax.Array:
    """K truncated rollouts as one vmapped batch per step; returns g_max[K].

    g_max starts at the new node's own reward; an invalid step, or a state
    without valid actions, ends a lane's rollout. Steps go through
    ``model.rollout_step`` where it is set, else ``model.step``.
    """
    g_max = start_reward
    if config.rollout_depth == 0:
        return g_max
    lane_keys = jax.vmap(lambda i: jax.random.fold_in(wave_key, i))(jnp.arange(config.num_leaves))
    policy = jax.vmap(rollout_policy)
    step = jax.vmap(model.step if model.rollout_step is None else model.rollout_step)
    action_mask = jax.vmap(model.action_mask)

    def rollout_step(carry, t):
        states, g_max, alive = carry
        keys = jax.vmap(lambda k: jax.random.split(jax.random.fold_in(k, t)))(lane_keys)
        policy_keys, action_keys = keys[:, 0], keys[:, 1]
        mask = action_mask(states)
        logits = policy(policy_keys, states, mask)
        actions = jax.vmap(masked_categorical)(action_keys, logits, mask)
        can_act = alive & jnp.any(mask, axis=-1)
        transition = step(states, actions)
        ok = can_act & transition.valid
        g_max = jnp.where(ok, jnp.maximum(g_max, transition.reward), g_max)
        states = where_tree(ok, transition.state, states)
        return (states, g_max, ok), None

    (_, g_max, _), _ = jax.lax.scan(
        rollout_step, (start_states, g_max, alive), jnp.arange(config.rollout_depth)
    )
    return g_max


def run_wave(
    model: SearchModel,
    config: WaveConfig,
    rollout_policy: RolloutPolicy,
    tree: Tree,
    expansion_key: jax.Array,
    rollout_key: jax.Array,
    wave: jax.Array,
    remaining: jax.Array,
):
    """Select K leaves, expand them, roll out, back up (one wave)."""
    tree, parents, actions, active, paths = select_wave(
        tree, config, jax.random.fold_in(expansion_key, wave), remaining
    )

    parent_states = tree_lib.gather_states(tree, parents)
    transition = jax.vmap(model.step)(parent_states, actions)
    assert_shape(transition.valid, (config.num_leaves,))
    created = active & transition.valid
    # Lanes that create no node continue from their (valid) parent state and
    # are discarded, so no model function ever sees an invalid state.
    start_states = where_tree(created, transition.state, parent_states)
    new_masks = jax.vmap(model.action_mask)(start_states)
    assert_shape(new_masks, (config.num_leaves, model.num_actions))
    new_masks = jnp.asarray(new_masks, bool)

    reward = jnp.asarray(transition.reward, jnp.float32)
    g_max = truncated_rollouts(
        model,
        config,
        rollout_policy,
        jax.random.fold_in(rollout_key, wave),
        start_states,
        jnp.where(created, reward, -jnp.inf),
        created,
    )

    # Nodes are allocated in slot order among the lanes that create one.
    offsets = jnp.cumsum(created.astype(jnp.int32)) - 1
    new_index = jnp.where(created, tree.num_nodes + offsets, tree.capacity)
    tree = tree_lib.write_nodes(
        tree,
        new_index,
        start_states,
        reward,
        jnp.asarray(transition.contact, bool),
        parents,
        actions,
        new_masks,
        jnp.broadcast_to(wave, parents.shape),
    )
    # Resolve the claims: a child where the transition was valid, else the
    # action becomes invalid.  Claimed pairs are distinct, so no conflicts.
    link_row = jnp.where(active, parents, tree.capacity)
    tree = tree.replace(
        children=tree.children.at[link_row, actions].set(
            jnp.where(created, new_index, tree_lib.UNEXPANDED), mode="drop"
        ),
        action_valid=tree.action_valid.at[link_row, actions].set(created, mode="drop"),
        num_nodes=tree.num_nodes + jnp.sum(created, dtype=jnp.int32),
    )

    # All K backups at once: each lane's path is its selection path plus the
    # new node.
    created_paths = (paths | jax.nn.one_hot(new_index, tree.capacity, dtype=bool)) & created[:, None]
    tree = tree_lib.backup(tree, created_paths, g_max, new_masks.any(axis=-1) & created)
    best_return = jnp.max(jnp.where(created, g_max, -jnp.inf))
    num_active = jnp.sum(active, dtype=jnp.int32)
    num_invalid = jnp.sum(active & ~transition.valid, dtype=jnp.int32)
    return tree, best_return, num_active, num_invalid
