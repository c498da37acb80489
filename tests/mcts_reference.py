"""Plain-Python sequential MCTS used as ground truth by ``test_mcts.py``.

A deliberately straightforward, one-iteration-at-a-time implementation of
Algorithm 1 (Song, Haustein et al., IROS 2020) with Python objects and loops:
select with Eq. (10), expand one untried valid action with pi_roll^0, run a
truncated rollout, back the maximum reward up with Eq. (8)-(9), and the
dynamic iteration budget of Sec. VI-C.  It shares nothing with
``pushsort_jax.mcts`` except the model functions (called on ONE state at a
time) and the documented PRNG key schedule, so that its random choices
coincide with those of the JAX search run with K = 1.

Arithmetic on statistics is done in numpy float32 in the same order as the
JAX code so that comparisons can be exact.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

F32 = np.float32

_JITTED: dict[int, tuple] = {}


def _jitted(model, rollout_policy):
    """One jitted single-instance function per model/policy (compiled once)."""
    cache_key = (id(model), id(rollout_policy))
    if cache_key not in _JITTED:
        _JITTED[cache_key] = (
            jax.jit(model.step),
            jax.jit(model.reward),
            jax.jit(model.action_mask),
            jax.jit(rollout_policy),
            jax.jit(lambda k, logits, mask: jax.random.categorical(k, jnp.where(mask, logits, -jnp.inf))),
            model,
            rollout_policy,
        )
    return _JITTED[cache_key]


class Node:
    def __init__(self, index, state, reward, contact, parent, action, depth, valid):
        self.index = index
        self.state = state
        self.reward = F32(reward)
        self.contact = bool(contact)
        self.parent = parent
        self.action = action
        self.depth = depth
        self.valid = [bool(v) for v in valid]
        self.children: list[Node | None] = [None] * len(valid)
        self.visits = 0
        self.upper = F32(-np.inf)
        self.lower = F32(np.inf)
        self.return_sum = F32(0.0)

    def untried(self):
        return [a for a, (v, c) in enumerate(zip(self.valid, self.children)) if v and c is None]

    def is_open(self):
        """Some node in this subtree still has an untried valid action."""
        return bool(self.untried()) or any(c is not None and c.is_open() for c in self.children)


def _exploitation(variant, parent: Node, child: Node) -> F32:
    if variant == "max":
        value = child.upper
    elif variant == "avg":
        value = F32(child.return_sum / F32(max(child.visits, 1)))
    else:
        raise ValueError(variant)
    width = F32(parent.upper - parent.lower)
    if width > 0:
        return F32(F32(value - parent.lower) / width)
    return F32(1.0)


def _ucb(variant, exploration, parent: Node, child: Node) -> F32:
    explore = F32(exploration) * np.sqrt(
        F32(2.0) * np.log(F32(max(parent.visits, 1))) / F32(max(child.visits, 1))
    )
    return F32(_exploitation(variant, parent, child) + F32(explore))


def _relative_improvement(best, root_reward):
    gain = F32(best - root_reward)
    if abs(root_reward) > 0:
        return F32(gain / F32(abs(root_reward)))
    return math.inf if gain > 0 else 0.0


def reference_search(model, config, key, root_state, rollout_policy) -> dict[str, Any]:
    """Sequential MCTS; returns the node list (creation order) and results."""
    step, reward_fn, mask_fn, policy, categorical, _, _ = _jitted(model, rollout_policy)
    variant = config.variant
    expansion_key, rollout_key = jax.random.split(key)

    root_reward = F32(reward_fn(root_state))
    root = Node(0, root_state, root_reward, False, None, -1, 0, np.asarray(mask_fn(root_state)))
    nodes = [root]
    best = root_reward
    iterations = invalid = wave = 0
    budget = config.block_iterations

    done = not root.is_open()
    while not done:
        # --- selection: descend while fully expanded, Eq. (10) among open children
        node = root
        while not node.untried():
            best_score, chosen = None, None
            for child in node.children:
                if child is None or not child.is_open():
                    continue
                score = _ucb(variant, config.exploration, node, child)
                if best_score is None or score > best_score:  # ties: lowest index
                    best_score, chosen = score, child
            node = chosen

        # --- expansion with pi_roll^0 (uniform over untried valid actions)
        slot_key = jax.random.fold_in(jax.random.fold_in(expansion_key, wave), 0)
        untried = np.zeros(len(node.valid), bool)
        untried[node.untried()] = True
        action = int(categorical(slot_key, jnp.zeros(len(node.valid), jnp.float32), jnp.asarray(untried)))
        transition = step(node.state, jnp.int32(action))
        iterations += 1

        if not bool(transition.valid):
            node.valid[action] = False
            invalid += 1
        else:
            child = Node(
                len(nodes), transition.state, transition.reward, transition.contact,
                node, action, node.depth + 1, np.asarray(mask_fn(transition.state)),
            )
            node.children[action] = child
            nodes.append(child)

            # --- truncated rollout; g_max includes the new node's own reward
            g_max = child.reward
            state = child.state
            lane_key = jax.random.fold_in(jax.random.fold_in(rollout_key, wave), 0)
            for t in range(config.rollout_depth):
                policy_key, action_key = jax.random.split(jax.random.fold_in(lane_key, t))
                mask = mask_fn(state)
                if not bool(np.any(mask)):
                    break
                logits = policy(policy_key, state, mask)
                a = categorical(action_key, logits, mask)
                tr = step(state, jnp.int32(a))
                if not bool(tr.valid):
                    break
                g_max = max(g_max, F32(tr.reward))
                state = tr.state

            # --- backup, Eq. (8)-(9)
            n = child
            while n is not None:
                n.visits += 1
                n.upper = max(n.upper, g_max)
                n.lower = min(n.lower, g_max)
                n.return_sum = F32(n.return_sum + g_max)
                n = n.parent
            best = max(best, g_max)

        wave += 1
        block_done = iterations >= budget
        finished = block_done and (
            _relative_improvement(best, root_reward) >= config.improvement_threshold
            or budget >= config.max_iterations
        )
        if block_done and not finished:
            budget = min(budget + config.block_iterations, config.max_iterations)
        done = finished or not root.is_open()

    # --- greedy root action: best exploitation term, then visits, then index
    action, best_key = -1, None
    for a, child in enumerate(root.children):
        if child is None:
            continue
        k = (_exploitation(variant, root, child), child.visits)
        if best_key is None or k > best_key:
            action, best_key = a, k

    return dict(
        nodes=nodes,
        action=action,
        best_reward=best,
        num_iterations=iterations,
        num_invalid_expansions=invalid,
        num_waves=wave,
        q_values=[
            _exploitation(variant, root, c) if c is not None else F32(0.0) for c in root.children
        ],
    )
