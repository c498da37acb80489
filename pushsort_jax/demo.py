"""A few greedy one-step pushes (the Greedy-one-step rule of Sec. VI-B), for pictures.

All ten actions of a state are simulated as one vmapped batch of pushes; the one with
the highest g(x) (Eq. 7) among the valid ones is executed.
"""

from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from pushsort_jax import engines
from pushsort_jax import world as world_lib
from pushsort_jax.episode import DEFAULT_LAMBDA, reward as state_reward, sorted_state
from pushsort_jax.scene import SceneSpec


def greedy_pushes(spec: SceneSpec, num_pushes: int, lam: float = DEFAULT_LAMBDA, on_step=None,
                  push_fn=None) -> dict:
    """Execute ``num_pushes`` greedy one-step pushes; returns the frames and per-step values.

    ``push_fn`` is the engine (`engines.resolve_engine`); ``resolve_engine("auto")``'s by default.
    """
    push_fn = engines.default_push() if push_fn is None else push_fn
    world = world_lib.make_world(spec)
    arrays = world_lib.scene_arrays(spec)
    reward = functools.partial(state_reward, world, arrays, num_classes=spec.num_classes, lam=lam)
    sorted_ = functools.partial(sorted_state, world, arrays, num_classes=spec.num_classes, eps=spec.eps)

    @jax.jit
    def step(state):
        actions = jnp.arange(world_lib.NUM_ACTIONS)
        nexts, infos = jax.vmap(functools.partial(push_fn, world, arrays), in_axes=(None, 0))(state, actions)
        rewards = jax.vmap(reward)(nexts)
        best = jnp.argmax(jnp.where(infos.valid, rewards, -jnp.inf))
        chosen = jax.tree.map(lambda x: x[best], nexts)
        info = jax.tree.map(lambda x: x[best], infos)
        return chosen, best, info, reward(chosen), sorted_(chosen)

    state = world_lib.initial_state(spec)
    frames = {
        "object_poses": [np.asarray(state.object_poses)],
        "pusher_poses": [np.asarray(state.pusher_pose)],
        "rewards": [float(jax.jit(reward)(state))],
        "sorted": [bool(jax.jit(sorted_)(state))],
        "actions": [],
    }
    for k in range(num_pushes):
        t0 = time.perf_counter()
        state, action, info, g, done = step(state)
        frames["object_poses"].append(np.asarray(state.object_poses))
        frames["pusher_poses"].append(np.asarray(state.pusher_pose))
        frames["rewards"].append(float(g))
        frames["sorted"].append(bool(done))
        frames["actions"].append(int(action))
        if on_step:
            on_step(dict(step=k + 1, action=int(action), reward=float(g), sorted=bool(done),
                         contact=bool(info.contact), valid=bool(info.valid), seconds=time.perf_counter() - t0))
    return frames
