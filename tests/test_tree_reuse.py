"""Tree reuse (the paper's future work, Sec. VII): `tree.reroot` and `MCTSConfig(reuse_tree=True)`.

Oracles: the subtree of a searched binary tree, read off node by node in plain Python; a
continued search must add exactly its own iterations on top of the reused statistics.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

import pushsort_jax as P
from pushsort_jax import engines, episode as E, mcts
from pushsort_jax import tree as tree_lib
from pushsort_jax.mcts import MCTSConfig

from conftest import aimed_scene
from test_mcts import bin_root, make_binary_model

MODEL = make_binary_model({0: -10, 1: -6, 2: -7, 3: -4, 4: -5, 5: -2, 6: -8}, max_depth=4)
CONFIG = MCTSConfig(max_iterations=12, num_leaves=1, rollout_depth=1, reuse_tree=True)
SEARCH = jax.jit(functools.partial(mcts.search, MODEL, CONFIG))
REROOT = jax.jit(tree_lib.reroot, static_argnums=2)
KEY = jax.random.key(3)


def nodes(tree):
    """{code: (parent code, N, V_upper, V_lower, depth, children codes)} of the used rows."""
    t = jax.device_get(tree)
    code = t.states.code
    out = {}
    for i in range(int(t.num_nodes)):
        kids = tuple(int(code[c]) if c >= 0 else None for c in t.children[i])
        parent = int(code[t.parent[i]]) if t.parent[i] >= 0 else None
        out[int(code[i])] = (parent, int(t.visit_count[i]), float(t.value_upper[i]), float(t.value_lower[i]),
                             int(t.depth[i]), kids)
    return out


def descendants(table, root):
    keep = {root}
    for code in sorted(table):  # a binary-tree code is larger than its parent's
        if table[code][0] in keep:
            keep.add(code)
    return keep


def test_reroot_keeps_exactly_the_subtree_with_its_statistics():
    out = SEARCH(KEY, bin_root())
    full = nodes(out.tree)
    child = int(out.tree.children[0, 0])
    child_code = int(out.tree.states.code[child])
    sub = REROOT(out.tree, child, CONFIG.max_iterations)
    got = nodes(sub)
    assert set(got) == descendants(full, child_code)
    for code, (parent, n, hi, lo, depth, kids) in got.items():
        fparent, fn, fhi, flo, fdepth, fkids = full[code]
        assert (n, hi, lo, kids) == (fn, fhi, flo, fkids)
        assert parent == (None if code == child_code else fparent)
        assert depth == fdepth - full[child_code][4]
    t = jax.device_get(sub)
    assert t.parent[0] == tree_lib.NO_NODE and not t.contact[0]
    # Parents precede children, unused rows hold the new root's state.
    used = int(t.num_nodes)
    assert np.all(t.parent[1:used] < np.arange(1, used))
    assert np.all(t.states.code[used:] == child_code)


def test_reroot_truncates_to_max_nodes_and_reopens_dropped_actions():
    out = SEARCH(KEY, bin_root())
    child = int(out.tree.children[0, 0])
    size = int(REROOT(out.tree, child, CONFIG.max_iterations).num_nodes)
    assert size >= 3
    small = jax.device_get(REROOT(out.tree, child, 2))
    assert int(small.num_nodes) == 2
    # The dropped nodes' actions are untried again, so the small tree is open.
    assert small.open_subtree[0]
    assert np.sum(small.children[:2] >= 0) == 1


def test_a_reused_search_adds_its_own_iterations_to_the_subtree():
    out = SEARCH(KEY, bin_root())
    a = int(out.action)
    child = int(out.tree.children[0, a])
    sub = REROOT(out.tree, child, CONFIG.max_iterations)
    state = jax.tree.map(lambda x: x[0], sub.states)
    again = jax.jit(functools.partial(mcts.search, MODEL, CONFIG))(jax.random.key(4), state, tree=sub)
    before = int(sub.visit_count[0])
    assert before > 0
    assert int(again.tree.visit_count[0]) == before + int(again.num_iterations) - int(again.num_invalid_expansions)
    assert int(again.tree.num_nodes) == int(sub.num_nodes) + int(again.num_iterations) - int(again.num_invalid_expansions)
    # g_hat already knows the subtree's best return.
    assert float(again.best_reward) >= float(sub.value_upper[0])


_, C_PUSH = engines.resolve_engine("mujoco")
SPEC = aimed_scene(5, num_objects=6)
WORLD = P.make_world(SPEC)
PROBLEM = E.Problem(world=WORLD, num_classes=2, eps=SPEC.eps, plan_push=C_PUSH)


def test_in_a_deterministic_closed_loop_the_executed_child_is_found_again():
    config = E.PlannerConfig(planner=MCTSConfig(max_iterations=16, num_leaves=8, rollout_depth=1, reuse_tree=True),
                             max_steps=3, use_trap_test=False)
    out = jax.jit(functools.partial(E.run_episode, PROBLEM, config))(P.scene_arrays(SPEC), P.initial_state(SPEC),
                                                                    jax.random.key(0))
    kept, has_tree = out.memory
    assert int(out.step) >= 2 and bool(has_tree)
    # The subtree kept after the last action is rooted at exactly the observed state.
    root = jax.tree.map(lambda x: x[0], kept.states)
    np.testing.assert_array_equal(root.object_poses, out.state.object_poses)
    np.testing.assert_array_equal(root.pusher_pose, out.state.pusher_pose)
    assert int(kept.visit_count[0]) > 0
