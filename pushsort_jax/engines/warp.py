"""The push transition Gamma (Sec. V-A) simulated by MJX's Warp implementation (MuJoCo Warp).

`push` has the signature and outputs of every engine (`engines.mjx.push`) and is written for
ONE instance; callers vmap it. Path checking, the target pose and validity
(`common.finish_push`) stay in JAX; the simulation of the push goes to MuJoCo Warp through
``mjx.step`` with ``impl="warp"``, an XLA FFI call that steps every world of a batch at once.

Compaction (``WarpSettings.compact``, on by default on a GPU): only the pushes that need physics go to
MuJoCo Warp, gathered into a call of one of a few fixed sizes; blocked pushes and, with
``physics.skip_contact_free``, contact-free ones are answered without it, as on the C engine.

Batching: MuJoCo Warp's contact buffer is shared by all worlds of a call and must be sized
for the whole batch (``naconmax``), so the simulation needs to know the batch size. It is a
``jax.custom_batching.custom_vmap`` function of arrays with a leading batch axis: under
``jax.vmap`` (and a vmap of vmaps: trials x K leaves, as the search does) its rule folds the
new batch axis into the leading one and calls itself again, so the outermost call sees one
flat batch of B worlds and makes ONE ``mjx.step`` per substep over all of them, with a
contact buffer of ``B * contacts_per_world``.

Per-trial scene data goes in as per-world model fields: obstacle poses and sizes (``geom_pos``,
``geom_quat``, ``geom_size``, ``geom_rbound`` and ``geom_aabb``, which MuJoCo Warp's
broadphase culls by) and each object's ground friction (``dof_frictionloss``). Only those
fields carry the batch axis; the rest of the model is shared. MuJoCo Warp computes the frames
of geoms fixed to the world body once, in ``make_data``, and never in a step, so each world's
obstacle frames are also written into its data (``geom_xpos``, ``geom_xquat``).

Contacts are read through the two contact sensors of `mujoco_c.engine_model` (the pusher's
smallest contact distance, and the smallest of every contact), as the C engine does, never
through ``d.contact``.

Overflow: a world whose contacts or constraint rows overflowed the buffers (``naconmax``,
``njmax``, and the other buffer bits of MuJoCo Warp's ``OverflowType``) is reported as a
failed push (``PushInfo.overflow``, invalid), never silently dropped. The contact buffer is
shared, so its overflow fails every push of that call: which worlds lost contacts is unknown. A world whose solver or
line search hit its iteration limit is counted (``PushInfo.solver_limit``) but kept: the
solver stops with its best iterate, as MuJoCo C does.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import threading
import weakref

import jax
import jax.numpy as jnp
import numpy as np

from pushsort_jax import world as world_lib
from pushsort_jax.engines import common
from pushsort_jax.engines import mujoco_c
from pushsort_jax.fields import parse_overrides
from pushsort_jax.world import PushInfo, SceneArrays, World, WorldState

INSTALL_HINT = "pip install -e '.[cuda]' (mujoco-mjx[warp] and warp-lang)"

def availability() -> str | None:
    """None if this engine can run here (a GPU, or Warp's CPU backend), else a one-line reason naming the fix."""
    for module in ("warp", "mujoco.mjx"):
        if importlib.util.find_spec(module) is None:
            return f"engine 'warp' needs {module.split('.')[-1]}, which is not installed: {INSTALL_HINT}"
    try:
        import mujoco.mjx.warp  # noqa: F401  (MJX's bridge to MuJoCo Warp; it imports warp)
    except Exception as e:  # a broken install must still give one line
        return f"engine 'warp' could not import MuJoCo Warp ({type(e).__name__}: {e}): {INSTALL_HINT}"
    return None


@dataclasses.dataclass(frozen=True)
class WarpSettings:
    """Buffer sizes and CUDA-graph mode of the Warp engine.

    Attributes:
      contacts_per_world: contact slots per world; the shared buffer holds
        ``batch * contacts_per_world`` (``naconmax``). None: 4 per object geom, at least 32.
      constraints_per_world: constraint rows per world (``njmax``). None: every dof's and
        tendon's friction row, the weld and 4 pyramidal rows per contact slot.
      graph_mode: Warp's ``JaxCallableGraphMode`` name ("JAX", "WARP", "WARP_STAGED",
        "WARP_STAGED_EX", "NONE"); None picks MJX's default for the device.
      compact: simulate only the pushes that need physics: not those whose path is blocked
        (their result is the state they started from) nor, with ``physics.skip_contact_free``,
        those answered without contact (`common.contact_free`). The batch's needed pushes are
        gathered to the front and simulated in ONE call of the smallest of ``buckets`` sizes
        that holds them (``B/buckets, 2B/buckets, ..., B``: one compiled call per size). The
        answers are those of simulating every push, since the others' results are discarded
        (on the CPU within 1e-6 m, tests/test_warp_engine.py; on a GPU up to MuJoCo Warp's
        rounding, which is not deterministic there by default, compacted or not).
        False simulates every push of the batch (the engine before compaction). None (the
        default): on where JAX's default backend is a GPU, off on the CPU, where Warp's CPU
        backend only serves tests and each call size would compile its own program (about 25 s
        more per program there).
      buckets: how many call sizes compaction chooses from (more: less padding, more compiled
        calls).
      count_pushes: count the pushes simulated (`WarpEngine.num_simulated`, `num_offered`) through a
        host callback per call, for benchmarks; it costs a device-to-host copy per call.
    """

    contacts_per_world: int | None = None
    constraints_per_world: int | None = None
    graph_mode: str | None = None
    compact: bool | None = None
    buckets: int = 8
    count_pushes: bool = False

    @classmethod
    def parse(cls, text: str) -> "WarpSettings":
        """Settings from ``"field=value,..."`` (``""`` or ``"default"``: the defaults), e.g.
        ``"compact=false"`` or ``"buckets=4,graph_mode=WARP"``; one clear error per bad field."""
        return parse_overrides(cls, text, what="warp settings", identity=("", "default"))

    def __post_init__(self):
        if not isinstance(self.buckets, int) or isinstance(self.buckets, bool) or self.buckets < 1:
            raise ValueError(f"buckets: must be a positive int, got {self.buckets!r}")
        if self.compact is not None and not isinstance(self.compact, bool):
            raise ValueError(f"compact: must be None, True or False, got {self.compact!r}")
        if not isinstance(self.count_pushes, bool):
            raise ValueError(f"count_pushes: must be True or False, got {self.count_pushes!r}")
        for name in ("contacts_per_world", "constraints_per_world"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or v < 1):
                raise ValueError(f"{name}: must be None or a positive int, got {v!r}")
        modes = ("JAX", "WARP", "WARP_STAGED", "WARP_STAGED_EX", "NONE")
        if self.graph_mode is not None and self.graph_mode not in modes:
            raise ValueError(f"graph_mode: expected None or one of {modes}, got {self.graph_mode!r}")

    def sizes(self, world: World) -> tuple[int, int]:
        """``(contacts_per_world, constraints_per_world)`` for a world."""
        geoms = len(world.object_geoms) + 1 + world.num_obstacles
        contacts = self.contacts_per_world or max(32, 4 * geoms)
        nv, ntendon = world.mj_model.nv, world.mj_model.ntendon
        rows = self.constraints_per_world or (nv + ntendon + 6 + 4 * contacts)
        return contacts, rows


class Simulator:
    """Device side of the Warp engine for one world: the MJX-Warp model and data templates."""

    def __init__(self, world: World, settings: WarpSettings):
        reason = availability()
        if reason:
            raise ValueError(reason)
        from mujoco import mjx

        self._mjx = mjx
        from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType as O

        # A buffer overflow means contacts or constraint rows were dropped: the push's
        # physics is wrong, so it fails. The iteration limits only stop the solver early.
        self.buffer_bits = int(O.NEFC | O.NJMAX_NNZ | O.BROADPHASE | O.NARROWPHASE | O.CCD | O.HFIELD
                               | O.CONTACT_MATCH | O.NVMAX | O.EPA_HORIZON | O.TACTILE)
        self.solver_limit_bits = int(O.ITERATIONS | O.LS_ITERATIONS)
        self.bad_qacc_bit = int(O.BADQACC)
        self.physics = world.physics
        self.settings = settings
        self.compact = settings.compact if settings.compact is not None else jax.default_backend() != "cpu"
        self.model = mujoco_c.engine_model(world)  # world MJCF + the two contact sensors
        self.ntendon = self.model.ntendon
        self.contacts_per_world, self.constraints_per_world = settings.sizes(world)
        graph_mode = None
        if settings.graph_mode is not None:
            import warp as wp

            graph_mode = getattr(wp.JaxCallableGraphMode, settings.graph_mode)
        device = jax.local_devices()[0]
        # Simulators are made on first use, at trace time: keep the model concrete.
        with jax.ensure_compile_time_eval():
            mx = mjx.put_model(self.model, device=device, impl="warp", graph_mode=graph_mode)
        # Overflows are read from d._impl.overflow per world; printing them from the kernels
        # would flood the log with one line per world and step.
        self.mx = mx.replace(opt=mx.opt.replace(_impl=mx.opt._impl.replace(warn_overflow=0)))
        self.obstacle_geoms = np.asarray(world.obstacle_geoms)
        self.num_objects = world.num_objects
        self.fractions = common.substep_fractions(world.physics)  # numpy: a constant of every trace
        self._templates: dict[int, dict] = {}
        self._lock = threading.Lock()
        self.num_calls = 0  # traced batched simulations (one per compiled batch shape and call size)
        # With settings.count_pushes: pushes offered to, needed by and simulated in the calls so far
        # (simulated counts a compacted call's padding too).
        self.num_offered = self.num_needed = self.num_simulated = 0

    # ------------------------------------------------------------------------------------
    # Data

    def _template(self, batch: int):
        """Host description of a fresh Data for ``batch`` worlds: (treedef, leaves as
        ``("fill", shape, dtype, value)`` or ``("array", ndarray)``)."""
        with self._lock:
            cached = self._templates.get(batch)
            if cached is None:
                # Called at trace time: make the host arrays concretely, outside the trace.
                with jax.ensure_compile_time_eval():
                    d = self._mjx.make_data(self.model, device=jax.devices("cpu")[0], impl="warp",
                                            naconmax=batch * self.contacts_per_world,
                                            njmax=self.constraints_per_world)
                leaves, treedef = jax.tree.flatten(d)
                described = []
                for leaf in leaves:
                    a = np.asarray(leaf)
                    flat = a.reshape(-1)
                    if flat.size and np.all(flat == flat[0]):
                        described.append(("fill", a.shape, a.dtype, flat[0].item()))
                    elif flat.size == 0:
                        described.append(("fill", a.shape, a.dtype, 0))
                    else:
                        described.append(("array", a))
                cached = (treedef, described)
                self._templates[batch] = cached
            return cached

    def fresh_data(self, batch: int):
        """A fresh single-world Data whose shared buffers are sized for ``batch`` worlds.

        Built inside the trace (``jnp.full``), so the contact buffer of a large batch is
        not a constant of the compiled program.
        """
        treedef, described = self._template(batch)
        leaves = []
        for kind, *spec in described:
            if kind == "fill":
                shape, dtype, value = spec
                leaves.append(jnp.full(shape, value, dtype=dtype))
            else:
                leaves.append(jnp.asarray(spec[0]))
        return jax.tree.unflatten(treedef, leaves)

    # ------------------------------------------------------------------------------------
    # Model

    def batched_model(self, obstacle_pos, obstacle_quat, obstacle_half_extents, friction_scale):
        """``(model, in_axes)``: the model with per-world obstacle and friction fields."""
        mx = self.mx
        batch = friction_scale.shape[0]
        fields = {}
        m_obs = len(self.obstacle_geoms)
        if m_obs:
            ids = jnp.asarray(self.obstacle_geoms)
            half = jnp.concatenate([obstacle_half_extents, jnp.full((batch, m_obs, 1), world_lib.Z_HALF)], -1)
            tile = lambda a: jnp.broadcast_to(a, (batch,) + a.shape)
            fields["geom_pos"] = tile(mx.geom_pos).at[:, ids].set(obstacle_pos)
            fields["geom_quat"] = tile(mx.geom_quat).at[:, ids].set(obstacle_quat)
            fields["geom_size"] = tile(mx.geom_size).at[:, ids].set(half)
            fields["geom_rbound"] = tile(mx.geom_rbound).at[:, ids].set(jnp.linalg.norm(half, axis=-1))
            # geom_aabb is [ngeom, 2, 3]: local centre, then half sizes.
            fields["geom_aabb"] = tile(mx.geom_aabb).at[:, ids, 0].set(0.0).at[:, ids, 1].set(half)
        # Object dofs are laid out after the pusher's three, three per object.
        scale = jnp.concatenate([jnp.ones((batch, 3)), jnp.repeat(friction_scale, 3, axis=1)], 1)
        fields["dof_frictionloss"] = mx.dof_frictionloss[None] * scale
        if self.ntendon:  # the diagonal ground-friction tendons, two per object in object order
            fields["tendon_frictionloss"] = mx.tendon_frictionloss[None] * jnp.repeat(friction_scale, 2, axis=1)
        model = mx.replace(**fields)
        in_axes = jax.tree.map(lambda _: None, mx).replace(**{k: 0 for k in fields})
        return model, in_axes

    # ------------------------------------------------------------------------------------
    # Simulation

    def call_sizes(self, batch: int) -> list[int]:
        """The world counts a call of ``batch`` pushes may simulate: ``[batch]`` uncompacted,
        else one per bucket (`WarpSettings.compact`)."""
        if not self.compact:
            return [batch]
        buckets = self.settings.buckets
        return sorted({max(1, -(-batch * j // buckets)) for j in range(1, buckets + 1)})

    def simulate(self, obstacle_poses, obstacle_half_extents, friction_scale, object_poses, start, end, needed):
        """`simulate_all` for the pushes marked ``needed [B]`` (`WarpSettings.compact`).

        The needed pushes are moved to the front (a stable sort, so their order is kept) and the
        smallest call size that holds them runs (``lax.switch``: one branch per size, and one that
        simulates nothing); the rest come back as they went in: the pusher where it started, the
        objects unmoved, no contact, no penetration, at rest, no overflow. Their callers discard
        those answers (blocked pushes) or overwrite them (`common.contact_free_result`).
        """
        args = (obstacle_poses, obstacle_half_extents, friction_scale, object_poses, start, end)
        batch = object_poses.shape[0]
        needed = jnp.asarray(needed, bool).reshape(batch)
        if not self.compact:
            self._count(needed, batch)
            return self.simulate_all(*args)
        no, zero = jnp.zeros(batch, bool), jnp.zeros(batch, jnp.float32)
        # (poses, touched, penetration, speed, overflow, solver_limit), as `simulate_all` returns them.
        unmoved = (jnp.concatenate([start[:, None], object_poses], 1).astype(jnp.float32), no, zero, zero, no, no)
        order = jnp.argsort(~needed, stable=True)  # the needed pushes first
        count = jnp.sum(needed)
        sizes = self.call_sizes(batch)

        def none(operands):
            return unmoved

        def of_size(size):
            def run(operands):
                take = order[:size]
                out = self.simulate_all(*(a[take] for a in operands))
                keep = needed[take]  # the call's padding (pushes not needed) keeps its unmoved answer
                return tuple(u.at[take].set(jnp.where(keep.reshape((-1,) + (1,) * (o.ndim - 1)), o, u[take]))
                             for u, o in zip(unmoved, out))
            return run

        index = jnp.where(count == 0, 0, 1 + jnp.searchsorted(jnp.asarray(sizes), count, side="left"))
        self._count(needed, jnp.where(count == 0, 0, jnp.asarray(sizes)[jnp.maximum(index - 1, 0)]))
        return jax.lax.switch(index, [none] + [of_size(size) for size in sizes], args)

    def _count(self, needed, simulated):
        if self.settings.count_pushes:
            jax.debug.callback(self._record, jnp.sum(needed), simulated, needed.shape[0])

    def _record(self, needed, simulated, offered):
        with self._lock:
            self.num_needed += int(needed)
            self.num_simulated += int(simulated)
            self.num_offered += int(offered)

    def simulate_all(self, obstacle_poses, obstacle_half_extents, friction_scale, object_poses, start, end):
        """Step B pushes in MuJoCo Warp, one ``mjx.step`` per substep over all B worlds.

        Args (leading batch axis B): obstacle poses ``[B, M, 3]`` and half extents
        ``[B, M, 2]``, friction scale ``[B, N]``, object poses ``[B, N, 3]``, pusher pose
        ``[B, 3]`` and its commanded target ``[B, 3]``.

        Returns poses ``[B, 1 + N, 3]`` (pusher first), touched ``[B]``, final penetration
        ``[B]``, max joint speed ``[B]`` (inf where the accelerations went bad), buffer
        overflow ``[B]`` and solver iteration limit reached ``[B]``.
        """
        mjx = self._mjx
        batch = object_poses.shape[0]
        self.num_calls += 1
        d0 = self.fresh_data(batch)
        targets = jax.vmap(lambda s, e: world_lib.pusher_path(s, e, self.fractions))(start, end)  # [B, S, 3]
        qpos = jnp.concatenate([start[:, None], object_poses], 1).reshape(batch, -1)

        def mocap(d, pose):
            return d.replace(mocap_pos=jnp.concatenate([pose[:2], jnp.zeros(1)])[None],
                             mocap_quat=common.yaw_quat(pose[2])[None])

        ids = jnp.asarray(self.obstacle_geoms)
        obstacle_quat = jax.vmap(jax.vmap(common.yaw_quat))(obstacle_poses[..., 2])  # [B, M, 4]
        obstacle_pos = jnp.concatenate([obstacle_poses[..., :2], jnp.zeros(obstacle_poses.shape[:-1] + (1,))], -1)
        model, model_axes = self.batched_model(obstacle_pos, obstacle_quat, obstacle_half_extents, friction_scale)

        def one_world(m, qpos, start, targets, obstacle_pos, obstacle_quat):
            d = d0.replace(qpos=qpos)
            if len(self.obstacle_geoms):
                # MuJoCo Warp computes the frames of geoms fixed to the world body once, in
                # make_data, never in a step: this world's obstacles go into its data here.
                d = d.replace(geom_xpos=d.geom_xpos.at[ids].set(obstacle_pos),
                              _impl=d._impl.replace(geom_xquat=d._impl.geom_xquat.at[ids].set(obstacle_quat)))
            d = mocap(d, start)

            def substep(d, target):
                d = mjx.step(m, mocap(d, target))
                return d, d.sensordata[0] < 0  # the pusher's sensor: a contact with dist < 0

            d, touching = jax.lax.scan(substep, d, targets)
            return (d.qpos.reshape(-1, 3), jnp.any(touching), jnp.maximum(0.0, -d.sensordata[1]),
                    jnp.max(jnp.abs(d.qvel)), d._impl.overflow)

        poses, touched, penetration, speed, overflow = jax.vmap(one_world, in_axes=(model_axes, 0, 0, 0, 0, 0))(
            model, qpos, start, targets, obstacle_pos, obstacle_quat)
        overflow = overflow.reshape(batch)
        speed = jnp.where((overflow & self.bad_qacc_bit) != 0, jnp.inf, speed)
        return (poses, touched, penetration, speed, (overflow & self.buffer_bits) != 0,
                (overflow & self.solver_limit_bits) != 0)


def _flat_batched(simulate):
    """``simulate`` (arrays with one leading batch axis) made vmappable by folding every
    vmapped axis into that leading axis: nested vmaps end in ONE call over all worlds."""

    @jax.custom_batching.custom_vmap
    def call(*args):
        return simulate(*args)

    @call.def_vmap
    def rule(axis_size, in_batched, *args):
        args = [a if b else jnp.broadcast_to(a, (axis_size,) + a.shape) for a, b in zip(args, in_batched)]
        inner = args[0].shape[1]
        out = call(*[a.reshape((axis_size * inner,) + a.shape[2:]) for a in args])
        out = tuple(o.reshape((axis_size, inner) + o.shape[1:]) for o in out)
        return out, tuple(True for _ in out)

    return call


class WarpEngine:
    """The Warp-engine transition, called like every engine: ``(world, arrays, state, action)``.

    Holds one `Simulator` per world (created on first use, at trace time, dropped with the
    world). ``settings`` sizes the buffers and picks the CUDA-graph mode.
    """

    def __init__(self, settings: WarpSettings = WarpSettings()):
        self.settings = settings
        self._simulators: weakref.WeakKeyDictionary[World, tuple[Simulator, object]] = weakref.WeakKeyDictionary()
        self._lock = threading.Lock()

    def simulator(self, world: World) -> Simulator:
        return self._entry(world)[0]

    @property
    def num_simulated(self) -> int:
        """Pushes simulated so far over every world, a compacted call's padding included.

        Only with ``WarpSettings.count_pushes`` (otherwise an AttributeError, so that
        ``hasattr(push, "num_simulated")`` tells whether this engine counts, as the host engines do)."""
        return self._counted("num_simulated")

    @property
    def num_offered(self) -> int:
        """Pushes the engine was asked for so far (``WarpSettings.count_pushes`` only)."""
        return self._counted("num_offered")

    def _counted(self, name: str) -> int:
        if not self.settings.count_pushes:
            raise AttributeError(f"{name}: this Warp engine does not count pushes (WarpSettings(count_pushes=True) does)")
        return sum(getattr(sim, name) for sim, _ in list(self._simulators.values()))

    def _entry(self, world: World):
        with self._lock:
            entry = self._simulators.get(world)
            if entry is None:
                sim = Simulator(world, self.settings)
                entry = (sim, _flat_batched(sim.simulate))
                self._simulators[world] = entry
            return entry

    def __call__(self, world: World, arrays: SceneArrays, state: WorldState,
                 action: jax.Array) -> tuple[WorldState, PushInfo]:
        """The transition Gamma(x, a) for one instance (Sec. V-A), simulated in MuJoCo Warp.

        Same contract as every engine: a blocked push comes back unchanged and invalid;
        otherwise the result is valid unless an object left the workspace, objects are
        jammed deeper than the tolerance, the physics diverged, or a buffer overflowed.
        """
        blocked = world_lib.path_blocked(world, arrays, state.pusher_pose, action)
        end = world_lib.target_pose(world, state.pusher_pose, action)
        free = common.contact_free(world, state, end, blocked)
        _, call = self._entry(world)
        f32 = lambda x: jnp.asarray(x, jnp.float32)[None]
        needed = (~blocked & ~jnp.asarray(free, bool))[None]
        out = call(f32(arrays.obstacle_poses), f32(arrays.obstacle_half_extents), f32(arrays.friction_scale),
                   f32(state.object_poses), f32(state.pusher_pose), f32(end), needed)
        poses, touched, penetration, speed, overflow, solver_limit = (o[0] for o in out)
        # Compaction leaves blocked and contact-free pushes out of the call (settings.compact); without
        # it they are simulated anyway. Either way a contact-free push gets the answer skip_contact_free sets.
        poses, touched, penetration, speed = common.contact_free_result(free, state, end, poses, touched,
                                                                        penetration, speed)
        simulated = ~jnp.asarray(free, bool)
        return common.finish_push(world, state, blocked, poses, touched, penetration, speed,
                                  overflow=overflow & simulated, solver_limit=solver_limit & simulated)


def make_push(settings: WarpSettings = WarpSettings()) -> WarpEngine:
    """A Warp-engine ``push`` with its own buffer sizes and graph mode."""
    return WarpEngine(settings)


push = make_push()
"""The Warp-engine transition with default buffer sizes; a drop-in for every engine."""
