"""The push transition Gamma simulated by MuJoCo's C engine on a host thread pool.

`push` has the signature and outputs of every engine's (`engines.mjx.push`) and is written
for ONE instance; callers vmap it. Path checking, the target pose and validity
(`common.finish_push`) stay in JAX; only the simulation of the push, the counterpart of MJX's
``lax.scan`` of ``mjx.step``, goes to the host through JAX's ``buffer_callback``
(`common.host_simulate`). So ``jax.vmap(push)``, and a vmap of vmaps (trials x K leaves,
as the search does), becomes ONE host call per batch, which steps every unblocked push with
``mujoco.rollout`` on a pool of C threads (the GIL is released for the whole batch); its
arguments and results travel packed in one array each way (`common.host_simulate`).

Design, measured in ``benchmarks/engine_speed.py``:

* Thread pool: one persistent ``mujoco.rollout.Rollout`` pool per world and engine, with one
  ``MjData`` per thread. Rollout resets every push from its full physics state (time, qpos,
  qvel) and zeroes the warmstart, and the MJCF disables warmstart, so each push depends on
  its own inputs only: results are bit-identical whatever the thread count or the order in
  which threads pick pushes up.
* Models: pushes of one trial share one ``MjModel`` (obstacles and friction written in by
  `mj_model_for`), cached by the bytes of the trial's arrays (LRU). A call groups its pushes
  by their trial arrays first, so it looks up one model per trial, not one per push.
* Contact flag and penetration: the engine's model is the world's MJCF plus two contact
  sensors (``data="dist" reduce="mindist"``), one on the pusher geom and one on every
  contact. Sensors are evaluated inside ``mj_step`` on the contacts of that step, before
  integration: exactly the contacts `simulate_c` (and MJX) inspect after each step.
  So the pusher touched an object iff its sensor read a negative distance at some step, and
  the final penetration is minus the other sensor's last reading: no extra collision pass.
  The final pose and speed come from the last recorded state.
* Sleeping (`world.PhysicsConfig.sleep_resting`): every push starts with the trees that rest
  alone asleep (`start_asleep`: one ``mj_forward``, then the sleep state MuJoCo itself would
  give them), and MuJoCo wakes a tree when something awake touches it. The sleep state is
  written afresh before every push, so a push still depends on its own inputs only; but that
  takes a few host calls per push, so these models run one push per rollout call, on Python
  threads that each own one MjData (the GIL is released inside MuJoCo).
* Divergence: MuJoCo C never returns NaN; on a bad acceleration it warns and resets the data,
  and ``rollout`` stops stepping a push at its first warning. Either way the last state's time
  falls short of the full push duration, and such a push is reported as diverged.

`simulate_c` is the engine's oracle: one push, one ``mj_step`` loop, the same schedule
(`common.host_mocap_controls`), used by the tests and benchmarks.

Obstacles: `mj_model_for` writes each trial's obstacles into a model compiled with
placeholders and makes them collide as placed (``geom_sameframe = NONE``, a matching
``geom_aabb``, no mid-phase); see its comments.
"""

from __future__ import annotations

import collections
import concurrent.futures
import itertools
import math
import os
import threading
import weakref

import jax
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from pushsort_jax import world as world_lib
from pushsort_jax.engines import common
from pushsort_jax.engines.mujoco_sleep import sleeps, start_asleep  # noqa: F401 - sleeps: re-exported
from pushsort_jax.world import PushInfo, SceneArrays, World, WorldState

_FULL_PHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS
_CONTROL_SPEC = mujoco.mjtState.mjSTATE_MOCAP_POS | mujoco.mjtState.mjSTATE_MOCAP_QUAT

_CORE_NDIM = common.HOST_CORE_NDIM
_NUM_TRIAL_ARGS = 3


def engine_model(world: World) -> mujoco.MjModel:
    """The world's MjModel with the contact sensors of this engine.

    Sensor data per step ``[2]``: the smallest contact distance of the pusher geom, and the
    smallest of every contact (0 when there is none).
    """
    spec = mujoco.MjSpec.from_string(world.mjcf)
    dist_only = [1 << int(mujoco.mjtConDataField.mjCONDATA_DIST), 1, 1]  # dataspec, reduce=mindist, num
    spec.add_sensor(name="pusher_contact", type=mujoco.mjtSensor.mjSENS_CONTACT,
                    objtype=mujoco.mjtObj.mjOBJ_GEOM, objname="pusher", intprm=dist_only)
    spec.add_sensor(name="any_contact", type=mujoco.mjtSensor.mjSENS_CONTACT, intprm=dist_only)
    model = spec.compile()
    if world.physics.sleep_resting:
        # Tolerance 0: only a tree whose velocity is exactly zero may sleep.
        model.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_SLEEP
        model.opt.sleep_tolerance = 0.0
    return model


