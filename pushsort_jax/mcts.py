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

The pieces, each in the module of its idea: the tree's arrays (`tree`), selection and backup
values (`ucb`: Eq. 8-10), the batched wave of K leaves and the search's model (`wave`); here the
search's config (`MCTSConfig`), the Algorithm 1 search entry (`search`, the ``Planner`` protocol
every planner satisfies) and root parallelisation (`RootParallelMCTS`: the paper's "8 threads",
Sec. VI-E, read as independent trees merged at the root). Every name of those modules that users
import from here is re-exported.

Design decisions
----------------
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
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Protocol, Union, runtime_checkable

import jax
import jax.numpy as jnp

from pushsort_jax import tree as tree_lib
from pushsort_jax.pytree import assert_shape, pytree_dataclass
from pushsort_jax.tree import Tree, free_memory_bytes  # noqa: F401 - re-exported, as the names below
from pushsort_jax.ucb import (  # noqa: F401
    EXPLOITATION_TERMS, ExploitationFn, greedy_action, greedy_index, max_exploitation, mean_exploitation,
    normalize, normalize_by_node_bounds, relative_improvement, root_exploitation, select_child, tree_policy_scores,
)
from pushsort_jax.wave import (  # noqa: F401
    RolloutPolicy, SearchModel, State, Transition, masked_categorical, run_wave, select_wave,
    truncated_rollouts, uniform_rollout_policy, where_tree,
)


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
        free = tree_lib.free_memory_bytes(device)
        if free is not None and needed > free:
            per_node = needed / (lanes * self.capacity)
            raise ValueError(
                f"{field}: max_iterations {self.max_iterations} needs {tree_lib.gib(needed)} of search trees "
                f"({self.capacity} nodes x {per_node:.0f} bytes x {lanes} lane(s)), but the "
                f"{tree_lib.device_or_first(device).platform} device has {tree_lib.gib(free)} free")
        return needed

    @property
    def exploitation_fn(self) -> ExploitationFn:
        if isinstance(self.variant, str):
            return EXPLOITATION_TERMS[self.variant]
        return self.variant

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
        tree, best_return, num_active, num_invalid = run_wave(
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
    q = jnp.where(exists, normalize(value, low, high), 0.0)
    action = greedy_index(q, exists, visits)
    best = jnp.max(outs.best_reward)
    root_reward = outs.root_reward[0]
    return Plan(action=action, best_reward=best, root_reward=root_reward,
                improvement=relative_improvement(best, root_reward), q_values=q,
                num_iterations=jnp.sum(outs.num_iterations), no_valid_action=~jnp.any(exists))
