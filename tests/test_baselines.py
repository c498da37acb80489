"""The baselines of Sec. VI-B against exact oracles.

On the binary toy model of test_mcts (2 actions, tabulated rewards) every answer can be
enumerated by hand; on the real physics, Greedy-one-step is checked against the pushes
simulated one by one. Each jitted planner is built once at module level.
"""

from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pushsort_jax as P
from pushsort_jax import baselines as B
from pushsort_jax import engines, episode as E, mcts

from conftest import aimed_scene
from test_mcts import always_action_1, bin_root, binary_model, binary_tables

KEYS = jax.random.split(jax.random.key(0), 32)

# Max-along-the-rollout favours the first step (code 1: reward 0); the best *final* state
# after two actions is code 5 (= actions 1, 0) with -3. Code 4 is invalid.
REWARDS = {0: -10, 1: 0, 2: -9.5, 3: -9, 4: -9, 5: -3, 6: -8}
DEPTH = 2  # every model of this module: two actions deep
TABLES = binary_tables(REWARDS, invalid=(4,), max_depth=DEPTH)
ROOT = bin_root()


def plan_fn(planner, policy=mcts.uniform_rollout_policy):
    """``(keys [B], memory, tables=TABLES) -> vmapped plan`` on the binary model of ``tables``
    (`binary_tables`): the tables are traced, so one program serves every model of the module."""
    def plan(key, memory, tables):
        return planner.plan(binary_model(*tables, max_depth=DEPTH), key, ROOT, memory, policy)

    jitted = jax.jit(jax.vmap(plan, in_axes=(0, None, None)))
    return lambda keys, memory, tables=TABLES: jitted(keys, memory, tables)


def paths(depth):
    """Every action sequence of the binary model, with its visited codes and validity."""
    for actions in itertools.product((0, 1), repeat=depth):
        code, codes, ok = 0, [], True
        for a in actions:
            code = 2 * code + 1 + a
            ok = ok and code != 4
            codes.append(code)
        yield actions, codes, ok


# -- Greedy-one-step ---------------------------------------------------------------------

ONE_STEP = plan_fn(B.GreedyOneStep())
TIES = binary_tables({0: -10, 1: -5, 2: -5}, max_depth=DEPTH)


def test_greedy_one_step_takes_the_best_single_push():
    plan, _ = ONE_STEP(KEYS, ())
    assert np.all(np.asarray(plan.action) == 0)  # code 1 (0) beats code 2 (-9.5)
    np.testing.assert_allclose(plan.best_reward, 0.0)
    np.testing.assert_allclose(plan.improvement, 1.0)  # (0 - (-10)) / 10
    np.testing.assert_allclose(plan.q_values[0], [1.0, 0.0])


def test_greedy_one_step_breaks_ties_at_random():
    plan, _ = ONE_STEP(KEYS, (), TIES)
    assert set(np.asarray(plan.action).tolist()) == {0, 1}


# -- Greedy-rollout -----------------------------------------------------------------------

ROLLOUT = plan_fn(B.GreedyRollout(num_rollouts=64, rollout_depth=2, num_leaves=8))


def test_greedy_rollout_executes_the_first_action_of_the_best_rollout():
    # Oracle: the best max-reward-along-the-rollout over every valid prefix of every path.
    best = {}
    for actions, codes, _ in paths(2):
        seen = []
        for c in codes:
            if c == 4:
                break
            seen.append(REWARDS[c])
        if seen:
            best[actions[0]] = max(best.get(actions[0], -np.inf), max(seen))
    plan, _ = ROLLOUT(KEYS, ())
    assert np.all(np.asarray(plan.action) == max(best, key=best.get))  # action 0, via code 1
    np.testing.assert_allclose(plan.best_reward, max(best.values()))
    assert np.all(np.asarray(plan.num_iterations) == 64)


def test_greedy_rollout_validates_its_fields():
    with pytest.raises(ValueError, match="num_rollouts"):
        B.GreedyRollout(num_rollouts=0)
    with pytest.raises(ValueError, match="num_leaves"):
        B.GreedyRollout(num_rollouts=4, num_leaves=8)


# -- Iterated local search and its meta-algorithm ------------------------------------------

ILS = B.IteratedLocalSearch(num_iterations=64, depth=2, num_leaves=8)
ILS_PLAN = plan_fn(ILS)


def test_ils_finds_the_trajectory_with_the_best_final_state():
    finals = {a: REWARDS[c[-1]] for a, c, ok in paths(2) if ok}
    best_actions = max(finals, key=finals.get)  # (1, 0): code 5, -3
    plan, (rest, remaining) = ILS_PLAN(KEYS, ILS.init_memory(ROOT, 2))
    assert np.all(np.asarray(plan.action) == best_actions[0])
    np.testing.assert_allclose(plan.best_reward, finals[best_actions])
    # The memory holds the rest of the kept trajectory.
    assert np.all(np.asarray(remaining) == 1)
    assert np.all(np.asarray(rest)[:, 0] == best_actions[1])