def trial_model(world: World, arrays: SceneArrays, base: mujoco.MjModel | None = None) -> mujoco.MjModel:
    """A copy of ``base`` (default `engine_model`) with one trial's obstacles and friction."""
    base = base if base is not None else engine_model(world)
    return mj_model_for(world, arrays, base.__copy__())


def mj_model_for(world: World, arrays: SceneArrays, model: mujoco.MjModel | None = None) -> mujoco.MjModel:
    """``model`` (default: a fresh C model of the world) with this trial's obstacles and
    friction written in."""
    m = model if model is not None else mujoco.MjModel.from_xml_string(world.mjcf)
    obstacle_poses = np.asarray(arrays.obstacle_poses, np.float64)
    half = np.asarray(arrays.obstacle_half_extents, np.float64)
    if world.num_obstacles:
        # The model was compiled with placeholder obstacles. Written-in poses only collide as
        # placed if MuJoCo stops assuming their frame equals the world body's (sameframe),
        # their bounding boxes match, and the world body's mid-phase tree (built around the
        # placeholders) is not used to cull their pairs.
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE
        m.geom_sameframe[world.obstacle_geoms] = mujoco.mjtSameFrame.mjSAMEFRAME_NONE
    for k, g in enumerate(world.obstacle_geoms):
        m.geom_pos[g] = (obstacle_poses[k, 0], obstacle_poses[k, 1], 0.0)
        yaw = obstacle_poses[k, 2]
        m.geom_quat[g] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        m.geom_size[g] = (half[k, 0], half[k, 1], world_lib.Z_HALF)
        m.geom_rbound[g] = float(np.linalg.norm(m.geom_size[g]))
        m.geom_aabb[g] = (0.0, 0.0, 0.0, half[k, 0], half[k, 1], world_lib.Z_HALF)
    scale = np.concatenate([np.ones(3), np.repeat(np.asarray(arrays.friction_scale, np.float64), 3)])
    m.dof_frictionloss[:] = world.mj_model.dof_frictionloss * scale
    if m.ntendon:  # the diagonal ground-friction tendons, two per object in object order
        m.tendon_frictionloss[:] = world.mj_model.tendon_frictionloss * np.repeat(np.asarray(arrays.friction_scale, np.float64), 2)
    return m


def simulate_c(world: World, model: mujoco.MjModel, data: mujoco.MjData, object_poses: np.ndarray,
               start: np.ndarray, end: np.ndarray) -> tuple[np.ndarray, bool, float, float]:
    """One push in MuJoCo C, one ``mj_step`` at a time: the oracle of this engine (and of MJX).

    The schedule of every engine (`common.host_mocap_controls`); host numpy in and out.
    Returns the simulated poses ``[1 + N, 3]`` (pusher first), whether the pusher touched an
    object, the final penetration and the final maximum joint speed.
    """
    start = np.asarray(start, np.float64)
    mujoco.mj_resetData(model, data)
    data.qpos[:3] = start
    data.qpos[3:] = np.asarray(object_poses, np.float64).reshape(-1)
    controls = common.host_mocap_controls(common.substep_fractions(world.physics), start[None],
                                          np.asarray(end, np.float64)[None])[0]
    if sleeps(model):
        data.mocap_pos[0] = controls[0, :3]
        data.mocap_quat[0] = controls[0, 3:]
        start_asleep(model, data, pusher_tree(world, model))
    touched = False
    for control in controls:
        data.mocap_pos[0] = control[:3]
        data.mocap_quat[0] = control[3:]
        mujoco.mj_step(model, data)
        n = data.ncon
        if n and not touched:
            geoms = data.contact.geom[:n]
            touched = bool(np.any(np.any(geoms == world.pusher_geom, axis=1) & (data.contact.dist[:n] < 0)))
    n = data.ncon
    penetration = float(max(0.0, -data.contact.dist[:n].min())) if n else 0.0
    speed = float(np.abs(data.qvel).max())
    return data.qpos.reshape(-1, 3).copy(), touched, penetration, speed


