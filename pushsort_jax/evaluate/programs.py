"""The sharded programs of an evaluation and the transfers of their lanes (`evaluate`).

One compiled program per cell, ``jit(shard_map(vmap(...)))`` with the trial axis sharded over
`trial_mesh`; `_compiled` caches a cell's executables for the life of the process.
"""

from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from pushsort_jax import episode as episode_lib


TRIAL_AXIS = "trials"


def trial_mesh(devices=None) -> Mesh:
    """A 1-D mesh over ``devices`` (default: every device of every process) on ``"trials"``."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), (TRIAL_AXIS,))


def batched_episodes(problem: episode_lib.Problem, config: episode_lib.PlannerConfig, mesh: Mesh):
    """``(arrays, states, key_data u32[B, 2], execute_arrays, policy_params) -> EpisodeState[B]``.

    `episode.run_episode` for one trial, vmapped over the local trials of each device and
    sharded over the mesh: the one visible place where trials are batched.
    """

    def local(arrays, states, key_data, execute_arrays, params):
        keys = jax.random.wrap_key_data(key_data)
        run = functools.partial(episode_lib.run_episode, problem, config)
        return jax.vmap(run, in_axes=(0, 0, 0, 0, None))(arrays, states, keys, execute_arrays, params)

    trials = PartitionSpec(TRIAL_AXIS)
    sharded = jax.shard_map(local, mesh=mesh, in_specs=(trials, trials, trials, trials, PartitionSpec()),
                            out_specs=trials, check_vma=False)
    return jax.jit(sharded)


@functools.lru_cache(maxsize=32)
def _program(problem: episode_lib.Problem, config: episode_lib.PlannerConfig, mesh: Mesh):
    return batched_episodes(problem, config, mesh)


def batched_init(problem: episode_lib.Problem, config: episode_lib.PlannerConfig, mesh: Mesh):
    """``(arrays, states, key_data u32[B, 2]) -> EpisodeState[B]`` at the initial states.

    The carry's ``key`` leaves as key data (u32[B, 2]), so that it can be saved and restored.
    """

    def local(arrays, states, key_data):
        init = functools.partial(episode_lib.init_episode, problem, config)
        out = jax.vmap(init)(arrays, states, jax.random.wrap_key_data(key_data))
        return out.replace(key=jax.random.key_data(out.key))

    trials = PartitionSpec(TRIAL_AXIS)
    return jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(trials, trials, trials), out_specs=trials,
                                 check_vma=False))


def batched_segments(problem: episode_lib.Problem, config: episode_lib.PlannerConfig, mesh: Mesh,
                     max_actions: int):
    """``(arrays, execute_arrays, carry, policy_params) -> carry``: every lane's trial advanced by at
    most ``max_actions`` actions (`episode.continue_episode`), vmapped and sharded like
    `batched_episodes`; keys in the carry are key data both ways."""

    def local(arrays, execute_arrays, carry, params):
        advance = functools.partial(episode_lib.continue_episode, problem, config, max_actions=max_actions,
                                    policy_params=params)
        carry = carry.replace(key=jax.random.wrap_key_data(carry.key))
        out = jax.vmap(advance)(arrays, execute_arrays, carry)
        return out.replace(key=jax.random.key_data(out.key))

    trials = PartitionSpec(TRIAL_AXIS)
    return jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(trials, trials, trials, PartitionSpec()),
                                 out_specs=trials, check_vma=False))


@functools.lru_cache(maxsize=8)
def _refill(mesh: Mesh):
    """``(fresh, carry, take bool[B], idle bool[B]) -> carry``: lanes in ``take`` start their new
    trial (``fresh``); ``idle`` lanes are marked done, so they plan nothing new."""

    def refill(fresh, carry, take, idle):
        def pick(new, old):
            return jnp.where(take.reshape(take.shape + (1,) * (new.ndim - 1)), new, old)

        out = jax.tree.map(pick, fresh, carry)
        return out.replace(done=out.done | idle)

    return jax.jit(refill, out_shardings=NamedSharding(mesh, PartitionSpec(TRIAL_AXIS)))


# Compiled programs of a cell, by (problem, config, mesh, segment_actions and the inputs' shapes):
# a resumed or repeated run in the same process compiles nothing again.
_COMPILED: dict = {}


def _signature(tree) -> tuple:
    return jax.tree.structure(tree), tuple((x.shape, str(x.dtype)) for x in jax.tree.leaves(tree))


def _compiled(problem, config, mesh, segment_actions, arrays, states, keys, execute, params):
    """(init executable, segment executable, the carry's shapes, compile seconds) of a cell; cached."""
    key = (problem, config, mesh, segment_actions, _signature((arrays, states, keys, execute)), _signature(params))
    if key not in _COMPILED:
        t0 = time.perf_counter()
        init_fn = batched_init(problem, config, mesh)
        init = init_fn.lower(arrays, states, keys).compile()
        lanes = NamedSharding(mesh, PartitionSpec(TRIAL_AXIS))
        carry = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=lanes),
                             jax.eval_shape(init_fn, arrays, states, keys))
        segment = batched_segments(problem, config, mesh, segment_actions).lower(arrays, execute, carry, params).compile()
        _COMPILED[key] = (init, segment, carry, time.perf_counter() - t0)
    return _COMPILED[key]


def _global(tree, mesh: Mesh, spec: PartitionSpec):
    """Host numpy leaves (identical on every process) as global arrays on ``mesh``."""
    sharding = NamedSharding(mesh, spec)

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree.map(put, tree)


def _local_lanes(tree):
    """``(global lane indices, tree)``: the lanes of ``tree`` this process holds, as numpy, in
    lane order (one device-to-host copy per leaf and shard)."""
    leaves, treedef = jax.tree.flatten(tree)
    index, host = None, []
    for x in leaves:
        parts = {shard.index[0].start or 0: shard.data for shard in x.addressable_shards}
        starts = sorted(parts)
        index = np.concatenate([np.arange(s, s + parts[s].shape[0]) for s in starts])
        host.append(np.concatenate([np.asarray(parts[s]) for s in starts]))
    return index, jax.tree.unflatten(treedef, host)


def _from_local(index: np.ndarray, data: np.ndarray, global_lanes: int, sharding: NamedSharding) -> jax.Array:
    """The inverse of `_local_lanes` for one leaf: a global array from this process's lanes."""
    position = {int(i): j for j, i in enumerate(index)}

    def shard(idx):
        lanes = range(global_lanes)[idx[0]]
        return data[[position[i] for i in lanes]]

    return jax.make_array_from_callback((global_lanes,) + data.shape[1:], sharding, shard)


def _gather(x) -> np.ndarray:
    """A (small) global array or host value, in full, on every process."""
    if jax.process_count() == 1:
        return np.asarray(x)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(x, tiled=True))
