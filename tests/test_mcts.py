"""Tests of the MCTS of Algorithm 1 (Eq. (8)-(10), Sec. VI-C dynamic iterations).

Two toy models with real state pytrees stand in for the physics:

* ``binary`` models (2 actions): the state is a node code of a binary tree
  (``code' = 2 code + 1 + a``), rewards and invalid transitions come from a
  table, so small trees can be worked out by hand.
* the ``grid`` model (10 actions as in the paper): a point on a 9x9 grid with
  8 moves and 2 heading rotations; reward = -distance to the nearer of a goal
  and a (handicapped) decoy, minus 1, minus 0.25 per step taken; moves that
  leave the grid are masked a priori, moves into obstacle cells are found
  invalid only by ``step``.

All rewards are computed exactly (integer squared distances, correctly rounded
sqrt), so the JAX search and the plain-Python reference see bit-identical
rewards.  Every jitted search is built once at module level and always called
with the same shapes, so each compiles once.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import math

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pushsort_jax import mcts
from pushsort_jax import tree as tree_lib
from pushsort_jax.mcts import MCTSConfig, SearchModel, Transition

import mcts_reference

C = 1.0 / math.sqrt(2.0)

# The searches are tiny; XLA's CPU backend optimisations would triple the
# compile time of each (the dominant cost of this module) for no benefit.
jit = functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})

# ---------------------------------------------------------------------------
# Toy model 1: a binary tree with tabulated rewards
# ---------------------------------------------------------------------------


@flax.struct.dataclass
class BinState:
    code: jax.Array  # i32[]
    depth: jax.Array  # i32[]


def binary_tables(rewards: dict[int, float], invalid=(), max_depth=3, default=-20.0):
    """The reward and invalidity tables ``(f32[S], bool[S])`` of a binary model, by node code."""
    size = 2 ** (max_depth + 2)
    table = np.full(size, default, np.float32)
    for code, r in rewards.items():
        table[code] = r
    bad = np.zeros(size, bool)
    bad[list(invalid)] = True
    return jnp.asarray(table), jnp.asarray(bad)


def make_binary_model(rewards: dict[int, float], invalid=(), max_depth=3, default=-20.0):
    """Codes of depth >= max_depth have no valid action (dead ends)."""
    return binary_model(*binary_tables(rewards, invalid, max_depth, default), max_depth=max_depth)


def binary_model(table, bad, max_depth):
    """The binary model of `binary_tables`; the tables may be traced arguments of a jitted
    search, so that one compiled program serves models with tables of the same size."""

    def reward(s):
        return table[s.code]

    def action_mask(s):
        return jnp.broadcast_to(s.depth < max_depth, (2,))

    def step(s, a):
        code = 2 * s.code + 1 + a
        nxt = BinState(code=code.astype(jnp.int32), depth=s.depth + 1)
        return Transition(
            state=nxt,
            reward=table[code],
            contact=(code % 2) == 0,
            valid=(~bad[code]) & (s.depth < max_depth),
        )

    return SearchModel(num_actions=2, step=step, reward=reward, action_mask=action_mask)


def bin_root(code=0, depth=0):
    return BinState(code=jnp.int32(code), depth=jnp.int32(depth))


def stats_by_code(out):
    """{code: (N, V_upper, V_lower, return_sum)} for the used nodes."""
    t = jax.device_get(out.tree)
    return {
        int(t.states.code[i]): (
            int(t.visit_count[i]),
            float(t.value_upper[i]),
            float(t.value_lower[i]),
            float(t.return_sum[i]),
        )
        for i in range(int(t.num_nodes))
    }


def always_action_1(key, state, mask):
    del key, state, mask
    return jnp.array([-jnp.inf, 0.0])


# Partial tree, selection determined by Eq. (10).
BIN_SELECT = make_binary_model({0: -10, 1: -5, 2: -8, 3: -2, 4: -7})
search_bin_select = jit(
    functools.partial(mcts.search, BIN_SELECT, MCTSConfig(max_iterations=4, rollout_depth=0))
)

# Rollouts with a deterministic policy; code 6 is invalid (reached only in a rollout).
BIN_ROLLOUT = make_binary_model({0: -10, 1: -9, 4: -3, 10: -6, 2: -4, 6: 0, 14: 5}, invalid=(6,))
search_bin_rollout = jit(
    functools.partial(
        mcts.search,
        BIN_ROLLOUT,
        MCTSConfig(max_iterations=2, rollout_depth=2),
        rollout_policy=always_action_1,
    )
)

# Invalid expansion: root action 1 leads to invalid code 2.
BIN_INVALID = make_binary_model({0: -10, 1: -6, 3: -4, 4: -4}, invalid=(2,))
search_bin_invalid = jit(
    functools.partial(mcts.search, BIN_INVALID, MCTSConfig(max_iterations=3, rollout_depth=0))
)

# Finite tree (depth 2, 6 non-root nodes): max and avg disagree.
BIN_FINITE = make_binary_model({0: -10, 1: -9, 3: -1, 4: -9, 2: -3, 5: -3, 6: -3}, max_depth=2)
search_bin_finite_max = jit(
    functools.partial(mcts.search, BIN_FINITE, MCTSConfig(max_iterations=10, rollout_depth=0))
)
search_bin_finite_avg = jit(
    functools.partial(
        mcts.search, BIN_FINITE, MCTSConfig(max_iterations=10, rollout_depth=0, variant="avg")
    )
)

# ---------------------------------------------------------------------------
# Toy model 2: a point on a grid with the paper's 10 actions
# ---------------------------------------------------------------------------

GRID = 9
DIRS = np.array(
    [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1), (0, 0), (0, 0)],
    np.int32,
)
OBSTACLES = np.zeros((GRID, GRID), bool)
OBSTACLES[6, 0:3] = True
OBSTACLES[2, 5:7] = True
OBSTACLES[5, 5] = True
DECOY = np.array([1, 7], np.int32)


@flax.struct.dataclass
class GridState:
    pos: jax.Array  # i32[2]
    heading: jax.Array  # i32[], 0..7
    goal: jax.Array  # i32[2]
    steps: jax.Array  # i32[], actions taken so far


def grid_reward(s):
    """-distance to the nearer attractor - 1 - 0.25 per step taken.

    The (exact, power-of-two) step cost makes shorter paths strictly better, so
    that "the greedy action points toward the goal" is well defined.
    """
    d_goal = jnp.sqrt(jnp.sum((s.pos - s.goal) ** 2).astype(jnp.float32))
    d_decoy = jnp.sqrt(jnp.sum((s.pos - DECOY) ** 2).astype(jnp.float32))
    return -jnp.minimum(d_goal, d_decoy + 1.5) - 1.0 - 0.25 * s.steps.astype(jnp.float32)


def grid_action_mask(s):
    nxt = s.pos[None, :] + DIRS
    return jnp.all((nxt >= 0) & (nxt < GRID), axis=-1)


def grid_step(s, a):
    nxt = s.pos + jnp.asarray(DIRS)[a]
    inside = jnp.all((nxt >= 0) & (nxt < GRID))
    pos = jnp.clip(nxt, 0, GRID - 1)
    blocked = jnp.asarray(OBSTACLES)[pos[0], pos[1]]
    turn = jnp.where(a == 8, 1, jnp.where(a == 9, -1, 0))
    new = GridState(pos=pos, heading=(s.heading + turn) % 8, goal=s.goal, steps=s.steps + 1)
    contact = (a < 8) & (((pos[0] * 3 + pos[1]) % 4 == 0) | (a == s.heading))
    return Transition(state=new, reward=grid_reward(new), contact=contact, valid=inside & ~blocked)


GRID_MODEL = SearchModel(
    num_actions=10, step=grid_step, reward=grid_reward, action_mask=grid_action_mask
)


def grid_root(pos, goal, heading=0):
    return GridState(
        pos=jnp.asarray(pos, jnp.int32),
        heading=jnp.int32(heading),
        goal=jnp.asarray(goal, jnp.int32),
        steps=jnp.int32(0),
    )


def grid_transitions_np(pos):
    """Independent numpy transcription: (a-priori mask, step validity, next pos)."""
    nxt = np.asarray(pos)[None, :] + DIRS
    mask = np.all((nxt >= 0) & (nxt < GRID), axis=-1)
    clipped = np.clip(nxt, 0, GRID - 1)
    valid = mask & ~OBSTACLES[clipped[:, 0], clipped[:, 1]]
    return mask, valid, clipped


def stack_states(states):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *states)


def noisy_heading_policy(key, state, mask):
    """A stochastic non-uniform policy, to exercise the policy key schedule."""
    del mask
    bias = jnp.where(jnp.arange(10) == state.heading, 1.5, 0.0)
    return jax.random.normal(key, (10,)) + bias


CFG_K1 = MCTSConfig(max_iterations=60, num_leaves=1, rollout_depth=3)
CFG_K1_AVG = MCTSConfig(max_iterations=60, num_leaves=1, rollout_depth=3, variant="avg")
CFG_K4_NO_ROLLOUT = MCTSConfig(max_iterations=62, num_leaves=4, rollout_depth=0)
CFG_K8 = MCTSConfig(max_iterations=100, num_leaves=8, rollout_depth=3)
CFG_DYNAMIC = MCTSConfig(
    min_iterations=20, max_iterations=60, num_leaves=1, rollout_depth=3, improvement_threshold=0.3
)

search_k1 = jit(functools.partial(mcts.search, GRID_MODEL, CFG_K1))
search_k1_avg = jit(
    functools.partial(mcts.search, GRID_MODEL, CFG_K1_AVG, rollout_policy=noisy_heading_policy)
)
search_k4 = jit(functools.partial(mcts.search, GRID_MODEL, CFG_K4_NO_ROLLOUT))
search_dynamic = jit(jax.vmap(functools.partial(mcts.search, GRID_MODEL, CFG_DYNAMIC)))

TRACES = collections.Counter()


def _search_k8(key, state):
    TRACES["k8"] += 1  # runs only while tracing
    return mcts.search(GRID_MODEL, CFG_K8, key, state)


def _search_k8_batch(keys, states):
    TRACES["k8_batch"] += 1
    return jax.vmap(functools.partial(mcts.search, GRID_MODEL, CFG_K8))(keys, states)


search_k8 = jit(_search_k8)
search_k8_batch = jit(_search_k8_batch)

GRID_ROOTS = [
    grid_root((4, 4), (8, 4)),
    grid_root((0, 0), (0, 8), heading=3),
    grid_root((8, 8), (3, 1), heading=6),
]

# ---------------------------------------------------------------------------
# Tree invariants
# ---------------------------------------------------------------------------


def recompute_open(t, n):
    untried = t.action_valid[n] & (t.children[n] == tree_lib.UNEXPANDED)
    return bool(untried.any()) or any(recompute_open(t, c) for c in t.children[n] if c >= 0)


def check_tree_consistency(out, num_leaves, grid=False, no_rollout=False):
    """Structural and statistical invariants of any finished search."""
    t = jax.device_get(out.tree)
    n = int(t.num_nodes)
    iterations = int(out.num_iterations)
    created = iterations - int(out.num_invalid_expansions)
    assert n == 1 + created  # every successful iteration adds exactly one node
    assert t.visit_count[0] == created  # N(root) = successful iterations
    assert not (t.children == tree_lib.PENDING).any()
    assert (t.children[n:] == tree_lib.UNEXPANDED).all()

    pairs = set()
    for i in range(1, n):
        p, a = int(t.parent[i]), int(t.action[i])
        assert 0 <= p < i
        assert t.children[p, a] == i
        assert t.action_valid[p, a]
        assert t.depth[i] == t.depth[p] + 1
        assert (p, a) not in pairs  # expansions are distinct (node, action) pairs
        pairs.add((p, a))
        # Fully expand before expanding children: every child of the
        # grandparent is older than any grandchild.
        if t.depth[i] >= 2:
            gp = int(t.parent[p])
            assert i > t.children[gp].max()
    for i in range(n):
        kids = [int(c) for c in t.children[i] if c >= 0]
        for c in t.children[i]:
            assert c == tree_lib.UNEXPANDED or 0 < c < n
        own = 0 if i == 0 else 1  # the iteration that created the node
        assert t.visit_count[i] == own + sum(t.visit_count[c] for c in kids)
        if kids:
            assert t.value_upper[i] >= max(t.value_upper[c] for c in kids)
            assert t.value_lower[i] <= min(t.value_lower[c] for c in kids)
        if i > 0:
            assert t.value_upper[i] >= t.reward[i]  # g_max includes g(x_leaf)
            assert t.value_lower[i] <= t.value_upper[i]
        assert t.open_subtree[i] == recompute_open(t, i)
        if no_rollout:
            # Returns are the leaves' own rewards: the bounds are the extreme
            # rewards of the subtree, the sum is the subtree's reward sum.
            sub = subtree(t, i)
            rewards = [t.reward[j] for j in sub if j != 0]
            if rewards:
                assert t.value_upper[i] == max(rewards)
                assert t.value_lower[i] == min(rewards)
                np.testing.assert_allclose(t.return_sum[i], sum(rewards), rtol=1e-5)
    if created:
        assert t.value_upper[0] == max(t.value_upper[c] for c in t.children[0] if c >= 0)
    assert out.best_reward == max(float(t.reward[0]), float(t.value_upper[0]))
    # At most K new nodes per wave.
    waves = collections.Counter(int(w) for w in t.created_in_wave[1:n])
    assert max(waves.values(), default=0) <= num_leaves
    assert int(out.num_waves) >= math.ceil(iterations / num_leaves)

    if grid:
        # Validity against a numpy transcription of the grid model: masked
        # actions are never valid in the tree, no child exists where ``step``
        # is invalid, no tree state is invalid, children hold step's state.
        for i in range(n):
            mask, valid, nxt = grid_transitions_np(t.states.pos[i])
            assert not (t.action_valid[i] & ~mask).any()
            assert not ((t.children[i] >= 0) & ~valid).any()
            assert not (OBSTACLES[t.states.pos[i][0], t.states.pos[i][1]])
            for a in np.flatnonzero(t.children[i] >= 0):
                np.testing.assert_array_equal(t.states.pos[t.children[i, a]], nxt[a])
    return t


def subtree(t, i):
    out = [i]
    for c in t.children[i]:
        if c >= 0:
            out += subtree(t, int(c))
    return out


# ---------------------------------------------------------------------------
# Eq. (10) on a hand-built node
# ---------------------------------------------------------------------------


def hand_built_tree(parent_bounds=(-1.0, -5.0), child_visits=(5, 3, 2)):
    """Root with N=10 and children at actions 0, 1, 2 (action 3 has none)."""
    t = tree_lib.init_tree(jnp.zeros(()), jnp.float32(-6.0), jnp.ones(4, bool), capacity=5)
    upper, lower = parent_bounds
    return t.replace(
        num_nodes=jnp.int32(4),
        visit_count=jnp.array([10, *child_visits, 0], jnp.int32),
        value_upper=jnp.array([upper, -1.0, -2.0, -4.0, -jnp.inf], jnp.float32),
        value_lower=jnp.array([lower, -5.0, -2.0, -4.0, jnp.inf], jnp.float32),
        return_sum=jnp.array([0.0, -20.0, -6.0, -8.0, 0.0], jnp.float32),
        children=t.children.at[0, :3].set(jnp.array([1, 2, 3])),
        parent=t.parent.at[1:4].set(0),
        open_subtree=jnp.array([True, True, True, True, False]),
    )


@jit
def eq10_probe(t, virtual):
    """Everything the Eq. (10) tests look at, in one compiled function."""
    closed = t.replace(open_subtree=t.open_subtree.at[1].set(False))
    return dict(
        scores=mcts.tree_policy_scores(t, 0, C)[0],
        exists=mcts.tree_policy_scores(t, 0, C)[1],
        selected=mcts.select_child(t, 0, C),
        avg_scores=mcts.tree_policy_scores(t, 0, C, mcts.mean_exploitation)[0],
        avg_selected=mcts.select_child(t, 0, C, mcts.mean_exploitation),
        virtual_scores=mcts.tree_policy_scores(t, 0, C, virtual_visits=virtual)[0],
        virtual_selected=mcts.select_child(t, 0, C, virtual_visits=virtual),
        closed_selected=mcts.select_child(closed, 0, C),
        q=mcts.root_exploitation(t, mcts.max_exploitation)[0],
        greedy_max=mcts.greedy_action(t, mcts.max_exploitation),
        greedy_avg=mcts.greedy_action(t, mcts.mean_exploitation),
    )


NO_VIRTUAL = jnp.zeros(5, jnp.int32)


def test_eq10_scores_and_selection():
    # Virtual visits: root +3, the node of a0 +3.
    r = eq10_probe(hand_built_tree(), NO_VIRTUAL)
    rv = eq10_probe(hand_built_tree(), jnp.array([3, 3, 0, 0, 0], jnp.int32))
    # Width V_upper - V_lower = -1 - (-5) = 4;  C sqrt(2 ln N / n) = sqrt(ln 10 / n).
    #   a0: (-1+5)/4 = 1.00 + sqrt(2.302585/5) = 0.678615 -> 1.678615
    #   a1: (-2+5)/4 = 0.75 + sqrt(2.302585/3) = 0.876087 -> 1.626087
    #   a2: (-4+5)/4 = 0.25 + sqrt(2.302585/2) = 1.072983 -> 1.322983
    np.testing.assert_allclose(r["scores"][:3], [1.678615, 1.626087, 1.322983], rtol=1e-5)
    np.testing.assert_array_equal(r["exists"], [True, True, True, False])
    assert r["selected"] == 1  # node of action 0

    # Ours-avg: means -4, -2, -4 -> exploitation 0.25, 0.75, 0.25; a1 wins.
    np.testing.assert_allclose(r["avg_scores"][:3], [0.928615, 1.626087, 1.322983], rtol=1e-5)
    assert r["avg_selected"] == 2

    # Virtual visits count in the exploration term only:
    #   ln 13 = 2.564949; a0: 1 + sqrt(2.564949/8) = 1.566234;
    #   a1: 0.75 + sqrt(2.564949/3) = 1.674651; a2: 0.25 + sqrt(2.564949/2) = 1.382464.
    np.testing.assert_allclose(rv["virtual_scores"][:3], [1.566234, 1.674651, 1.382464], rtol=1e-5)
    assert rv["virtual_selected"] == 2

    # A closed child is skipped even if it scores best.
    assert r["closed_selected"] == 2

    # Greedy root action and Q(A): highest V_upper (resp. mean); 0 for the missing child.
    np.testing.assert_allclose(r["q"], [1.0, 0.75, 0.25, 0.0])
    assert r["greedy_max"] == 0
    assert r["greedy_avg"] == 1


def test_eq10_zero_width_denominator():
    # V_upper(x) == V_lower(x): exploitation is defined as 1 for every child,
    # so the exploration term alone decides: the least visited child (a2).
    r = eq10_probe(hand_built_tree(parent_bounds=(-3.0, -3.0)), NO_VIRTUAL)
    assert np.isfinite(np.asarray(r["scores"])).all()
    np.testing.assert_allclose(
        r["scores"][:3], 1.0 + np.sqrt(np.log(10.0) / np.array([5, 3, 2])), rtol=1e-5
    )
    assert r["selected"] == 3
    np.testing.assert_allclose(r["q"], [1.0, 1.0, 1.0, 0.0])
    # Exact ties go to the lowest action index (selection and greedy action).
    tie = eq10_probe(hand_built_tree(parent_bounds=(-3.0, -3.0), child_visits=(3, 3, 3)), NO_VIRTUAL)
    assert tie["selected"] == 1
    assert tie["greedy_max"] == 0
    # Unvisited node (V_upper = -inf, V_lower = +inf): no NaN either.
    empty = hand_built_tree(parent_bounds=(-jnp.inf, jnp.inf))
    assert np.isfinite(np.asarray(eq10_probe(empty, NO_VIRTUAL)["scores"])).all()


# ---------------------------------------------------------------------------
# Hand-computed trees: backup, Eq. (8)-(9)
# ---------------------------------------------------------------------------


@jit
def chain_backups():
    """Hand-built chain root(0) -> 1 -> 2 plus a sibling 3 of node 1."""
    t = tree_lib.init_tree(jnp.zeros(()), jnp.float32(-10.0), jnp.ones(2, bool), capacity=4)
    t = t.replace(
        num_nodes=jnp.int32(4),
        parent=jnp.array([-1, 0, 1, 0], jnp.int32),
        children=jnp.array([[1, 3], [2, -1], [-1, -1], [-1, -1]], jnp.int32),
    )
    t1 = tree_lib.backup_leaf(t, 1, -6.0)
    t2 = tree_lib.backup_leaf(t1, 2, -3.0)
    t3 = tree_lib.backup_leaf(t2, 3, -8.0)
    t4 = tree_lib.backup_leaf(t3, 2, -7.0)
    # The same four returns as one batched backup.
    paths = jnp.stack([tree_lib.path_mask(t, n) for n in (1, 2, 3, 2)])
    batched = tree_lib.backup(t, paths, jnp.array([-6.0, -3.0, -8.0, -7.0]), jnp.zeros(4, bool))
    return t4, batched


def test_backup_eq8_eq9_on_hand_built_tree():
    sequential, batched = chain_backups()
    # Returns -6 (leaf 1), -3 (leaf 2), -8 (leaf 3), -7 (leaf 2):
    #   root: all four         -> N 4, V_upper -3, V_lower -8, sum -24
    #   node 1: -6, -3, -7     -> N 3, V_upper -3, V_lower -7, sum -16
    #   node 2: -3, -7         -> N 2, V_upper -3, V_lower -7, sum -10
    #   node 3: -8             -> N 1, V_upper -8, V_lower -8, sum -8
    for t in (sequential, batched):
        np.testing.assert_array_equal(t.visit_count, [4, 3, 2, 1])
        np.testing.assert_array_equal(t.value_upper, [-3, -3, -3, -8])
        np.testing.assert_array_equal(t.value_lower, [-8, -7, -7, -8])
        np.testing.assert_array_equal(t.return_sum, [-24, -16, -10, -8])


def test_backup_hand_computed_partial_tree():
    # It 1-2: the root's two actions (either order) -> codes 1 (-5) and 2 (-8).
    # It 3: root width (-5)-(-8) = 3, N = 2:  code 1: 1 + sqrt(ln 2) > code 2: 0 + sqrt(ln 2)
    #       -> expand one action of code 1 (code 3 or 4).
    # It 4: root width (max -2 or -5) ... code 1 scores 1 + sqrt(ln 3 / 2) = 1.74
    #       vs code 2: 0 + sqrt(ln 3) = 1.05 -> expand code 1's other action.
    # Backups with d_max = 0 return the leaf rewards -5, -8, -2, -7:
    expected = {
        0: (4, -2.0, -8.0, -22.0),
        1: (3, -2.0, -7.0, -14.0),
        2: (1, -8.0, -8.0, -8.0),
        3: (1, -2.0, -2.0, -2.0),
        4: (1, -7.0, -7.0, -7.0),
    }
    for seed in range(3):
        out = search_bin_select(jax.random.key(seed), bin_root())
        assert stats_by_code(out) == expected
        assert out.best_reward == -2.0
        assert out.action == 0
        # Root width 6: code 1 (-2+8)/6 = 1, code 2 (-8+8)/6 = 0.
        np.testing.assert_allclose(out.q_values, [1.0, 0.0])
        np.testing.assert_array_equal(out.child_visits, [3, 1])
        assert out.num_iterations == 4 and out.num_invalid_expansions == 0
        check_tree_consistency(out, 1, no_rollout=True)


def test_backup_with_rollouts_takes_max_and_stops_at_invalid_step():
    out = search_bin_rollout(jax.random.key(1), bin_root())
    # Policy always takes action 1 (code -> 2 code + 2), d_max = 2:
    #   code 1 (-9) -> 4 (-3) -> 10 (-6):  g_max = -3 (not the final -6).
    #   code 2 (-4) -> 6 is invalid: the rollout ends, g_max = -4 (the high
    #   rewards of codes 6 and 14 are never counted).
    assert stats_by_code(out) == {
        0: (2, -3.0, -4.0, -7.0),
        1: (1, -3.0, -3.0, -3.0),
        2: (1, -4.0, -4.0, -4.0),
    }
    assert out.best_reward == -3.0
    assert out.action == 0
    check_tree_consistency(out, 1)


def test_invalid_expansion_marks_action_and_spends_iteration():
    for seed in range(3):
        out = search_bin_invalid(jax.random.key(seed), bin_root())
        t = out.tree
        # Root action 1 is invalid: marked, no node, no backup, iteration spent.
        assert out.num_iterations == 3 and out.num_invalid_expansions == 1
        np.testing.assert_array_equal(t.action_valid[0], [True, False])
        np.testing.assert_array_equal(t.children[0], [1, -1])
        # Returns: code 1 (-6) and one of its children (-4).
        stats = stats_by_code(out)
        assert stats[0] == (2, -4.0, -6.0, -10.0)
        assert stats[1] == (2, -4.0, -6.0, -10.0)
        assert out.best_reward == -4.0 and out.action == 0
        np.testing.assert_allclose(out.q_values, [1.0, 0.0])
        np.testing.assert_array_equal(out.child_exists, [True, False])
        check_tree_consistency(out, 1, no_rollout=True)


def test_finite_tree_exhausts_and_avg_differs_from_max():
    # Depth-2 tree, all 6 nodes get expanded, then the root closes (dead ends
    # at depth 2) and the search stops early after 6 of 10 iterations.
    #   code 1: returns -9, -1, -9 -> N 3, V_upper -1, V_lower -9, mean -19/3
    #   code 2: returns -3, -3, -3 -> N 3, V_upper -3, V_lower -3, mean -3
    expected = {
        0: (6, -1.0, -9.0, -28.0),
        1: (3, -1.0, -9.0, -19.0),
        2: (3, -3.0, -3.0, -9.0),
        3: (1, -1.0, -1.0, -1.0),
        4: (1, -9.0, -9.0, -9.0),
        5: (1, -3.0, -3.0, -3.0),
        6: (1, -3.0, -3.0, -3.0),
    }
    out_max = search_bin_finite_max(jax.random.key(0), bin_root())
    out_avg = search_bin_finite_avg(jax.random.key(0), bin_root())
    for out in (out_max, out_avg):
        assert stats_by_code(out) == expected
        assert out.num_iterations == 6 and out.exhausted and not out.no_valid_action
        check_tree_consistency(out, 1, no_rollout=True)
    # max: V_upper -1 > -3 -> action 0; q = ((-1+9)/8, (-3+9)/8).
    assert out_max.action == 0
    np.testing.assert_allclose(out_max.q_values, [1.0, 0.75])
    # avg: mean -3 > -19/3 -> action 1; q = ((-19/3+9)/8, (-3+9)/8).
    assert out_avg.action == 1
    np.testing.assert_allclose(out_avg.q_values, [(9 - 19 / 3) / 8, 0.75], rtol=1e-6)


def test_root_without_valid_actions_is_reported():
    out = search_bin_finite_max(jax.random.key(0), bin_root(code=3, depth=2))
    assert out.no_valid_action and out.exhausted
    assert out.action == -1
    assert out.num_iterations == 0 and out.num_waves == 0
    assert out.best_reward == -1.0  # g(x0)
    np.testing.assert_array_equal(out.q_values, [0.0, 0.0])
    assert int(out.tree.num_nodes) == 1


# ---------------------------------------------------------------------------
# K = 1 reproduces the sequential reference exactly
# ---------------------------------------------------------------------------


def assert_matches_reference(out, ref):
    t = jax.device_get(out.tree)
    nodes = ref["nodes"]
    assert int(t.num_nodes) == len(nodes)
    for node in nodes:
        i = node.index
        assert int(t.parent[i]) == (node.parent.index if node.parent else -1), i
        assert int(t.action[i]) == node.action, i
        assert int(t.depth[i]) == node.depth
        assert int(t.visit_count[i]) == node.visits, i
        assert t.value_upper[i] == node.upper, i
        assert t.value_lower[i] == node.lower, i
        assert t.return_sum[i] == node.return_sum, i
        assert t.reward[i] == node.reward
        assert bool(t.contact[i]) == node.contact
        assert list(t.action_valid[i]) == node.valid, i
        assert [int(c) for c in t.children[i]] == [c.index if c else -1 for c in node.children], i
        assert bool(t.open_subtree[i]) == node.is_open()
        for leaf, ref_leaf in zip(jax.tree.leaves(t.states), jax.tree.leaves(node.state)):
            np.testing.assert_array_equal(leaf[i], ref_leaf)
    assert int(out.action) == ref["action"]
    assert out.best_reward == ref["best_reward"]
    assert int(out.num_iterations) == ref["num_iterations"]
    assert int(out.num_invalid_expansions) == ref["num_invalid_expansions"]
    assert int(out.num_waves) == ref["num_waves"]
    # XLA may round the normalising division differently by one ulp.
    np.testing.assert_allclose(out.q_values, np.array(ref["q_values"], np.float32), rtol=1e-6)


@pytest.mark.parametrize("index", range(len(GRID_ROOTS)))
def test_k1_matches_sequential_reference(index):
    key = jax.random.key(100 + index)
    out = search_k1(key, GRID_ROOTS[index])
    ref = mcts_reference.reference_search(
        GRID_MODEL, CFG_K1, key, GRID_ROOTS[index], mcts.uniform_rollout_policy
    )
    assert_matches_reference(out, ref)
    # Root 0 neighbours the obstacle (5, 5), root 1 and 2 sit in corners:
    # invalid expansions and a-priori masked actions are both exercised.
    if index == 0:
        assert ref["num_invalid_expansions"] > 0
    else:
        assert not all(ref["nodes"][0].valid)
    check_tree_consistency(out, 1, grid=True)


def test_k1_avg_with_learned_style_policy_matches_reference():
    key = jax.random.key(7)
    root = GRID_ROOTS[1]
    out = search_k1_avg(key, root)
    ref = mcts_reference.reference_search(GRID_MODEL, CFG_K1_AVG, key, root, noisy_heading_policy)
    assert_matches_reference(out, ref)


def test_dynamic_iterations_match_reference_and_stop_as_specified():
    keys = jax.random.split(jax.random.key(3), 2)
    # Root 0: g(x0) = -5, the goal is 4 steps away (reward -1 - 4 * 0.25 = -2,
    # improvement 0.6): improvement >= 0.3 is found in the first n_min = 20
    # iterations -> stop at 20.
    # Root 1: sits on the goal, g(x0) = -1 is the global maximum: no
    # improvement ever -> blocks of 20 up to n_max = 60.
    roots = [grid_root((0, 0), (0, 4)), grid_root((4, 4), (4, 4))]
    out = search_dynamic(keys, stack_states(roots))
    np.testing.assert_array_equal(out.num_iterations, [20, 60])
    assert out.improvement[0] >= 0.3 and out.improvement[1] == 0.0
    for b, root in enumerate(roots):
        single = jax.tree.map(lambda x: x[b], out)
        ref = mcts_reference.reference_search(
            GRID_MODEL, CFG_DYNAMIC, keys[b], root, mcts.uniform_rollout_policy
        )
        assert_matches_reference(single, ref)


# ---------------------------------------------------------------------------
# K > 1: batched leaves
# ---------------------------------------------------------------------------


def test_k4_without_rollouts_is_consistent():
    # 62 is not a multiple of K = 4: the last wave runs 2 slots.
    for i, root in enumerate(GRID_ROOTS):
        out = search_k4(jax.random.key(i), root)
        assert out.num_iterations == CFG_K4_NO_ROLLOUT.max_iterations
        check_tree_consistency(out, 4, grid=True, no_rollout=True)


def test_k8_is_consistent_and_uses_full_waves():
    for i, root in enumerate(GRID_ROOTS):
        out = search_k8(jax.random.key(10 + i), root)
        assert out.num_iterations == CFG_K8.max_iterations  # n_max leaves whatever K
        t = check_tree_consistency(out, 8, grid=True)
        # The first wave claims min(K, #valid root actions) distinct root
        # actions at once (some may turn out invalid); the rest is masked.
        first = [j for j in range(1, int(t.num_nodes)) if t.created_in_wave[j] == 0]
        assert all(t.parent[j] == 0 for j in first)
        mask = np.asarray(grid_action_mask(root))
        found_invalid = int(np.sum(mask & ~np.asarray(t.action_valid[0])))
        assert len(first) + found_invalid == min(8, int(mask.sum()))
        # Virtual loss keeps most waves full (only few slots are masked).
        assert int(out.num_waves) <= math.ceil(CFG_K8.max_iterations / 8) + 3


BATCH_ROOTS = GRID_ROOTS + [grid_root((1, 7), (7, 1)), grid_root((3, 5), (5, 3), heading=2)]


def test_deterministic_vmappable_and_no_retrace():
    keys = jax.random.split(jax.random.key(42), len(BATCH_ROOTS))
    singles = [search_k8(k, r) for k, r in zip(keys, BATCH_ROOTS)]
    again = search_k8(keys[0], BATCH_ROOTS[0])
    jax.tree.map(np.testing.assert_array_equal, singles[0], again)

    batch = search_k8_batch(keys, stack_states(BATCH_ROOTS))
    for b, single in enumerate(singles):
        jax.tree.map(lambda x, y: np.testing.assert_array_equal(x[b], y), batch, single)
    # Different roots give different searches.
    assert not np.array_equal(batch.tree.states.pos[0], batch.tree.states.pos[1])

    # New states / keys of the same shape do not retrace.
    for seed in range(3):
        new_keys = jax.random.split(jax.random.key(seed), len(BATCH_ROOTS))
        moved = stack_states([grid_root((seed, 1), (7, seed + 2)) for _ in BATCH_ROOTS])
        search_k8(new_keys[0], grid_root((seed, 2), (8, 8)))
        search_k8_batch(new_keys, moved)
    assert TRACES["k8"] == 1 and TRACES["k8_batch"] == 1


def test_greedy_action_points_toward_goal():
    # Goals 2-3 steps away, within the search horizon; the step cost makes
    # the straight path strictly best (e.g. a rotation first costs 0.25).
    starts_goals = [((4, 4), (6, 4)), ((4, 4), (4, 2)), ((4, 4), (2, 4)), ((4, 3), (4, 6)), ((6, 6), (8, 8))]
    assert len(starts_goals) == len(BATCH_ROOTS)  # same shapes: no recompilation
    roots = stack_states([grid_root(s, g) for s, g in starts_goals])
    out = search_k8_batch(jax.random.split(jax.random.key(5), len(starts_goals)), roots)
    for (start, goal), action in zip(starts_goals, np.asarray(out.action)):
        direction = np.array(goal) - np.array(start)
        assert DIRS[action] @ direction > 0, (start, goal, action)  # not a rotation either
    # The goal itself was found: reward -1 - 0.25 per step of the straight path.
    np.testing.assert_array_equal(out.best_reward, [-1.5, -1.5, -1.5, -1.75, -1.5])


# ---------------------------------------------------------------------------
# The physics is called only in K-wide vmapped batches (host-callback model)
# ---------------------------------------------------------------------------

CALLBACK_BATCHES: list[tuple[int, ...]] = []


def _grid_step_host(pos, heading, goal, steps, action):
    """numpy grid step on any batch shape; records the batch it was given."""
    CALLBACK_BATCHES.append(action.shape)
    nxt = pos + DIRS[action]
    inside = np.all((nxt >= 0) & (nxt < GRID), axis=-1)
    clipped = np.clip(nxt, 0, GRID - 1)
    valid = inside & ~OBSTACLES[clipped[..., 0], clipped[..., 1]]
    turn = np.where(action == 8, 1, np.where(action == 9, -1, 0))
    return clipped.astype(np.int32), ((heading + turn) % 8).astype(np.int32), valid


def grid_step_callback(s, a):
    """Like ``grid_step`` but through ``jax.pure_callback`` (as MuJoCo will be)."""
    shapes = (
        jax.ShapeDtypeStruct((2,), jnp.int32),
        jax.ShapeDtypeStruct((), jnp.int32),
        jax.ShapeDtypeStruct((), jnp.bool_),
    )
    pos, heading, valid = jax.pure_callback(
        _grid_step_host, shapes, s.pos, s.heading, s.goal, s.steps, a, vmap_method="broadcast_all"
    )
    new = GridState(pos=pos, heading=heading, goal=s.goal, steps=s.steps + 1)
    return Transition(state=new, reward=grid_reward(new), contact=jnp.bool_(False), valid=valid)


CALLBACK_MODEL = SearchModel(10, grid_step_callback, grid_reward, grid_action_mask)
CFG_CALLBACK = MCTSConfig(max_iterations=12, num_leaves=4, rollout_depth=2)
search_callback = jit(functools.partial(mcts.search, CALLBACK_MODEL, CFG_CALLBACK))
search_callback_batch = jit(jax.vmap(functools.partial(mcts.search, CALLBACK_MODEL, CFG_CALLBACK)))


def test_physics_is_called_in_k_wide_batches_only():
    CALLBACK_BATCHES.clear()
    out = search_callback(jax.random.key(0), GRID_ROOTS[0])
    assert out.num_iterations == 12
    # Per wave: one expansion batch + d_max rollout batches, each K = 4 wide.
    assert set(CALLBACK_BATCHES) == {(4,)}
    assert len(CALLBACK_BATCHES) == int(out.num_waves) * (1 + CFG_CALLBACK.rollout_depth)
    check_tree_consistency(out, 4, grid=True)

    CALLBACK_BATCHES.clear()
    roots = stack_states(GRID_ROOTS)
    batch = search_callback_batch(jax.random.split(jax.random.key(0), 3), roots)
    # Vmapped over 3 trials: still one call per wave step, now [trials, K].
    assert set(CALLBACK_BATCHES) == {(3, 4)}
    np.testing.assert_array_equal(batch.num_iterations, [12, 12, 12])


# ---------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(max_iterations=0), "max_iterations"),
        (dict(max_iterations=10, min_iterations=0), "min_iterations"),
        (dict(max_iterations=10, min_iterations=20), "min_iterations"),
        (dict(max_iterations=10, num_leaves=11), "num_leaves"),
        (dict(max_iterations=10, min_iterations=4, num_leaves=5), "num_leaves"),
        (dict(num_leaves=0), "num_leaves"),
        (dict(rollout_depth=-1), "rollout_depth"),
        (dict(max_iterations=10.0), "max_iterations"),
        (dict(exploration=float("nan")), "exploration"),
        (dict(improvement_threshold=float("inf")), "improvement_threshold"),
        (dict(variant="median"), "variant"),
    ],
)
def test_config_validation(kwargs, field):
    with pytest.raises(ValueError, match=field):
        MCTSConfig(**kwargs)


def test_config_defaults_and_pluggable_variant():
    cfg = MCTSConfig(max_iterations=50)
    assert cfg.block_iterations == 50 and cfg.capacity == 51
    # A fixed budget stays fixed under dataclasses.replace (min_iterations stays unset).
    assert dataclasses.replace(cfg, max_iterations=10).block_iterations == 10
    assert cfg.exploration == pytest.approx(1 / math.sqrt(2))
    hash(cfg)

    def optimistic(tree, node, kids):
        return mcts.normalize_by_node_bounds(tree.value_upper[kids], tree, node) ** 2

    assert MCTSConfig(variant=optimistic).exploitation_fn is optimistic
    t = hand_built_tree()
    np.testing.assert_allclose(
        mcts.root_exploitation(t, optimistic)[0], [1.0, 0.5625, 0.0625, 0.0]
    )