def test_ils_meta_algorithm_keeps_the_old_trajectory_unless_the_new_is_better():
    # Old trajectory (0, 1) ends in code 4: invalid, so the new one is taken.
    plan, _ = ILS_PLAN(KEYS, (jnp.array([0, 1], jnp.int32), jnp.int32(2)))
    assert np.all(np.asarray(plan.action) == 1)
    # Old trajectory (0, 0) ends in code 3 (-9): worse than the new (-3), so switch.
    plan, _ = ILS_PLAN(KEYS, (jnp.array([0, 0], jnp.int32), jnp.int32(2)))
    assert np.all(np.asarray(plan.action) == 1)


TIE_TABLES = binary_tables({**REWARDS, 3: -3}, invalid=(4,), max_depth=DEPTH)


def test_ils_meta_algorithm_keeps_an_equally_good_old_trajectory():
    # (0, 0) -> code 3 is now as good as (1, 0) -> code 5: "switch only if better" keeps it.
    plan, (rest, remaining) = ILS_PLAN(KEYS, (jnp.array([0, 0], jnp.int32), jnp.int32(2)), TIE_TABLES)
    assert np.all(np.asarray(plan.action) == 0)
    np.testing.assert_allclose(plan.best_reward, -3.0)
    assert np.all(np.asarray(remaining) == 1)


# -- Greedy-policy ------------------------------------------------------------------------

GREEDY_POLICY = plan_fn(B.GreedyPolicy(), policy=always_action_1)


def test_greedy_policy_takes_the_policy_argmax_without_look_ahead():
    plan, _ = GREEDY_POLICY(KEYS, ())
    assert np.all(np.asarray(plan.action) == 1)
    np.testing.assert_allclose(plan.best_reward, plan.root_reward)
    assert not E.PlannerConfig(planner=B.GreedyPolicy()).trap_test


# -- The closed loop on the real physics ---------------------------------------------------


def test_the_trap_test_is_off_by_default_for_every_planner_and_on_when_asked():
    for planner in (B.GreedyOneStep(), B.IteratedLocalSearch(), B.GreedyRollout(), mcts.MCTSConfig()):
        assert not E.PlannerConfig(planner=planner).trap_test
        assert E.PlannerConfig(planner=planner, use_trap_test=True).trap_test
    with pytest.raises(ValueError, match="use_trap_test"):
        E.PlannerConfig(use_trap_test=None)
    with pytest.raises(ValueError, match="planner"):
        E.PlannerConfig(planner="Ours")


def test_paper_methods_are_table_one_columns():
    assert list(B.paper_methods()) == ["Greedy-one-step", "Greedy-rollout", "MCTS-no-rollout", "ILS-3", "ILS-6",
                                       "Ours-avg", "Ours", "Greedy-policy"]
    assert B.paper_methods()["MCTS-no-rollout"].rollout_depth == 0
    assert B.paper_methods()["ILS-6"].depth == 6


_, C_PUSH = engines.resolve_engine("mujoco")
SPEC = aimed_scene(3, num_objects=6)
WORLD = P.make_world(SPEC)
PROBLEM = E.Problem(world=WORLD, num_classes=2, eps=SPEC.eps, plan_push=C_PUSH)
ARRAYS = P.scene_arrays(SPEC)
STATE = P.initial_state(SPEC)


def test_greedy_one_step_episode_matches_pushes_simulated_one_by_one():
    config = E.PlannerConfig(planner=B.GreedyOneStep(), max_steps=2)
    out = jax.jit(functools.partial(E.run_episode, PROBLEM, config))(ARRAYS, STATE, jax.random.key(1))
    push = jax.jit(functools.partial(C_PUSH, WORLD, ARRAYS))
    g = jax.jit(functools.partial(E.reward, WORLD, ARRAYS, num_classes=2, lam=config.lam))  # one program, 10 calls
    mask = np.asarray(P.action_mask(WORLD, ARRAYS, STATE))
    oracle = []
    for a in range(P.NUM_ACTIONS):
        nxt, info = push(STATE, jnp.int32(a))
        if mask[a] and bool(info.valid):
            oracle.append(float(g(nxt)))
    assert int(out.step) >= 1
    np.testing.assert_allclose(float(out.rewards[1]), max(oracle), rtol=1e-6)
    np.testing.assert_allclose(float(out.best_rewards[0]), max(oracle), rtol=1e-6)
