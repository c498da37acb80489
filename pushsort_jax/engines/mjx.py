"""The push transition Gamma simulated in MuJoCo MJX (its JAX implementation), inside XLA.

`push` is written for ONE instance; callers vmap it. The push is a ``lax.scan`` of
``mjx.step`` through the mocap targets of `common.mocap_targets`, on the world's model with
the trial's obstacles and friction written in (`model_for`); `common.finish_push` judges the
result. Fast on an accelerator, ~100x slower than the C engine on a CPU.

The MJX model and data of a world are made on first use (at trace time) and kept while the
world lives (`device_model`). They use MJX's JAX implementation explicitly (``impl="jax"``):
from mujoco-mjx 4 on, the default may pick MuJoCo Warp, which is the ``"warp"`` engine's.

``mujoco.mjx`` is imported on first use, not with this module: from mujoco-mjx 4 on it
imports MuJoCo Warp's kernels too (about 10 s of CPU), which every process that picks
another engine (the CLI, evaluation workers, notebooks on a CPU) would pay for nothing.
"""

from __future__ import annotations

import threading
import weakref
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from pushsort_jax import world as world_lib
from pushsort_jax.engines import common
from pushsort_jax.world import PushInfo, SceneArrays, World, WorldState

if TYPE_CHECKING:
    from mujoco import mjx

_device_models: weakref.WeakKeyDictionary[World, tuple[mjx.Model, mjx.Data]] = weakref.WeakKeyDictionary()
_lock = threading.Lock()


def device_model(world: World) -> tuple[mjx.Model, mjx.Data]:
    """The MJX model and a fresh data of ``world`` on the local device, made once per world."""
    with _lock:
        cached = _device_models.get(world)
        if cached is None:
            # The local device: under jax.distributed, jax.devices()[0] may belong to another
            # process. Concrete arrays even when first called inside a jit trace: the cache
            # outlives the trace.
            from mujoco import mjx

            device = jax.local_devices()[0]
            with jax.ensure_compile_time_eval():
                model = mjx.put_model(world.mj_model, device=device, impl="jax")
                cached = model, mjx.make_data(model, device=device, impl="jax")
            _device_models[world] = cached
        return cached


def model_for(world: World, arrays: SceneArrays) -> mjx.Model:
    """The MJX model with this trial's obstacles and friction written in."""
    m, _ = device_model(world)
    if world.num_obstacles:
        ids = jnp.asarray(world.obstacle_geoms)
        pos = jnp.concatenate([arrays.obstacle_poses[:, :2], jnp.zeros((world.num_obstacles, 1))], 1)
        quat = jax.vmap(common.yaw_quat)(arrays.obstacle_poses[:, 2])
        size = jnp.concatenate(
            [arrays.obstacle_half_extents, jnp.full((world.num_obstacles, 1), world_lib.Z_HALF)], 1
        )
        m = m.replace(
            geom_pos=m.geom_pos.at[ids].set(pos),
            geom_quat=m.geom_quat.at[ids].set(quat),
            geom_size=m.geom_size.at[ids].set(size),
            geom_rbound=m.geom_rbound.at[ids].set(jnp.linalg.norm(size, axis=1)),
        )
    # Object dofs are laid out after the pusher's three, three per object.
    scale = jnp.concatenate([jnp.ones(3), jnp.repeat(arrays.friction_scale, 3)])
    m = m.replace(dof_frictionloss=m.dof_frictionloss * scale)
    if world.mj_model.ntendon:  # the diagonal ground-friction tendons, two per object in object order
        m = m.replace(tendon_frictionloss=m.tendon_frictionloss * jnp.repeat(arrays.friction_scale, 2))
    return m


def simulate(world: World, arrays: SceneArrays, state: WorldState, end: jax.Array):
    """Step MJX through one push; returns poses ``[1 + N, 3]``, contact, penetration, max speed."""
    from mujoco import mjx

    m = model_for(world, arrays)
    _, data = device_model(world)
    start = state.pusher_pose
    d = data.replace(
        qpos=common.state_to_qpos(state),
        qvel=jnp.zeros_like(data.qvel),
        mocap_pos=jnp.concatenate([start[:2], jnp.zeros(1)])[None],
        mocap_quat=common.yaw_quat(start[2])[None],
    )
    pusher_geom = world.pusher_geom

    def substep(d, target):
        d = d.replace(
            mocap_pos=jnp.concatenate([target[:2], jnp.zeros(1)])[None],
            mocap_quat=common.yaw_quat(target[2])[None],
        )
        d = mjx.step(m, d)
        c = d._impl.contact if hasattr(d, "_impl") else d.contact
        touching = jnp.any(jnp.any(c.geom == pusher_geom, axis=-1) & (c.dist < 0))
        return d, touching

    d, touching = jax.lax.scan(substep, d, common.mocap_targets(world, start, end))
    c = d._impl.contact if hasattr(d, "_impl") else d.contact
    penetration = jnp.maximum(0.0, -jnp.min(c.dist, initial=jnp.inf))
    speed = jnp.max(jnp.abs(d.qvel))
    return d.qpos.reshape(-1, 3), jnp.any(touching), penetration, speed


def push(world: World, arrays: SceneArrays, state: WorldState, action: jax.Array) -> tuple[WorldState, PushInfo]:
    """The transition Gamma(x, a) for one instance (Sec. V-A), simulated in MJX.

    A push whose pusher path is blocked is not simulated: the state comes back unchanged and
    ``valid`` is False. Otherwise the result is valid unless an object left the workspace,
    objects are jammed deeper than the penetration tolerance, or the physics diverged.
    """
    blocked = world_lib.path_blocked(world, arrays, state.pusher_pose, action)
    end = world_lib.target_pose(world, state.pusher_pose, action)
    out = simulate(world, arrays, state, end)
    poses, touched, penetration, speed = common.contact_free_result(
        common.contact_free(world, state, end, blocked), state, end, *out)
    return common.finish_push(world, state, blocked, poses, touched, penetration, speed)