def pusher_tree(world: World, model: mujoco.MjModel) -> int:
    """The kinematic tree of the pusher in ``model``."""
    return int(model.body_treeid[model.geom_bodyid[world.pusher_geom]])


def _state_offset(model: mujoco.MjModel, component: int) -> int:
    """Offset of ``component`` (an mjtState bit) inside a full-physics state vector."""
    below = [b for b in mujoco.mjtState.__members__.values()
             if int(b) < int(component) and int(b) & int(_FULL_PHYSICS) and bin(int(b)).count("1") == 1]
    return sum(mujoco.mj_stateSize(model, b) for b in below)


class Simulator:
    """Host side of the C engine for one world: thread pool, per-thread data, model cache.

    `simulate` is the raw batched call (host numpy in and out); `host_push` is what the
    ``buffer_callback`` of `push` runs (`common.host_simulate`). Calls are serialised by a lock
    (one pool, one set of per-thread data); ``num_calls`` and ``num_simulated`` count host calls and simulated
    pushes, for tests and benchmarks.
    """

    def __init__(self, world: World, nthread: int | None = None, model_cache_size: int = 256,
                 max_chunk: int = 1024):
        # Weak: the engine maps worlds to simulators weakly, and a strong reference from the
        # value would keep every world (and its pool) alive.
        self._world = weakref.ref(world)
        self.physics = world.physics
        self.nthread = os.cpu_count() if nthread is None else int(nthread)
        if self.nthread < 1:
            raise ValueError(f"nthread: must be at least 1, got {nthread}")
        self.model_cache_size = model_cache_size
        self.max_chunk = max_chunk  # pushes per rollout call: bounds the trajectory buffer
        self.base_model = engine_model(world)
        # A sleeping model sets each push's sleep state on the host (`start_asleep`), so it steps
        # one push per rollout call, on Python threads that own one MjData and one single-thread
        # rollout each; any other model steps a whole batch per call of one pool of C threads
        # (nthread=0 runs on the calling thread: no pool to hand a single thread to).
        self._sleeping = sleeps(self.base_model)
        if self._sleeping:
            self._threads = concurrent.futures.ThreadPoolExecutor(max_workers=self.nthread)
            self._pools = [mj_rollout.Rollout(nthread=0) for _ in range(self.nthread)]
        else:
            self._pools = [mj_rollout.Rollout(nthread=self.nthread if self.nthread > 1 else 0)]
        self._datas = [mujoco.MjData(self.base_model) for _ in range(self.nthread)]
        self._models: collections.OrderedDict[bytes, mujoco.MjModel] = collections.OrderedDict()
        self._lock = threading.Lock()
        self._buffers: tuple[np.ndarray, np.ndarray] | None = None
        self.num_calls = 0
        self.num_simulated = 0

        m = self.base_model
        self.fractions = common.substep_fractions(world.physics).astype(np.float64)  # [S]
        self.nstate = mujoco.mj_stateSize(m, _FULL_PHYSICS)
        self._qpos_at = _state_offset(m, mujoco.mjtState.mjSTATE_QPOS)
        self._qvel_at = _state_offset(m, mujoco.mjtState.mjSTATE_QVEL)
        self._time_at = _state_offset(m, mujoco.mjtState.mjSTATE_TIME)
        data = mujoco.MjData(m)
        self._state0 = np.empty(self.nstate)
        mujoco.mj_getState(m, data, self._state0, _FULL_PHYSICS)
        self._pusher_tree = pusher_tree(world, m)
        # MuJoCo advances time by repeated addition; a push that ran every step ends here.
        duration = 0.0
        for _ in range(world.physics.num_substeps):
            duration += m.opt.timestep
        self._duration = duration

    @property
    def world(self) -> World:
        world = self._world()
        if world is None:
            raise RuntimeError("the world of this simulator was garbage collected")
        return world

    def close(self):
        """Stop the thread pools (also done when the simulator is collected)."""
        if self._sleeping and self._pools:
            self._threads.shutdown()
        for pool in self._pools:
            pool.close()
        self._pools = []

    # --------------------------------------------------------------------------------------
    # Models

    def model_for(self, obstacle_poses: np.ndarray, obstacle_half_extents: np.ndarray,
                  friction_scale: np.ndarray) -> mujoco.MjModel:
        """The cached model of one trial (float32 arrays ``[M, 3]``, ``[M, 2]``, ``[N]``)."""
        key = obstacle_poses.tobytes() + obstacle_half_extents.tobytes() + friction_scale.tobytes()
        model = self._models.get(key)
        if model is None:
            arrays = SceneArrays(classes=None, obstacle_poses=obstacle_poses,
                                 obstacle_half_extents=obstacle_half_extents, friction_scale=friction_scale)
            model = trial_model(self.world, arrays, self.base_model)
            self._models[key] = model
            if len(self._models) > self.model_cache_size:
                self._models.popitem(last=False)
        else:
            self._models.move_to_end(key)
        return model

    # --------------------------------------------------------------------------------------
    # Simulation

    def initial_states(self, object_poses: np.ndarray, start: np.ndarray) -> np.ndarray:
        """``[B, nstate]`` full physics states (``mjSTATE_FULLPHYSICS``) at rest, with the pusher at
        ``start [B, 3]`` and the objects at ``object_poses [B, N, 3]``: what each push steps from."""
        start = np.asarray(start, np.float64)
        batch = len(start)
        init = np.tile(self._state0, (batch, 1))
        qpos = np.concatenate([start[:, None, :], np.asarray(object_poses, np.float64)], 1).reshape(batch, -1)
        init[:, self._qpos_at:self._qpos_at + qpos.shape[1]] = qpos
        return init

    def _controls(self, start: np.ndarray, end: np.ndarray) -> np.ndarray:
        """``[B, S, 7]`` mocap position and quaternion per substep, as in `simulate_c`."""
        return common.host_mocap_controls(self.fractions, start, end)

    def _trajectory_buffers(self, batch: int) -> tuple[np.ndarray, np.ndarray]:
        steps = self.physics.num_substeps
        if self._buffers is None or self._buffers[0].shape[0] < batch:
            self._buffers = (np.empty((batch, steps, self.nstate)), np.empty((batch, steps, self.base_model.nsensordata)))
        state, sensor = self._buffers
        return state[:batch], sensor[:batch]

    def simulate(self, models: list[mujoco.MjModel], object_poses: np.ndarray, start: np.ndarray,
                 end: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step B pushes in MuJoCo C on the pool; the batched counterpart of `simulate_c`.

        Args:
          models: B models (one per push; pushes of a trial share one).
          object_poses: ``[B, N, 3]`` object poses before the push.
          start, end: ``[B, 3]`` pusher pose before the push and its commanded target.

        Returns:
          poses ``[B, 1 + N, 3]`` float64 (pusher first), touched ``[B]`` bool, penetration
          ``[B]`` and max joint speed ``[B]`` float64 (inf where the push diverged).
        """
        batch = len(models)
        start = np.asarray(start, np.float64)
        end = np.asarray(end, np.float64)
        init = self.initial_states(object_poses, start)
        control = self._controls(start, end)
        steps, nq, nv = self.physics.num_substeps, self.base_model.nq, self.base_model.nv
        final = np.empty((batch, self.nstate))
        touched = np.empty(batch, bool)
        last_dist = np.empty(batch)
        with self._lock:
            for lo in range(0, batch, self.max_chunk):
                hi = min(batch, lo + self.max_chunk)
                state, sensor = self._trajectory_buffers(hi - lo)
                if self._sleeping:
                    self._rollout_asleep(models[lo:hi], init[lo:hi], control[lo:hi], state, sensor)
                else:
                    # chunk_size=1: a push costs ~1 ms, far above the pool's per-job overhead, and
                    # the finest granularity balances threads best.
                    self._pools[0].rollout(models[lo:hi], self._datas, init[lo:hi], control[lo:hi],
                                           control_spec=_CONTROL_SPEC, skip_checks=True, nstep=steps,
                                           state=state, sensordata=sensor, chunk_size=1)
                final[lo:hi] = state[:, -1]
                touched[lo:hi] = np.any(sensor[:, :, 0] < 0, axis=1)
                last_dist[lo:hi] = sensor[:, -1, 1]
            self.num_simulated += batch
        poses = final[:, self._qpos_at:self._qpos_at + nq].reshape(batch, -1, 3)
        speed = np.abs(final[:, self._qvel_at:self._qvel_at + nv]).max(axis=1)
        speed = np.where(final[:, self._time_at] == self._duration, speed, np.inf)
        penetration = np.where(last_dist < 0, -last_dist, 0.0)
        return poses, touched, penetration, speed

    def _rollout_asleep(self, models, init, control, state, sensor):
        """The rollout of `simulate` for a sleeping model, into ``state`` and ``sensor``: on each
        thread, one push at a time, set up by `start_asleep` and stepped by a single-threaded
        rollout. Threads take the next push as they finish one; a push's result does not depend
        on which thread steps it, since its sleep state is written afresh."""
        steps = self.physics.num_substeps
        taken = itertools.count()

        def work(k: int):
            data, pool = self._datas[k], self._pools[k]
            while (i := next(taken)) < len(models):
                model = models[i]
                mujoco.mj_setState(model, data, init[i], _FULL_PHYSICS)
                data.mocap_pos[0] = control[i, 0, :3]
                data.mocap_quat[0] = control[i, 0, 3:]
                start_asleep(model, data, self._pusher_tree)
                pool.rollout([model], [data], init[i:i + 1], control[i:i + 1], control_spec=_CONTROL_SPEC,
                             skip_checks=True, nstep=steps, state=state[i:i + 1], sensordata=sensor[i:i + 1],
                             chunk_size=1)

        workers = min(self.nthread, len(models))
        for future in [self._threads.submit(work, k) for k in range(workers)]:
            future.result()

    def host_push(self, obstacle_poses, obstacle_half_extents, friction_scale, object_poses, pusher_pose, end, skip):
        """The host callback's body: any leading batch axes (size 1 where unbatched).

        Returns poses ``[*batch, 1 + N, 3]`` float32, touched ``[*batch]`` bool, penetration
        and speed ``[*batch]`` float32. Pushes marked ``skip`` (blocked or contact-free) are not
        simulated: they return their input poses, no contact and no penetration (the engine
        finishes them in JAX; a contact-free push leaves a valid state valid).
        """
        args = [np.asarray(a) for a in (obstacle_poses, obstacle_half_extents, friction_scale,
                                        object_poses, pusher_pose, end, skip)]
        leads = [a.shape[:a.ndim - k] for a, k in zip(args, _CORE_NDIM)]
        batch_shape = np.broadcast_shapes(*leads)

        def flat(a, k, shape):  # broadcast the batch axes to `shape`, then flatten them
            core = a.shape[a.ndim - k:]
            return np.broadcast_to(a, shape + core).reshape((math.prod(shape),) + core)

        # Pushes of one trial share a model: group them by their trial arrays (`common.host_simulate`
        # packs every push with its trial's), so a call looks up one model per distinct trial.
        trials = [flat(a, k, batch_shape) for a, k in zip(args[:_NUM_TRIAL_ARGS], _CORE_NDIM)]
        rows = np.concatenate([t.reshape(len(t), -1) for t in trials], 1)
        if len(rows) and (rows == rows[:1]).all():  # one trial's pushes, the common call: skip the sort (~0.25 ms)
            first, trial_of_push = np.zeros(1, int), np.zeros(len(rows), int)
        else:
            _, first, trial_of_push = np.unique(rows, axis=0, return_index=True, return_inverse=True)
            trial_of_push = trial_of_push.reshape(-1)
        trials = [t[first] for t in trials]
        objects, start, target, is_skipped = (flat(a, k, batch_shape) for a, k in
                                              zip(args[_NUM_TRIAL_ARGS:], _CORE_NDIM[_NUM_TRIAL_ARGS:]))
        size = len(trial_of_push)
        poses = np.concatenate([start[:, None, :], objects], 1).astype(np.float32)
        touched = np.zeros(size, bool)
        penetration = np.zeros(size, np.float32)
        speed = np.zeros(size, np.float32)
        run = np.flatnonzero(~is_skipped)
        with self._lock:
            self.num_calls += 1
            models = {}
            for t in np.unique(trial_of_push[run]):
                models[t] = self.model_for(trials[0][t], trials[1][t], trials[2][t])
        if run.size:
            sim_poses, sim_touched, sim_pen, sim_speed = self.simulate(
                [models[t] for t in trial_of_push[run]], objects[run], start[run], target[run])
            poses[run] = sim_poses
            touched[run] = sim_touched
            penetration[run] = sim_pen
            speed[run] = sim_speed
        core = poses.shape[1:]
        return (poses.reshape(batch_shape + core), touched.reshape(batch_shape),
                penetration.reshape(batch_shape), speed.reshape(batch_shape))


class MujocoEngine:
    """The C-engine transition, called like every engine: ``(world, arrays, state, action)``.

    Holds one `Simulator` per world (created on first use, at trace time, and dropped with
    the world). ``nthread`` defaults to ``os.cpu_count()``.

    ``skip_contact_free``: a push whose pusher path clears every object by
    `world.CONTACT_FREE_SLACK` (`world.push_touches_nothing`) is answered without simulation,
    as the simulation would answer it: the pusher at its target, the objects where they were,
    no contact. Simulated, such a push moves the resting objects by at most a few tenths of a
    millimetre (tests/test_contact_free.py). Off by default, because it makes the engine differ
    from its oracle `simulate_c` by those amounts. The usual way to ask for it is a planning
    model (`episode.PlannerConfig.planning_physics`) whose ``physics.skip_contact_free`` is on:
    the search then skips those pushes, and the executed push is still simulated. Such a push
    costs about 80 % of one that touches something (measured on one search's pushes: a step's
    work is mostly the same for both, the ground's friction rows of every joint and the
    collision pass). Every engine answers such a world's contact-free pushes so.
    """

    def __init__(self, nthread: int | None = None, model_cache_size: int = 256, max_chunk: int = 1024,
                 skip_contact_free: bool = False):
        self.nthread = nthread
        self.model_cache_size = model_cache_size
        self.max_chunk = max_chunk
        self.skip_contact_free = skip_contact_free
        self._simulators: weakref.WeakKeyDictionary[World, Simulator] = weakref.WeakKeyDictionary()
        # Reentrant: a world's finalizer (`_retire`) may run during a garbage collection that
        # starts while this thread holds the lock.
        self._lock = threading.RLock()
        self._retired = 0  # pushes simulated by the simulators of worlds that are gone

    def simulator(self, world: World) -> Simulator:
        """The host simulator of ``world`` for this engine."""
        with self._lock:
            sim = self._simulators.get(world)
            if sim is None:
                sim = Simulator(world, self.nthread, self.model_cache_size, self.max_chunk)
                self._simulators[world] = sim
                weakref.finalize(world, self._retire, sim)
            return sim

    def _retire(self, sim: Simulator):
        with self._lock:
            self._retired += sim.num_simulated

    @property
    def num_simulated(self) -> int:
        """Pushes simulated so far by this engine, over every world it has seen."""
        with self._lock:
            return self._retired + sum(sim.num_simulated for sim in self._simulators.values())

    def __call__(self, world: World, arrays: SceneArrays, state: WorldState,
                 action: jax.Array) -> tuple[WorldState, PushInfo]:
        """The transition Gamma(x, a) for one instance (Sec. V-A), simulated in MuJoCo C.

        Same contract as `engines.mjx.push`: a blocked push is not simulated and comes back
        unchanged and invalid; otherwise the result is valid unless an object left the
        workspace, objects are jammed deeper than the tolerance, or the physics diverged.
        """
        blocked = world_lib.path_blocked(world, arrays, state.pusher_pose, action)
        end = world_lib.target_pose(world, state.pusher_pose, action)
        free = common.contact_free(world, state, end, blocked, always=self.skip_contact_free)
        out = common.host_simulate(self.simulator(world).host_push, world, arrays, state, end, blocked | free)
        # The host returns an unsimulated push as it came in; a contact-free one ends at its target.
        poses, touched, penetration, speed = common.contact_free_result(free, state, end, *out)
        return common.finish_push(world, state, blocked, poses, touched, penetration, speed)


def make_push(nthread: int | None = None, model_cache_size: int = 256, max_chunk: int = 1024,
              skip_contact_free: bool = False) -> MujocoEngine:
    """A C-engine ``push`` with its own thread pools: ``nthread`` C threads per world.

    ``model_cache_size`` trial models are kept (LRU); ``max_chunk`` pushes go to the pool per
    rollout call, which bounds the recorded trajectories to ``max_chunk x S x nstate`` doubles.
    ``skip_contact_free=True`` answers contact-free pushes without simulating them (see `MujocoEngine`).
    """
    return MujocoEngine(nthread, model_cache_size, max_chunk, skip_contact_free)


push = make_push()
"""The C-engine transition with ``os.cpu_count()`` threads; a drop-in for `engines.mjx.push`."""
