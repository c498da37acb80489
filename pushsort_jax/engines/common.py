"""The push schedule that every engine of the transition Gamma shares (Sec. V-A).

One push moves the pusher along the straight path from its pose to `world.target_pose`: the
mocap target it is welded to follows a smoothstep profile over ``push_steps`` substeps, with
a feedforward lead (`substep_fractions`), then rests for ``settle_steps`` substeps. Every
engine steps its physics through those mocap poses and hands the simulated poses, the contact
flag, the final penetration and the final speed to `finish_push`, which judges validity the
same way for all of them. Path checking and the action geometry live in `world`.

* `substep_fractions`: the fraction of the motion commanded at each substep.
* `mocap_targets` (JAX) and `host_mocap_controls` (host numpy, libm trigonometry): the mocap
  poses of a push at those fractions.
* `yaw_quat`, `state_to_qpos`: the JAX conversions between poses and MuJoCo's quaternions
  and ``qpos``.
* `contact_free`, `contact_free_result`: which pushes `PhysicsConfig.skip_contact_free`
  answers without simulation, and that answer.
* `finish_push`: wrap yaw, judge validity, keep blocked pushes unsimulated.
* `host_simulate`: the callback (``buffer_callback`` on the CPU, ``pure_callback`` on a GPU) through
  which the host engines (MuJoCo C, Box2D) simulate a push, and `HOST_CORE_NDIM`, the core ranks of
  its arguments.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental.buffer_callback import buffer_callback

from pushsort_jax import world as world_lib
from pushsort_jax.world import PhysicsConfig, PushInfo, World, WorldState


def substep_fractions(physics: PhysicsConfig) -> np.ndarray:
    """``[num_substeps]`` fraction of the motion commanded to the mocap target at each substep.

    The pusher should follow the smoothstep path r(t), which has zero speed at both ends: it
    starts and stops without a jolt, which keeps transient penetrations small and lets the
    weld catch up before the settle phase. The weld pulls it with the reference acceleration
    ``-b p' - k (p - m)`` (MuJoCo's solref: ``k = 1/tau^2``, ``b = 2/tau`` at critical
    damping) towards the mocap target m, which has no velocity of its own, so a target on the
    path would trail the pusher by about ``2 tau r'`` (12 mm at full speed). Commanding
    ``m = r + (b r' + r'') / k`` instead makes ``p = r`` the solution: feedforward.
    """
    n, dt = physics.num_substeps, physics.timestep
    u = np.minimum(np.arange(-1, n + 1) / physics.push_steps, 1.0)
    u = np.maximum(u, 0.0)
    r = u * u * (3.0 - 2.0 * u)  # r[0] is one step before the start
    tau = physics.contact_timeconst * dt
    zeta = physics.contact_dampratio
    stiffness, damping = 1.0 / (tau * zeta) ** 2, 2.0 / tau
    velocity = np.diff(r, prepend=r[0]) / dt
    acceleration = np.diff(velocity, prepend=velocity[0]) / dt
    command = r + (damping * velocity + acceleration) / stiffness
    return command[2:].astype(np.float32)


def mocap_targets(world: World, start: jax.Array, end: jax.Array) -> jax.Array:
    """``[S, 3]`` mocap target pose at each substep of the push from ``start`` to ``end``."""
    return world_lib.pusher_path(start, end, jnp.asarray(substep_fractions(world.physics)))


def host_mocap_controls(fractions: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """``[B, S, 7]`` mocap position and quaternion per substep of B pushes, host float64.

    ``fractions [S]`` come from `substep_fractions`; ``start, end [B, 3]`` are the pusher pose
    before each push and its commanded target. The host counterpart of `mocap_targets` and
    `yaw_quat`, with the trigonometry through libm (math): numpy's SIMD float64 kernels may
    differ in the last bit (its arctan2 does here), and the C engine is meant to be its
    oracle `mujoco_c.simulate_c` bit for bit.
    """
    libm = lambda fn, x: np.array([fn(v) for v in x.ravel().tolist()]).reshape(x.shape)
    start = np.asarray(start, np.float64)
    end = np.asarray(end, np.float64)
    fractions = np.asarray(fractions, np.float64)
    turn = end[:, 2] - start[:, 2]
    dyaw = np.array([math.atan2(math.sin(t), math.cos(t)) for t in turn.tolist()])
    delta = np.concatenate([end[:, :2] - start[:, :2], dyaw[:, None]], 1)
    target = start[:, None, :] + fractions[None, :, None] * delta[:, None, :]  # [B, S, 3]
    half_yaw = target[..., 2] / 2  # [B, S]
    # A translation keeps the same yaw bits at every substep: one cos/sin per push instead
    # of one per substep (libm costs ~10 us per push otherwise, ~10% of a 16-thread pool).
    bits = half_yaw.view(np.int64)
    still = np.all(bits == bits[:, :1], axis=1)
    cos, sin = np.empty_like(half_yaw), np.empty_like(half_yaw)
    cos[still] = libm(math.cos, half_yaw[still, :1])
    sin[still] = libm(math.sin, half_yaw[still, :1])
    cos[~still] = libm(math.cos, half_yaw[~still])
    sin[~still] = libm(math.sin, half_yaw[~still])
    zero = np.zeros_like(half_yaw)
    return np.stack([target[..., 0], target[..., 1], zero, cos, zero, zero, sin], -1)


def yaw_quat(yaw: jax.Array) -> jax.Array:
    """The quaternion ``[4]`` of a rotation by ``yaw`` about z."""
    return jnp.array([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)])


def state_to_qpos(state: WorldState) -> jax.Array:
    """``qpos`` of a state: the pusher's pose, then every object's."""
    return jnp.concatenate([state.pusher_pose, state.object_poses.reshape(-1)])


def contact_free(world: World, state: WorldState, end: jax.Array, blocked: jax.Array,
                 always: bool = False) -> jax.Array | bool:
    """``[]`` bool: whether this push is answered without simulation. False (a Python bool:
    nothing to answer) unless the world's ``physics.skip_contact_free`` (or ``always``, an
    engine's own switch) is on; then the unblocked pushes that `world.push_touches_nothing`
    clears. Host engines pass these to the host as skipped; batched ones simulate them anyway
    and overwrite the result with `contact_free_result`, so that every engine answers alike."""
    if not (always or world.physics.skip_contact_free):
        return False
    return ~blocked & world_lib.push_touches_nothing(world, state, end)


def contact_free_result(free: jax.Array | bool, state: WorldState, end: jax.Array, poses: jax.Array,
                        touched: jax.Array, penetration: jax.Array, speed: jax.Array):
    """An engine's ``(poses [1 + N, 3], touched, penetration, speed)`` with a `contact_free`
    push answered as it would be simulated, up to the objects' sub-millimetre creep: the
    pusher at ``end``, every object where it was, no contact, no penetration, at rest."""
    if free is False:
        return poses, touched, penetration, speed
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    still = jnp.concatenate([f32(end)[None], f32(state.object_poses)])
    return (jnp.where(free, still, poses), touched & ~free, jnp.where(free, 0.0, penetration),
            jnp.where(free, 0.0, speed))


def finish_push(world: World, state: WorldState, blocked: jax.Array, poses: jax.Array, touched: jax.Array,
                penetration: jax.Array, speed: jax.Array, overflow: jax.Array | bool = False,
                solver_limit: jax.Array | bool = False) -> tuple[WorldState, PushInfo]:
    """Shared by every engine: wrap yaw, judge validity, keep blocked pushes unsimulated.

    ``poses`` is ``[1 + N, 3]``: the simulated pusher pose, then every object's. A blocked push
    keeps ``state`` and is invalid; otherwise the result is valid unless an object left the
    workspace (or, with ``physics.edge_margin``, came too near its edge: `world.objects_in_bounds`),
    objects are jammed deeper than the penetration tolerance, or the physics
    diverged (non-finite poses or a joint speed at ``divergence_speed`` or above), or the
    engine's buffers ``overflow``-ed (contacts were dropped: a failed push, never a silent one).
    ``solver_limit`` (the solver stopped at its iteration limit) is reported, not judged.
    """
    yaw = jnp.arctan2(jnp.sin(poses[:, 2]), jnp.cos(poses[:, 2]))
    poses = jnp.concatenate([poses[:, :2], yaw[:, None]], 1)
    diverged = ~jnp.all(jnp.isfinite(poses)) | ~(speed < world.physics.divergence_speed)
    new = WorldState(object_poses=poses[1:], pusher_pose=poses[0])
    in_bounds = world_lib.objects_in_bounds(world, new, before=state)
    overflow = jnp.asarray(overflow, bool) & ~blocked
    valid = ~blocked & ~diverged & ~overflow & in_bounds & (penetration <= world.physics.penetration_tolerance)
    # Blocked pushes are not simulated through; invalid results are reported, and the caller
    # decides (the planner discards them). Keep NaNs out of the state either way.
    keep = blocked | diverged | overflow
    out = jax.tree.map(lambda a, b: jnp.where(keep, a, b), state, new)
    info = PushInfo(
        contact=touched & ~blocked,
        valid=valid,
        path_blocked=blocked,
        diverged=diverged & ~blocked,
        penetration=jnp.where(blocked, 0.0, penetration),
        overflow=overflow,
        solver_limit=jnp.asarray(solver_limit, bool) & ~blocked,
    )
    return out, info


HOST_CORE_NDIM = (2, 2, 1, 2, 1, 1, 0)
"""Core (per instance) ranks of a host engine's callback arguments, in order: obstacle_poses
[M, 3], obstacle_half_extents [M, 2], friction_scale [N], object_poses [N, 3], pusher_pose [3],
end [3], skip []. Everything in front of them is batch axes."""


def host_simulate(host_fn, world: World, arrays, state: WorldState, end: jax.Array, skip: jax.Array,
                  transfer: str | None = None):
    """One push simulated on the host by ``host_fn`` through a host callback.

    ``vmap_method="expand_dims"``: under ``jax.vmap`` (and a vmap of vmaps: trials x K leaves)
    the whole batch is ONE host call. ``host_fn`` gets the arguments of `HOST_CORE_NDIM`, each
    with the batch axes in front, and returns the simulated poses ``[*batch, 1 + N, 3]`` (pusher
    first), whether the pusher touched an object, the final penetration and the final maximum
    joint speed; a push marked ``skip`` comes back as it went in (the host does not simulate it).

    The callback moves one packed float32 array each way (`_host_packed`): every operand and
    result of a callback costs the CPU runtime about 0.05 ms a call, 7 + 4 of them about
    0.5 ms, and a search makes one call per wave and rollout step (252 an action at Table I's
    setting). All the values are float32 already, and the flags 0 or 1, so packing is exact.

    ``transfer`` picks the callback; None lets the platform the program is compiled for pick
    (``jax.lax.platform_dependent``), so the host engines run wherever JAX's default device is:
      * ``"buffer"`` (on the CPU): JAX's ``buffer_callback`` (XLA's FFI: the host reads the
        operand's buffer and writes the result into XLA's), 8 against about 250 µs a call for
        ``jax.pure_callback`` on 2 CPU cores (benchmarks/callback_overhead.py), the same values.
        It can only read host buffers: on a GPU its operands are device memory.
      * ``"pure"`` (on a GPU or any other device): ``jax.pure_callback``, which copies the
        operand to the host and the result back to the device.
    """
    n = world.num_objects
    m = arrays.obstacle_poses.shape[0]
    f32 = lambda x: jnp.asarray(x, jnp.float32).reshape(-1)
    packed = jnp.concatenate([f32(arrays.obstacle_poses), f32(arrays.obstacle_half_extents), f32(arrays.friction_scale),
                              f32(state.object_poses), f32(state.pusher_pose), f32(end), f32(skip)])
    result = jax.ShapeDtypeStruct((3 * (1 + n) + 3,), jnp.float32)

    def through_buffers(p):
        return buffer_callback(functools.partial(_host_packed_into, host_fn, m, n), result, vmap_method="expand_dims")(p)

    def through_copies(p):
        return jax.pure_callback(functools.partial(_host_packed, host_fn, m, n), result, p, vmap_method="expand_dims")

    if transfer is None:
        out = jax.lax.platform_dependent(packed, cpu=through_buffers, default=through_copies)
    elif transfer in ("buffer", "pure"):
        out = (through_buffers if transfer == "buffer" else through_copies)(packed)
    else:
        raise ValueError(f"transfer: expected None, 'buffer' or 'pure', got {transfer!r}")
    poses = out[:3 * (1 + n)].reshape(1 + n, 3)
    return poses, out[3 * (1 + n)] > 0.5, out[3 * (1 + n) + 1], out[3 * (1 + n) + 2]


def _host_packed_into(host_fn, num_obstacles: int, num_objects: int, ctx, out, packed) -> None:
    """`buffer_callback`'s body: `_host_packed` written into XLA's own output buffer."""
    del ctx
    np.asarray(out)[...] = _host_packed(host_fn, num_obstacles, num_objects, np.asarray(packed))


def _host_packed(host_fn, num_obstacles: int, num_objects: int, packed) -> np.ndarray:
    """The host side of `host_simulate`: ``packed [*batch, L]`` split into ``host_fn``'s
    arguments, its results packed as ``[*batch, 3 (1 + N) + 3]`` float32."""
    packed = np.asarray(packed)
    batch = packed.shape[:-1]
    m, n = num_obstacles, num_objects
    sizes = (3 * m, 2 * m, n, 3 * n, 3, 3, 1)
    cores = ((m, 3), (m, 2), (n,), (n, 3), (3,), (3,), ())
    parts = np.split(packed, np.cumsum(sizes)[:-1], axis=-1)
    args = [part.reshape(batch + core) for part, core in zip(parts, cores)]
    args[-1] = args[-1] > 0.5  # skip
    poses, touched, penetration, speed = host_fn(*args)
    scalars = [np.asarray(x, np.float32)[..., None] for x in (touched, penetration, speed)]
    return np.concatenate([np.asarray(poses, np.float32).reshape(batch + (-1,)), *scalars], -1)
