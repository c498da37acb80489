"""Root-parallel MCTS (`mcts.RootParallelMCTS`, the paper's "8 threads" read as 8 trees).

Oracles: one tree is `mcts.search` itself (with the key ``split(key, 1)[0]``), field for field;
T trees merge as an independent numpy transcription of the rule says (g_hat the largest of the
trees', each root action's V_upper the largest and its visits the sum, a* the greedy action
on those), computed from the same T searches run one by one. On test_mcts's grid model; one
compiled program per planner.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pushsort_jax import mcts
from pushsort_jax.mcts import MCTSConfig, RootParallelMCTS

from test_mcts import GRID_MODEL, GRID_ROOTS

SEARCH = MCTSConfig(max_iterations=40, num_leaves=4, rollout_depth=2)


def _plan(planner):
    return jax.jit(lambda key, state: planner.plan(GRID_MODEL, key, state, (), mcts.uniform_rollout_policy)[0])


PLAN_1 = _plan(RootParallelMCTS(SEARCH, num_trees=1))
PLAN_4 = _plan(RootParallelMCTS(SEARCH, num_trees=4))
ONE_SEARCH = jax.jit(functools.partial(mcts.search, GRID_MODEL, SEARCH))


@pytest.mark.parametrize("index", range(len(GRID_ROOTS)))
def test_one_tree_is_the_search_itself(index):
    key = jax.random.key(7 + index)
    merged = PLAN_1(key, GRID_ROOTS[index])
    single = ONE_SEARCH(jax.random.split(key, 1)[0], GRID_ROOTS[index]).plan()
    for field in ("action", "best_reward", "root_reward", "improvement", "q_values", "num_iterations",
                  "no_valid_action"):
        np.testing.assert_array_equal(np.asarray(getattr(merged, field)), np.asarray(getattr(single, field)), err_msg=field)


@pytest.mark.parametrize("index", range(len(GRID_ROOTS)))
def test_four_trees_merge_at_the_root(index):
    key = jax.random.key(11 + index)
    state = GRID_ROOTS[index]
    merged = PLAN_4(key, state)
    outs = [ONE_SEARCH(k, state) for k in jax.random.split(key, 4)]
    # The oracle, in numpy, from the four trees' root children.
    upper = np.full((4, 10), -np.inf)
    visits = np.zeros((4, 10), int)
    for t, out in enumerate(outs):
        kids = np.asarray(out.tree.children[0])
        for a in range(10):
            if kids[a] >= 0:
                upper[t, a] = float(out.tree.value_upper[kids[a]])
                visits[t, a] = int(out.tree.visit_count[kids[a]])
    best_upper = upper.max(axis=0)
    total = visits.sum(axis=0)
    exists = np.isfinite(best_upper)
    top = best_upper[exists].max()
    candidates = [a for a in range(10) if exists[a] and best_upper[a] == top]
    expected_action = max(candidates, key=lambda a: (total[a], -a))
    assert int(merged.action) == expected_action
    assert float(merged.best_reward) == max(float(o.best_reward) for o in outs)
    assert int(merged.num_iterations) == sum(int(o.num_iterations) for o in outs)
    assert float(merged.root_reward) == float(outs[0].root_reward)
    np.testing.assert_allclose(float(merged.improvement),
                               (float(merged.best_reward) - float(merged.root_reward)) / abs(float(merged.root_reward)))
    # More trees never see less: g_hat is at least every single tree's.
    assert all(float(merged.best_reward) >= float(o.best_reward) for o in outs)


@pytest.mark.parametrize("kwargs, field", [
    (dict(num_trees=0), "num_trees"),
    (dict(num_trees=2.0), "num_trees"),
    (dict(search=MCTSConfig(reuse_tree=True)), "search.reuse_tree"),
    (dict(search=MCTSConfig(variant=mcts.max_exploitation)), "search.variant"),
    (dict(search="Ours"), "search"),
])
def test_bad_settings_are_refused_by_name(kwargs, field):
    with pytest.raises(ValueError, match=f"^{field}:"):
        RootParallelMCTS(**kwargs)


def test_memory_check_counts_every_tree():
    import pushsort_jax as P
    from pushsort_jax import scene as S

    state = P.initial_state(S.sample_scene(S.SceneDistribution(num_objects=4, num_classes=2), seed=0))
    search = MCTSConfig(max_iterations=16, num_leaves=4)
    forest = RootParallelMCTS(search, num_trees=3)
    assert forest.check_memory(state, P.NUM_ACTIONS, lanes=2) == search.check_memory(state, P.NUM_ACTIONS, lanes=6)
    assert forest.check_memory(state, P.NUM_ACTIONS) == 3 * search.check_memory(state, P.NUM_ACTIONS)
    # Oracle: the bytes of a tree actually built for this state, three of them.
    import jax
    import jax.numpy as jnp
    from pushsort_jax import tree as tree_lib

    built = tree_lib.init_tree(state, jnp.float32(0.0), jnp.ones(P.NUM_ACTIONS, bool), search.capacity)
    assert forest.check_memory(state, P.NUM_ACTIONS) == 3 * sum(x.nbytes for x in jax.tree.leaves(built))


def test_memory_check_refuses_trees_that_do_not_fit_naming_the_field(monkeypatch):
    import pushsort_jax as P
    from pushsort_jax import scene as S
    from pushsort_jax import tree as tree_lib

    state = P.initial_state(S.sample_scene(S.SceneDistribution(num_objects=4, num_classes=2), seed=0))
    forest = RootParallelMCTS(MCTSConfig(max_iterations=16, num_leaves=4), num_trees=3)
    needed = forest.check_memory(state, P.NUM_ACTIONS)
    monkeypatch.setattr(tree_lib, "free_memory_bytes", lambda device=None: needed - 1)
    with pytest.raises(ValueError, match=r"^search\.max_iterations: max_iterations 16 needs .* x 3 lane\(s\)"):
        forest.check_memory(state, P.NUM_ACTIONS, field="search.max_iterations")
    monkeypatch.setattr(tree_lib, "free_memory_bytes", lambda device=None: needed)
    assert forest.check_memory(state, P.NUM_ACTIONS) == needed  # exactly enough is enough
