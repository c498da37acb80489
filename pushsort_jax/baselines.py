"""The baselines of Sec. VI-B (Table I), as planners of the closed loop of Algorithm 1.

Every planner here satisfies the protocol `mcts.Planner`: a frozen dataclass with
``init_memory`` and ``plan(model, key, state, memory, rollout_policy) -> (Plan, memory)``
for ONE state, so that `episode.run_episode` runs each of them with the same action space,
physics and termination rules as "Ours", batched over trials by the same ``jax.vmap``.
The MCTS-based methods need no code of their own:

=================  =========================================================
Ours               ``mcts.MCTSConfig(max_iterations=500)``
Ours-avg           ``mcts.MCTSConfig(max_iterations=500, variant="avg")``
MCTS-no-rollout    ``mcts.MCTSConfig(max_iterations=500, rollout_depth=0)``
Greedy-one-step    `GreedyOneStep`
Greedy-rollout     `GreedyRollout` (n = 500, d_max = 3)
ILS-3, ILS-6       `IteratedLocalSearch` (n = 500, d_max = 3 or 6)
Greedy-policy      `GreedyPolicy` (with a learned rollout policy)
=================  =========================================================

`paper_methods` maps the paper's column names to these planners.

Like MCTS, every baseline simulates its candidates in waves of ``num_leaves`` lanes (one
vmapped physics batch per step), so K trades latency for nothing else: with
``num_leaves=1`` each is the plain sequential algorithm.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp

from pushsort_jax import mcts as mcts_lib
from pushsort_jax.mcts import Plan, SearchModel, masked_categorical, relative_improvement, where_tree
from pushsort_jax.pytree import check_positive

NEG_INF = -jnp.inf


def _broadcast(state, n: int):
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), state)


def _normalized(scores: jax.Array, ok: jax.Array) -> jax.Array:
    """Scores of the valid actions mapped to [0, 1] (the `Plan.q_values` convention), 0 elsewhere."""
    hi = jnp.max(jnp.where(ok, scores, NEG_INF))
    lo = jnp.min(jnp.where(ok, scores, jnp.inf))
    width = hi - lo
    q = jnp.where(width > 0, (scores - lo) / jnp.where(width > 0, width, 1.0), 1.0)
    return jnp.where(ok, q, 0.0)


def _random_argmax(key: jax.Array, scores: jax.Array, ok: jax.Array) -> jax.Array:
    """An action of maximal score among ``ok``, ties broken uniformly at random (Sec. VI-B)."""
    best = jnp.max(jnp.where(ok, scores, NEG_INF))
    ties = ok & (scores == best)
    return masked_categorical(key, jnp.zeros(scores.shape, jnp.float32), ties)


def _plan(action, best, root, q, iterations, none) -> Plan:
    return Plan(action=jnp.where(none, -1, action).astype(jnp.int32), best_reward=best, root_reward=root,
                improvement=relative_improvement(best, root), q_values=q,
                num_iterations=jnp.asarray(iterations, jnp.int32), no_valid_action=none)


@dataclasses.dataclass(frozen=True)
class GreedyOneStep:
    """Greedy-one-step: execute argmax_a g(Gamma(x, a)) by one-step look-ahead (Sec. VI-B).

    Ties (typically: several actions touch nothing, so g stays put) are broken at random.
    g_hat is the best one-step reward. Keep IsTrapped's improvement test off for it (the
    default of `episode.PlannerConfig`): a single 5 cm push rarely raises g by nu = 5 %, so with
    it the baseline would stop on its first step, while the paper reports 154-step successes
    (Table I). The no-contact rule and the step cap still end it.
    """

    def init_memory(self, state, num_actions: int):
        del state, num_actions
        return ()

    def plan(self, model: SearchModel, key, state, memory, rollout_policy):
        del rollout_policy
        n = model.num_actions
        mask = jnp.asarray(model.action_mask(state), bool)
        transition = jax.vmap(model.step)(_broadcast(state, n), jnp.arange(n, dtype=jnp.int32))
        ok = mask & transition.valid
        action = _random_argmax(key, transition.reward, ok)
        root = jnp.asarray(model.reward(state), jnp.float32)
        best = jnp.maximum(root, jnp.max(jnp.where(ok, transition.reward, NEG_INF)))
        return _plan(action, best, root, _normalized(transition.reward, ok), n, ~jnp.any(ok)), memory


@dataclasses.dataclass(frozen=True)
class GreedyRollout:
    """Greedy-rollout: n random rollouts of depth d_max from x, execute the first action of
    the one that reaches the highest g; random tie-breaks (Sec. VI-B).

    Attributes:
      num_rollouts: n (paper: 500).
      rollout_depth: d_max (paper: 3), the first action included.
      num_leaves: rollouts simulated per wave (one vmapped physics batch per step).
    """

    num_rollouts: int = 500
    rollout_depth: int = 3
    num_leaves: int = 8

    def __post_init__(self):
        check_positive(self, "num_rollouts", "rollout_depth", "num_leaves", integer=True)
        if self.num_leaves > self.num_rollouts:
            raise ValueError(f"num_leaves: {self.num_leaves} exceeds num_rollouts={self.num_rollouts}")

    def init_memory(self, state, num_actions: int):
        del state, num_actions
        return ()

    def plan(self, model: SearchModel, key, state, memory, rollout_policy):
        k, n_actions = self.num_leaves, model.num_actions
        waves = -(-self.num_rollouts // k)
        # The lanes' tails reuse MCTS's truncated rollouts (d_max - 1 steps after the first).
        tail = mcts_lib.MCTSConfig(max_iterations=k, num_leaves=k, rollout_depth=self.rollout_depth - 1)
        mask = jnp.asarray(model.action_mask(state), bool)
        states = _broadcast(state, k)
        first_key, tail_key, tie_key = jax.random.split(key, 3)

        def wave(w, best_per_action):
            keys = jax.random.split(jax.random.fold_in(first_key, w), k)
            first = jax.vmap(masked_categorical, in_axes=(0, None, None))(
                keys, jnp.zeros(n_actions, jnp.float32), mask)
            alive = (w * k + jnp.arange(k)) < self.num_rollouts
            transition = jax.vmap(model.step)(states, first)
            ok = alive & transition.valid
            start = where_tree(ok, transition.state, states)
            g_max = mcts_lib.truncated_rollouts(model, tail, rollout_policy, jax.random.fold_in(tail_key, w), start,
                                                jnp.where(ok, transition.reward, NEG_INF), ok)
            return best_per_action.at[first].max(jnp.where(ok, g_max, NEG_INF))

        best_per_action = jax.lax.fori_loop(0, waves, wave, jnp.full(n_actions, NEG_INF, jnp.float32))
        ok = best_per_action > NEG_INF
        action = _random_argmax(tie_key, best_per_action, ok)
        root = jnp.asarray(model.reward(state), jnp.float32)
        best = jnp.maximum(root, jnp.max(best_per_action))
        return _plan(action, best, root, _normalized(best_per_action, ok), self.num_rollouts, ~jnp.any(ok)), memory


@dataclasses.dataclass(frozen=True)
class IteratedLocalSearch:
    """ILS after Huang et al. [15] with a random rollout policy, in the paper's closed-loop
    meta-algorithm (Sec. VI-B).

    Local search over one trajectory of ``depth`` actions from x: start from random
    rollouts, then repeatedly cut the incumbent at a uniformly random step i, keep its first
    i actions and resample the rest with pi_roll; accept the candidate if its final state
    has a higher g (no problem-specific heuristics, as in the paper). ``num_iterations``
    candidates are simulated, ``num_leaves`` per wave; the best of a wave is accepted if it
    beats the incumbent, which with ``num_leaves=1`` is plain sequential ILS.

    Meta-algorithm: the memory holds the rest of the trajectory being executed. Each step
    re-simulates that rest from the current state and switches to the new ILS trajectory
    only if it is predicted to reach a higher g (a sorted state has a higher g than the
    unsorted ones around it, Sec. V-A); then the first action of the kept trajectory is
    executed. g_hat is the predicted final g of the kept trajectory.

    Attributes:
      num_iterations: n (paper: 500).
      depth: d_max, the trajectory length (paper: ILS-3 and ILS-6).
      num_leaves: candidates simulated per wave.
    """

    num_iterations: int = 500
    depth: int = 3
    num_leaves: int = 8

    def __post_init__(self):
        check_positive(self, "num_iterations", "depth", "num_leaves", integer=True)
        if self.num_leaves > self.num_iterations:
            raise ValueError(f"num_leaves: {self.num_leaves} exceeds num_iterations={self.num_iterations}")

    def init_memory(self, state, num_actions: int):
        """``(actions i32[depth], remaining i32[])``: the rest of the executed trajectory."""
        del state, num_actions
        return (jnp.zeros(self.depth, jnp.int32), jnp.asarray(0, jnp.int32))

    # One lane: simulate ``depth`` steps from ``start``; step t < length uses ``actions[t]``
    # when ``actions`` is given, else a pi_roll sample. Returns actions, states after each
    # step, the final state, and whether every simulated step was valid.
    def _simulate(self, model, rollout_policy, key, start, length, actions=None):
        def body(carry, t):
            s, ok = carry
            run = t < length
            mask = jnp.asarray(model.action_mask(s), bool)
            policy_key, action_key = jax.random.split(jax.random.fold_in(key, t))
            if actions is None:
                a = masked_categorical(action_key, rollout_policy(policy_key, s, mask), mask)
            else:
                a = actions[t]
            transition = model.step(s, a)
            good = transition.valid & mask[a]
            s = where_tree(run & good & ok, transition.state, s)
            return (s, ok & (~run | good)), (a, s)

        (final, ok), (acts, states) = jax.lax.scan(body, (start, jnp.asarray(True)), jnp.arange(self.depth))
        return acts, states, final, ok

    def plan(self, model: SearchModel, key, state, memory, rollout_policy):
        d, k = self.depth, self.num_leaves
        waves = -(-self.num_iterations // k)
        root = jnp.asarray(model.reward(state), jnp.float32)
        ils_key, tie_key = jax.random.split(key)
        lanes = jnp.arange(k)
        steps = jnp.arange(d)

        def score(final, ok):
            return jnp.where(ok, jnp.asarray(model.reward(final), jnp.float32), NEG_INF)

        def candidate(lane_key, cut, incumbent_actions, incumbent_states):
            start = jax.tree.map(lambda x: x[cut], incumbent_states)
            acts, states, final, ok = self._simulate(model, rollout_policy, lane_key, start, d - cut)
            shifted = jnp.clip(steps - cut, 0, d - 1)
            actions = jnp.where(steps < cut, incumbent_actions, acts[shifted])
            # incumbent_states[j] is the state after j actions (index 0 = x).
            index = jnp.arange(d + 1)
            after = jax.tree.map(lambda x: x[jnp.clip(index - cut - 1, 0, d - 1)], states)
            merged = where_tree(index <= cut, incumbent_states, after)
            return actions, merged, score(final, ok)

        def wave(w, carry):
            actions, states, best = carry
            cut_key, sim_key = jax.random.split(jax.random.fold_in(ils_key, w))
            # Wave 0 builds the initial trajectories (cut at 0); later waves perturb.
            cuts = jnp.where(w == 0, 0, jax.random.randint(cut_key, (k,), 0, d))
            lane_keys = jax.vmap(lambda i: jax.random.fold_in(sim_key, i))(lanes)
            cand_actions, cand_states, cand_scores = jax.vmap(candidate, in_axes=(0, 0, None, None))(
                lane_keys, cuts, actions, states)
            cand_scores = jnp.where(w * k + lanes < self.num_iterations, cand_scores, NEG_INF)
            i = jnp.argmax(cand_scores)
            better = cand_scores[i] > best
            pick = lambda c, x: jnp.where(better, c[i], x)  # noqa: E731
            return (pick(cand_actions, actions), jax.tree.map(pick, cand_states, states),
                    jnp.where(better, cand_scores[i], best))

        init = (jnp.zeros(d, jnp.int32), _broadcast(state, d + 1), jnp.asarray(NEG_INF, jnp.float32))
        new_actions, _, new_score = jax.lax.fori_loop(0, waves, wave, init)

        # The meta-algorithm: keep the old trajectory unless the new one is predicted better.
        old_actions, remaining = memory
        _, _, old_final, old_ok = self._simulate(model, rollout_policy, tie_key, state, remaining, old_actions)
        old_score = jnp.where(remaining > 0, score(old_final, old_ok), NEG_INF)
        switch = new_score > old_score
        kept = jnp.where(switch, new_actions, old_actions)
        kept_length = jnp.where(switch, d, remaining)
        best = jnp.maximum(new_score, old_score)
        none = best == NEG_INF
        action = kept[0]
        q = jax.nn.one_hot(action, model.num_actions, dtype=jnp.float32)
        rest = (jnp.roll(kept, -1).at[d - 1].set(0), jnp.maximum(kept_length - 1, 0))
        return _plan(action, jnp.maximum(best, root), root, q, self.num_iterations, none), rest


@dataclasses.dataclass(frozen=True)
class GreedyPolicy:
    """Greedy-policy: execute the action of highest probability under the rollout policy
    (Sec. VI-B), ties broken at random. It needs a learned policy to mean anything; with the
    uniform one it is a random walk. No look-ahead, so no g_hat: keep the improvement test off.
    """

    has_look_ahead: ClassVar[bool] = False
    """Its g_hat is g(x) itself, so IsTrapped's test has nothing to compare
    (`evaluate.trap.trap_test_applies`). A class attribute, not a field: no config hash moves."""

    def init_memory(self, state, num_actions: int):
        del state, num_actions
        return ()

    def plan(self, model: SearchModel, key, state, memory, rollout_policy):
        policy_key, tie_key = jax.random.split(key)
        mask = jnp.asarray(model.action_mask(state), bool)
        logits = jnp.asarray(rollout_policy(policy_key, state, mask), jnp.float32)
        action = _random_argmax(tie_key, logits, mask)
        root = jnp.asarray(model.reward(state), jnp.float32)
        return _plan(action, root, root, jax.nn.softmax(jnp.where(mask, logits, NEG_INF)), 0, ~jnp.any(mask)), memory


def paper_methods(iterations: int = 500, num_leaves: int = 8) -> dict:
    """The columns of Table I (plus Greedy-policy) as planners, at the paper's settings."""
    return {
        "Greedy-one-step": GreedyOneStep(),
        "Greedy-rollout": GreedyRollout(num_rollouts=iterations, rollout_depth=3, num_leaves=num_leaves),
        "MCTS-no-rollout": mcts_lib.MCTSConfig(max_iterations=iterations, num_leaves=num_leaves, rollout_depth=0),
        "ILS-3": IteratedLocalSearch(num_iterations=iterations, depth=3, num_leaves=num_leaves),
        "ILS-6": IteratedLocalSearch(num_iterations=iterations, depth=6, num_leaves=num_leaves),
        "Ours-avg": mcts_lib.MCTSConfig(max_iterations=iterations, num_leaves=num_leaves, variant="avg"),
        "Ours": mcts_lib.MCTSConfig(max_iterations=iterations, num_leaves=num_leaves),
        "Greedy-policy": GreedyPolicy(),
    }
