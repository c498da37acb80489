"""Monte Carlo tree search of the planar push sorting planner.

Implements the ``MCTS`` function of Algorithm 1 of Song, Haustein et al.,
"Multi-Object Rearrangement with Monte Carlo Tree Search: A Case Study on
Planar Nonprehensile Sorting" (IROS 2020), Sec. V-C, with the dynamic
iteration budget of Sec. VI-C, in pure JAX:

* Selection: descend from the root while the node is fully expanded, picking
  children with the tree policy of Eq. (10)::

      Q(x, a_i) = (V_upper(x_i) - V_lower(x)) / (V_upper(x) - V_lower(x))
                  + C * sqrt(2 ln N(s) / N(s_i)),           C = 1 / sqrt(2)

* Expansion: pick an untried, valid action of the leaf uniformly at random
  (pi_roll^0) and simulate it.
* Simulation: a truncated rollout of at most ``d_max`` steps with the rollout
  policy; its return g_max is the highest reward seen along it, including the
  new node's own reward.
* Backup: N += 1, V_upper = max(V_upper, g_max) (Eq. 8),
  V_lower = min(V_lower, g_max) (Eq. 9) on the path leaf -> root.

The search is generic over the state pytree; the environment is a
:class:`SearchModel`.  ``search`` handles ONE instance and contains no
``jax.jit``; callers jit it (with the model and config static) and vmap it over
independent trials.

Batched leaves ("waves")
------------------------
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

Design decisions
----------------
* Tie-breaking: deterministic, lowest action index, both in selection
  (``argmax``) and, after higher visit count, in the greedy root action.
* Zero-width bounds: if V_upper(x) == V_lower(x) (every return seen below x
  was identical, or x has no return yet) the normalised exploitation term is
  defined as 1 for every child: each child attained the parent's upper bound.
  This keeps Q(A) in [0, 1], NaN-free, and lets the exploration term decide.
* Invalid expansions: if the expansion's transition is invalid the action is
  marked invalid in the parent, no node is added and nothing is backed up;
  the iteration still counts (a simulation was spent) and is reported in
  ``num_invalid_expansions``.  Hence N(root) = number of iterations that
  created a node = ``num_iterations - num_invalid_expansions``.
* Dead ends: a subtree in which no node has an untried valid action is
  *closed* (``Tree.open_subtree``) and is never selected again.  If the root's
  subtree closes the search stops early (``exhausted``); if the root never
  gets a child (no valid action at all) ``no_valid_action`` is set and
  ``action`` is -1.
* Greedy root action a*: the existing root child with the highest
  exploitation term (for ``max`` the highest V_upper, for ``avg`` the highest
  mean return), ties broken by more visits, then lowest index.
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
import math
from typing import Any, Callable, Protocol, Union, runtime_checkable

import jax
import jax.numpy as jnp

from pushsort_jax.pytree import assert_shape, pytree_dataclass

from pushsort_jax import tree as tree_lib
from pushsort_jax.tree import Tree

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
    step over the K rollouts, so ``step`` may be a ``jax.pure_callback`` with a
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
    return _normalize(values, tree.value_lower[node], tree.value_upper[node])


def _normalize(values: jax.Array, low: jax.Array, high: jax.Array) -> jax.Array:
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


@dataclasses.dataclass(frozen=True)
class MCTSConfig:
    """Static search parameters (hashable, safe as a static jit argument).

    Attributes:
      max_iterations: n_max, the iteration (= leaf) budget; the tree holds
        ``max_iterations + 1`` nodes.
      min_iterations: n_min of Sec. VI-C; ``None`` means ``max_iterations``
        (plain fixed-budget MCTS).  The search runs blocks of n_min iterations
        until the relative improvement reaches ``improvement_threshold`` or
        n_max is reached.
      num_leaves: K, leaves selected, expanded and rolled out per wave.
      rollout_depth: d_max, maximum rollout length (0 = MCTS-no-rollout).
      exploration: C of Eq. (10).
      improvement_threshold: nu_t of Sec. VI-C.
      variant: ``"max"`` (Eq. 10), ``"avg"`` (Ours-avg), any key of
        ``EXPLOITATION_TERMS``, or an ``ExploitationFn``.
      reuse_tree: tree reuse (the paper's future work, Sec. VII): in the closed loop,
        the executed action's subtree (up to ``max_iterations`` nodes) becomes the next
        search's root if the observed state equals its state exactly (deterministic
        execution); each search still runs its own ``max_iterations``. The tree then
        holds ``2 max_iterations + 1`` nodes.
    """

    max_iterations: int = 500
    min_iterations: int | None = None
    num_leaves: int = 1
    rollout_depth: int = 3
    exploration: float = 1.0 / math.sqrt(2.0)
    improvement_threshold: float = 0.2
    variant: Union[str, ExploitationFn] = "max"
    reuse_tree: bool = False

    def __post_init__(self):
        def check_int(name, minimum):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool):
                raise ValueError(f"{name} must be a Python int, got {value!r}")
            if value < minimum:
                raise ValueError(f"{name} must be >= {minimum}, got {value}")

        check_int("max_iterations", 1)
        # None stays None (so dataclasses.replace(config, max_iterations=n) keeps meaning
        # "fixed budget"); `block_iterations` resolves it.
        if self.min_iterations is not None:
            check_int("min_iterations", 1)
        if self.block_iterations > self.max_iterations:
            raise ValueError(
                f"min_iterations ({self.block_iterations}) must not exceed "
                f"max_iterations ({self.max_iterations})"
            )
        check_int("num_leaves", 1)
        if self.num_leaves > self.block_iterations:
            raise ValueError(
                f"num_leaves ({self.num_leaves}) exceeds the iteration budget "
                f"per block (min_iterations={self.block_iterations}); extra leaves "
                "could never be used"
            )
        check_int("rollout_depth", 0)
        def is_finite_number(value):
            return (
                isinstance(value, (int, float))
                and not isinstance(value, bool)
                and math.isfinite(value)
            )

        if not is_finite_number(self.exploration) or self.exploration < 0:
            raise ValueError(f"exploration must be a finite float >= 0, got {self.exploration!r}")
        if not is_finite_number(self.improvement_threshold):
            raise ValueError(
                f"improvement_threshold must be a finite float, got {self.improvement_threshold!r}"
            )
        if isinstance(self.variant, str):
            if self.variant not in EXPLOITATION_TERMS:
                raise ValueError(
                    f"variant must be one of {sorted(EXPLOITATION_TERMS)} or a callable, "
                    f"got {self.variant!r}"
                )
        elif not callable(self.variant):
            raise ValueError(f"variant must be a name or a callable, got {self.variant!r}")

    # -- the `Planner` protocol: how the closed loop calls MCTS ------------------------------

    def init_memory(self, state: State, num_actions: int):
        """Algorithm 1 re-initialises the tree every step: no memory, unless ``reuse_tree``,
        where it is ``(subtree of the executed action, whether it exists)``."""
        if not self.reuse_tree:
            return ()
        mask = jnp.zeros(num_actions, bool)
        return (tree_lib.init_tree(state, jnp.float32(0), mask, self.capacity), jnp.asarray(False))

    def plan(self, model: "SearchModel", key: jax.Array, state: State, memory, rollout_policy: "RolloutPolicy"):
        """``a*, g_hat <- MCTS(x)`` of Algorithm 1 (from the reused subtree if there is one)."""
        if not self.reuse_tree:
            return search(model, self, key, state, rollout_policy).plan(), memory
        kept, has_tree = memory
        # Reuse only if execution reproduced the prediction exactly (deterministic model).
        same = has_tree & jnp.all(jnp.stack([jnp.all(a[tree_lib.ROOT] == b) for a, b in zip(
            jax.tree.leaves(kept.states), jax.tree.leaves(state))]))
        out = search(model, self, key, state, rollout_policy, tree=kept, use_tree=same)
        child = out.tree.children[tree_lib.ROOT, jnp.maximum(out.action, 0)]
        ok = (out.action >= 0) & (child >= 0)
        nxt = tree_lib.reroot(out.tree, jnp.maximum(child, 0), self.max_iterations)
        return out.plan(), (nxt, ok)

    @property
    def block_iterations(self) -> int:
        """n_min: iterations per block of the dynamic budget (``max_iterations`` if unset)."""
        return self.max_iterations if self.min_iterations is None else self.min_iterations

    @property
    def capacity(self) -> int:
        """Number of tree nodes: root + one per iteration (+ a reused subtree)."""
        return (2 if self.reuse_tree else 1) * self.max_iterations + 1

    def check_memory(self, root_state: State, num_actions: int, *, lanes: int = 1, device=None,
                     field: str = "max_iterations") -> int:
        """The bytes of ``lanes`` search trees (`tree.tree_bytes`: ``capacity`` nodes of
        ``root_state``'s shape); a ValueError naming ``field`` if they exceed the free memory
        of ``device`` (`free_memory_bytes`). Call it before allocating: a tree that does not
        fit otherwise ends in RESOURCE_EXHAUSTED after compiling."""
        needed = lanes * tree_lib.tree_bytes(root_state, num_actions, self.capacity)
        free = free_memory_bytes(device)
        if free is not None and needed > free:
            per_node = needed / (lanes * self.capacity)
            raise ValueError(
                f"{field}: max_iterations {self.max_iterations} needs {_gib(needed)} of search trees "
                f"({self.capacity} nodes x {per_node:.0f} bytes x {lanes} lane(s)), but the "
                f"{_device(device).platform} device has {_gib(free)} free")
        return needed

    @property
    def exploitation_fn(self) -> ExploitationFn:
        if isinstance(self.variant, str):
            return EXPLOITATION_TERMS[self.variant]
        return self.variant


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
    return _greedy(q, exists, tree.visit_count[kids])


def _greedy(q: jax.Array, exists: jax.Array, visits: jax.Array) -> jax.Array:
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


@pytree_dataclass
class Plan:
    """What a planner hands the closed loop for one state: ``a*, g_hat`` of Algorithm 1.

    Every `Planner` (MCTS here, the baselines of `baselines`) returns one from ``plan``.

    Attributes:
      action: ``i32[]`` the action to execute (-1 if there is none).
      best_reward: ``f32[]`` g_hat, the best reward the planner predicts reaching.
      root_reward: ``f32[]`` g(x) of the state planned from.
      improvement: ``f32[]`` (g_hat - g(x)) / |g(x)|, for IsTrapped.
      q_values: ``f32[A]`` per-action scores in [0, 1] (for MCTS the root exploitation
        terms of Eq. 10, the learned policy's training targets).
      num_iterations: ``i32[]`` iterations (simulated leaves or rollouts) spent.
      no_valid_action: ``bool[]`` nothing can be executed.
    """

    action: jax.Array
    best_reward: jax.Array
    root_reward: jax.Array
    improvement: jax.Array
    q_values: jax.Array
    num_iterations: jax.Array
    no_valid_action: jax.Array


@runtime_checkable
class Planner(Protocol):
    """The planner protocol: what the closed loop (`episode`) calls for ``a*, g_hat`` in each
    step of Algorithm 1, the one definition of it.

    `MCTSConfig` and every baseline of `baselines` satisfy it structurally (frozen dataclasses
    with these two methods; none inherits from it); `episode.PlannerConfig` checks it, and
    tests/test_planner_protocol.py checks every planner of the package.

    "Planner" names three nested things; the fields keep their names because the config
    hashes of saved results (`experiment.Experiment.digest`) are computed from them:

    * a `Planner` (this protocol): `MCTSConfig` or a baseline, the search of one state;
    * `episode.PlannerConfig`: the closed loop's config; its field ``planner`` is a Planner;
    * `experiment.Method`: a column; its field ``planner`` is a PlannerConfig.
    """

    def init_memory(self, state: State, num_actions: int) -> Any:
        """The memory before the first step: a pytree carried between steps (``()`` for none)."""

    def plan(self, model: SearchModel, key: jax.Array, state: State, memory: Any,
             rollout_policy: RolloutPolicy) -> tuple[Plan, Any]:
        """``(Plan, memory)`` for ONE state; the memory is what the next step sees if
        ``Plan.action`` gets executed (the episode ends otherwise)."""


@pytree_dataclass
class SearchOutput:
    """Result of :func:`search` for one instance.

    Attributes:
      action: ``i32[]`` greedy root action a* (-1 if the root has no child).
      best_reward: ``f32[]`` g_hat = max(g(x0), every g_max backed up).
      root_reward: ``f32[]`` g(x0).
      improvement: ``f32[]`` (g_hat - g(x0)) / |g(x0)|, for IsTrapped.
      q_values: ``f32[A]`` root exploitation terms Q(A) (Eq. 10 without
        exploration); 0 where the root has no child.
      child_exists: ``bool[A]`` whether the root has a child for the action.
      child_visits: ``i32[A]`` N of each root child (0 where none).
      num_iterations: ``i32[]`` iterations (= leaves) actually run.
      num_invalid_expansions: ``i32[]`` iterations whose expansion transition
        was invalid (no node added).
      num_waves: ``i32[]`` waves of batched leaves run.
      exhausted: ``bool[]`` the root's subtree is closed: nothing reachable is
        left to expand (the search stops early if this happens before the
        budget is spent).
      no_valid_action: ``bool[]`` the root has no child, ``action`` is -1.
      tree: the final :class:`~pushsort_jax.tree.Tree`.
    """

    action: jax.Array
    best_reward: jax.Array
    root_reward: jax.Array
    improvement: jax.Array
    q_values: jax.Array
    child_exists: jax.Array
    child_visits: jax.Array
    num_iterations: jax.Array
    num_invalid_expansions: jax.Array
    num_waves: jax.Array
    exhausted: jax.Array
    no_valid_action: jax.Array
    tree: Tree

    def plan(self) -> Plan:
        return Plan(action=self.action, best_reward=self.best_reward, root_reward=self.root_reward,
                    improvement=self.improvement, q_values=self.q_values, num_iterations=self.num_iterations,
                    no_valid_action=self.no_valid_action)


def where_tree(condition: jax.Array, on_true: State, on_false: State) -> State:
    """Per-lane ``where`` over a batched state pytree (lane axis first)."""

    def pick(a, b):
        c = condition.reshape(condition.shape + (1,) * (a.ndim - condition.ndim))
        return jnp.where(c, a, b)

    return jax.tree.map(pick, on_true, on_false)


def masked_categorical(key: jax.Array, logits: jax.Array, mask: jax.Array) -> jax.Array:
    return jax.random.categorical(key, jnp.where(mask, logits, -jnp.inf)).astype(jnp.int32)


def _select_wave(
    tree: Tree,
    config: MCTSConfig,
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
    config: MCTSConfig,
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


def _run_wave(
    model: SearchModel,
    config: MCTSConfig,
    rollout_policy: RolloutPolicy,
    tree: Tree,
    expansion_key: jax.Array,
    rollout_key: jax.Array,
    wave: jax.Array,
    remaining: jax.Array,
):
    """Select K leaves, expand them, roll out, back up (one wave)."""
    tree, parents, actions, active, paths = _select_wave(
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


def search(
    model: SearchModel,
    config: MCTSConfig,
    key: jax.Array,
    root_state: State,
    rollout_policy: RolloutPolicy = uniform_rollout_policy,
    tree: Tree | None = None,
    use_tree: jax.Array | bool = True,
) -> SearchOutput:
    """MCTS of Algorithm 1 for ONE root state; pure and jit/vmap-able.

    Runs waves of K batched leaves inside one ``lax.while_loop`` until the
    iteration budget is spent.  With ``min_iterations < max_iterations`` the
    dynamic budget of Sec. VI-C applies: after every block of n_min
    iterations the search stops if (g_hat - g(x0)) / |g(x0)| >= nu_t, else it
    runs another block, up to n_max.  It also stops early if nothing is left
    to expand.

    Args:
      model: the environment (static).
      config: search parameters (static).
      key: PRNG key, consumed by this call.
      root_state: the current state x0 (unbatched).
      rollout_policy: pi_roll; see :data:`RolloutPolicy`.
      tree: optional tree to continue (tree reuse): its root must hold ``root_state``;
        its capacity must be ``config.capacity``. The search adds its own iterations.
      use_tree: ``bool[]`` whether to continue ``tree`` (else start afresh).

    Returns:
      A :class:`SearchOutput`.
    """
    expansion_key, rollout_key = jax.random.split(key)
    root_reward = jnp.asarray(model.reward(root_state), jnp.float32)
    root_mask = jnp.asarray(model.action_mask(root_state), bool)
    assert_shape(root_mask, (model.num_actions,))
    fresh = tree_lib.init_tree(root_state, root_reward, root_mask, config.capacity)
    if tree is None:
        tree = fresh
    else:
        if tree.capacity != config.capacity:
            raise ValueError(f"tree: capacity {tree.capacity} differs from the config's {config.capacity}")
        tree = jax.tree.map(lambda a, b: jnp.where(use_tree, a, b), tree, fresh)

    n_min = jnp.asarray(config.block_iterations, jnp.int32)
    n_max = jnp.asarray(config.max_iterations, jnp.int32)
    zero = jnp.asarray(0, jnp.int32)

    def keep_searching(carry):
        return ~carry["done"]

    def wave_body(carry):
        tree, budget, iterations = carry["tree"], carry["budget"], carry["iterations"]
        tree, best_return, num_active, num_invalid = _run_wave(
            model, config, rollout_policy, tree, expansion_key, rollout_key,
            carry["wave"], budget - iterations,
        )
        iterations = iterations + num_active
        best = jnp.maximum(carry["best"], best_return)
        block_done = iterations >= budget
        improved = relative_improvement(best, root_reward) >= config.improvement_threshold
        finished = block_done & (improved | (budget >= n_max))
        budget = jnp.where(block_done & ~finished, jnp.minimum(budget + n_min, n_max), budget)
        return dict(
            tree=tree,
            budget=budget,
            iterations=iterations,
            invalid=carry["invalid"] + num_invalid,
            wave=carry["wave"] + 1,
            best=best,
            done=finished | ~tree.open_subtree[tree_lib.ROOT],
        )

    final = jax.lax.while_loop(
        keep_searching,
        wave_body,
        dict(
            tree=tree,
            budget=n_min,
            iterations=zero,
            invalid=zero,
            wave=zero,
            # A reused subtree's returns are real simulations from this state's future.
            best=jnp.maximum(root_reward, jnp.where(tree.visit_count[tree_lib.ROOT] > 0,
                                                    tree.value_upper[tree_lib.ROOT], -jnp.inf)),
            done=~tree.open_subtree[tree_lib.ROOT],
        ),
    )
    tree = final["tree"]
    exploitation_fn = config.exploitation_fn
    q_values, exists = root_exploitation(tree, exploitation_fn)
    _, kids = tree_lib.existing_children(tree, tree_lib.ROOT)
    return SearchOutput(
        action=greedy_action(tree, exploitation_fn),
        best_reward=final["best"],
        root_reward=root_reward,
        improvement=relative_improvement(final["best"], root_reward),
        q_values=q_values,
        child_exists=exists,
        child_visits=jnp.where(exists, tree.visit_count[kids], 0),
        num_iterations=final["iterations"],
        num_invalid_expansions=final["invalid"],
        num_waves=final["wave"],
        exhausted=~tree.open_subtree[tree_lib.ROOT],
        no_valid_action=~jnp.any(exists),
        tree=tree,
    )


@dataclasses.dataclass(frozen=True)
class RootParallelMCTS:
    """Root-parallel MCTS: ``num_trees`` independent searches of one state, merged at the root.

    The paper ran its MCTS "with 8 threads" (Sec. VI-E) without saying how the threads
    shared the work. Root parallelisation is the reading in which every thread grows its own
    tree with the full budget: ``num_trees`` searches of ``search`` (each ``n_max``
    iterations, its own PRNG key), vmapped in one place here, so their pushes share every
    engine call. The merged root:

    * g_hat is the best reward any tree saw (IsTrapped, Sec. V-B, sees every thread's rollouts);
    * per root action: the child exists if it does in any tree; its V_upper is the largest over
      the trees (Eq. 8), its visits and returns are summed; the root's V_lower is the smallest;
    * a* is the greedy action of Algorithm 1 on the merged children: the highest exploitation
      term of Eq. (10) (``"max"``: V_upper; ``"avg"``: the mean return), then the most visits,
      then the lowest index.

    With ``num_trees=1`` this is `search` itself with the key ``split(key, 1)[0]``.

    Attributes:
      search: the search each tree runs (`MCTSConfig`; its ``variant`` must be ``"max"`` or
        ``"avg"``, whose terms merge across trees; no tree reuse).
      num_trees: T, the number of independent trees (the paper's threads).
    """

    search: MCTSConfig = MCTSConfig()
    num_trees: int = 8

    def __post_init__(self):
        if not isinstance(self.search, MCTSConfig):
            raise ValueError(f"search: expected an MCTSConfig, got {type(self.search).__name__}")
        if not isinstance(self.num_trees, int) or isinstance(self.num_trees, bool) or self.num_trees < 1:
            raise ValueError(f"num_trees: must be a positive int, got {self.num_trees!r}")
        if self.search.variant not in ("max", "avg"):
            raise ValueError(f"search.variant: root parallelisation merges 'max' or 'avg' trees, got {self.search.variant!r}")
        if self.search.reuse_tree:
            raise ValueError("search.reuse_tree: not with root parallelisation (each tree starts afresh)")

    def init_memory(self, state: State, num_actions: int):
        return ()

    def check_memory(self, root_state: State, num_actions: int, *, lanes: int = 1, device=None,
                     field: str = "max_iterations") -> int:
        """`MCTSConfig.check_memory` for ``lanes`` x ``num_trees`` trees of ``search``."""
        return self.search.check_memory(root_state, num_actions, lanes=lanes * self.num_trees, device=device,
                                        field=field)

    def searches(self, model: "SearchModel", key: jax.Array, state: State,
                 rollout_policy: "RolloutPolicy" = uniform_rollout_policy) -> SearchOutput:
        """The ``num_trees`` searches of ``state``, unmerged: a `SearchOutput` with a leading tree
        axis (tree t searches with ``split(key, num_trees)[t]``), vmapped here, so their pushes
        share every engine call."""
        keys = jax.random.split(key, self.num_trees)
        return jax.vmap(lambda k: search(model, self.search, k, state, rollout_policy))(keys)

    def plan(self, model: "SearchModel", key: jax.Array, state: State, memory, rollout_policy: "RolloutPolicy"):
        """``a*, g_hat <- MCTS(x)`` of Algorithm 1 over ``num_trees`` trees."""
        return merge_roots(self.searches(model, key, state, rollout_policy), self.search.variant), memory


def merge_roots(outs: SearchOutput, variant: str) -> Plan:
    """The `Plan` of T searches of one state (``outs``: a `SearchOutput` with a leading tree
    axis), merged at the root as `RootParallelMCTS` describes."""
    trees = outs.tree
    root = tree_lib.ROOT
    kids = trees.children[:, root]  # [T, A]
    exists_t = kids >= 0
    safe = jnp.where(exists_t, kids, root)
    take = jax.vmap(lambda values, index: values[index])
    upper_t = jnp.where(exists_t, take(trees.value_upper, safe), -jnp.inf)
    visits_t = jnp.where(exists_t, take(trees.visit_count, safe), 0)
    returns_t = jnp.where(exists_t, take(trees.return_sum, safe), 0.0)
    exists = jnp.any(exists_t, axis=0)
    visits = jnp.sum(visits_t, axis=0)
    if variant == "max":
        value = jnp.max(upper_t, axis=0)
    else:
        value = jnp.sum(returns_t, axis=0) / jnp.maximum(visits, 1).astype(jnp.float32)
    low = jnp.min(jnp.where(trees.visit_count[:, root] > 0, trees.value_lower[:, root], jnp.inf))
    high = jnp.max(trees.value_upper[:, root])
    q = jnp.where(exists, _normalize(value, low, high), 0.0)
    action = _greedy(q, exists, visits)
    best = jnp.max(outs.best_reward)
    root_reward = outs.root_reward[0]
    return Plan(action=action, best_reward=best, root_reward=root_reward,
                improvement=relative_improvement(best, root_reward), q_values=q,
                num_iterations=jnp.sum(outs.num_iterations), no_valid_action=~jnp.any(exists))


def _device(device=None):
    return jax.devices()[0] if device is None else device


def _gib(num_bytes: float) -> str:
    return f"{num_bytes / 2**30:.1f} GiB"


def free_memory_bytes(device=None) -> int | None:
    """Free memory of ``device`` (default: the first): ``bytes_limit - bytes_in_use`` of its
    ``memory_stats()`` where the backend reports them (GPU, TPU), else the host's available
    physical memory (CPU); None if neither is known."""
    import os

    stats = None
    try:
        stats = _device(device).memory_stats()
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
