"""The push transition Gamma simulated by Box2D, the paper's physics engine (Sec. V-A).

The paper plans and executes in Box2D; our other engines are MuJoCo's. This engine lets a
study hold everything else fixed (scenes, search, reward, closed loop) and change only the
transition model, to see which results depend on it. It has the signature and outputs of
every engine's push (`engines.mjx.push`), written for ONE instance; ``jax.vmap(push)`` becomes
one host call per batch (JAX's ``buffer_callback``, `common.host_simulate`), which
simulates the pushes one after the other on the calling thread (Box2D holds the GIL). So it
is a reference to compare against, not a fast engine: about 2 ms a push on one core, the search included
(studies/box2d/README.md: 63 s per action of a 16-lane batch of 32,000 pushes).

Model (what a top-down Box2D world needs, with the same `world.PhysicsConfig` numbers as the
MuJoCo model where they have a meaning here):

* Units: Box2D is tuned for bodies of 0.1-10 units (its contact slop is 5e-3 units and its
  polygon skin 1e-2 units), so the world is simulated in centimetres (`SCALE`): a 2.5 cm cube
  is 2.5 units, and the skin is 0.1 mm.
* Objects are dynamic bodies made of their `scene.box_parts` (the body origin is the area
  centroid, as in our MJCF), mass ``object_mass`` per cube area, their own rotational inertia
  (no armature: Box2D's sequential impulses need none), no gravity.
* Ground friction: one friction joint per object to a static ground body (Box2D's top-down
  friction), with the largest force ``mass * ground_friction * friction_scale`` and the
  largest torque that force times the footprint's mean radius, as the MuJoCo model's hinge.
  Box2D clamps the force's magnitude, so it is isotropic Coulomb friction (the MuJoCo model's
  slide joints bound each component: a square).
* Contacts: Coulomb friction ``contact_friction`` between objects, pusher and obstacles
  (Box2D's mixing, the geometric mean, gives the same number), no restitution.
* The pusher is a kinematic body following the smoothstep path of the push schedule exactly
  (`common.substep_fractions` without the lead that MuJoCo's weld needs), over
  ``push_steps`` steps of ``timestep``, then ``settle_steps`` at rest: the MuJoCo engines'
  schedule. Box2D steps with `VELOCITY_ITERATIONS` and `POSITION_ITERATIONS`; the MuJoCo
  solver fields of `PhysicsConfig` do not apply.
* Every push is simulated in a fresh Box2D world, so its result depends on its own inputs
  only (no warm-start impulses or contact caches carry over from another push).

Outputs: the final poses, whether the pusher touched an object at any step, the deepest
penetration between two touching shapes at the end (separating-axis depth of their
polygons), and the largest final joint speed; `common.finish_push` judges validity as for
every engine.
"""

from __future__ import annotations

import math
import threading
import weakref

import jax
import numpy as np

from pushsort_jax import scene as scene_lib
from pushsort_jax import world as world_lib
from pushsort_jax.engines import common
from pushsort_jax.world import PushInfo, SceneArrays, World, WorldState

try:
    import Box2D as _b2
except ImportError as err:  # optional: pip install -e ".[box2d]"
    _b2 = None
    _IMPORT_ERROR = str(err)
else:
    _IMPORT_ERROR = None

SCALE = 100.0
"""Box2D units per metre: the world is simulated in centimetres."""
VELOCITY_ITERATIONS = 8
POSITION_ITERATIONS = 3
"""Box2D's recommended solver iterations (its testbed's defaults)."""

_CORE_NDIM = common.HOST_CORE_NDIM


def availability() -> str | None:
    """None when Box2D can be imported, else the one-line reason and what to install."""
    if _b2 is None:
        return f"engine 'box2d' needs the Box2D package ({_IMPORT_ERROR}): pip install -e '.[box2d]'"
    return None


def path_fractions(physics: world_lib.PhysicsConfig) -> np.ndarray:
    """``[num_substeps]`` fraction of the push reached at the end of each step: the smoothstep
    path itself (a kinematic body needs no feedforward lead), 1 during the settle steps."""
    u = np.minimum(np.arange(1, physics.num_substeps + 1) / physics.push_steps, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _sat_depth(a, b) -> float:
    """Penetration depth (>= 0) of two convex polygons, lists of ``(x, y)``: the smallest
    overlap over the edge normals of both (the separating-axis theorem); 0 if they are apart.
    Plain Python: the polygons have 4 vertices, where numpy's per-call cost dominates."""
    depth = math.inf
    for poly in (a, b):
        k = len(poly)
        for i in range(k):
            (x0, y0), (x1, y1) = poly[i], poly[(i + 1) % k]
            nx, ny = y1 - y0, x0 - x1
            norm = math.hypot(nx, ny)
            nx, ny = nx / norm, ny / norm
            pa = [x * nx + y * ny for x, y in a]
            pb = [x * nx + y * ny for x, y in b]
            overlap = min(max(pa) - min(pb), max(pb) - min(pa))
            if overlap <= 0.0:
                return 0.0
            depth = min(depth, overlap)
    return depth


def _polygon(fixture) -> list[tuple[float, float]]:
    transform = fixture.body.transform
    return [tuple(transform * v) for v in fixture.shape.vertices]


class Simulator:
    """Host side of the Box2D engine for one world: builds and steps one push at a time."""

    def __init__(self, world: World):
        if _b2 is None:
            raise ValueError(availability())
        physics = world.physics
        self.physics = physics
        self.shapes = world.layout.shapes
        self.pusher_half = tuple(SCALE * h for h in world.layout.pusher_half_extents)
        self.dt = physics.timestep
        self.fractions = path_fractions(physics)
        cube_area = scene_lib.CUBE_SIZE**2
        self.parts = [scene_lib.box_parts(s) for s in self.shapes]
        self.masses = [physics.object_mass * scene_lib.shape_area(s) / cube_area for s in self.shapes]
        self.radii = [world_lib.mean_radius(s) for s in self.shapes]
        self.friction = physics.contact_friction
        self._lock = threading.Lock()
        self.num_calls = 0
        self.num_simulated = 0

    def _build(self, obstacle_poses, obstacle_half, friction_scale, objects, pusher):
        b2 = _b2
        w = b2.b2World(gravity=(0.0, 0.0), doSleep=False)
        ground = w.CreateStaticBody(position=(0.0, 0.0))
        for pose, half in zip(obstacle_poses, obstacle_half):
            ground.CreatePolygonFixture(
                box=(SCALE * float(half[0]), SCALE * float(half[1]),
                     (SCALE * float(pose[0]), SCALE * float(pose[1])), float(pose[2])),
                friction=self.friction, restitution=0.0)
        g_units = self.physics.ground_friction * SCALE  # m/s^2 -> cm/s^2
        bodies = []
        for i, pose in enumerate(objects):
            body = w.CreateDynamicBody(position=(SCALE * float(pose[0]), SCALE * float(pose[1])),
                                       angle=float(pose[2]), linearDamping=0.0, angularDamping=0.0)
            area = sum(4 * hx * hy for _, _, hx, hy in self.parts[i]) * SCALE**2
            for cx, cy, hx, hy in self.parts[i]:
                body.CreatePolygonFixture(box=(SCALE * hx, SCALE * hy, (SCALE * cx, SCALE * cy), 0.0),
                                          density=self.masses[i] / area, friction=self.friction,
                                          restitution=0.0)
            force = self.masses[i] * g_units * float(friction_scale[i])
            w.CreateFrictionJoint(bodyA=ground, bodyB=body, localAnchorA=body.position,
                                  localAnchorB=(0.0, 0.0), maxForce=force,
                                  maxTorque=force * SCALE * self.radii[i], collideConnected=True)
            bodies.append(body)
        p = w.CreateKinematicBody(position=(SCALE * float(pusher[0]), SCALE * float(pusher[1])),
                                  angle=float(pusher[2]))
        p.CreatePolygonFixture(box=self.pusher_half, friction=self.friction, restitution=0.0)
        return w, bodies, p

    def simulate_one(self, obstacle_poses, obstacle_half, friction_scale, objects, start, end):
        """One push; returns poses ``[1 + N, 3]`` (pusher first, m), touched, penetration (m),
        largest final speed (m/s or rad/s)."""
        w, bodies, p = self._build(obstacle_poses, obstacle_half, friction_scale, objects, start)
        start = np.asarray(start, np.float64)
        end = np.asarray(end, np.float64)
        dyaw = math.atan2(math.sin(end[2] - start[2]), math.cos(end[2] - start[2]))
        delta = np.array([end[0] - start[0], end[1] - start[1], dyaw])
        touched = False
        previous = 0.0
        for f in self.fractions:
            v = (f - previous) * delta / self.dt
            previous = f
            p.linearVelocity = (SCALE * v[0], SCALE * v[1])
            p.angularVelocity = v[2]
            w.Step(self.dt, VELOCITY_ITERATIONS, POSITION_ITERATIONS)
            if not touched:
                touched = any(edge.contact.touching for edge in p.contacts)
        poses = np.empty((1 + len(bodies), 3))
        speed = 0.0
        for k, body in enumerate([p] + bodies):
            poses[k] = (body.position[0] / SCALE, body.position[1] / SCALE, body.angle)
            if k:
                speed = max(speed, abs(body.linearVelocity[0]) / SCALE, abs(body.linearVelocity[1]) / SCALE,
                            abs(body.angularVelocity))
        penetration = 0.0
        for contact in w.contacts:
            if contact.touching:
                depth = _sat_depth(_polygon(contact.fixtureA), _polygon(contact.fixtureB))
                penetration = max(penetration, depth / SCALE)
        return poses, touched, penetration, speed

    def host_push(self, obstacle_poses, obstacle_half_extents, friction_scale, object_poses, pusher_pose, end, skip):
        """The host callback's body: any leading batch axes (size 1 where unbatched)."""
        args = [np.asarray(a) for a in (obstacle_poses, obstacle_half_extents, friction_scale,
                                        object_poses, pusher_pose, end, skip)]
        leads = [a.shape[:a.ndim - k] for a, k in zip(args, _CORE_NDIM)]
        batch_shape = np.broadcast_shapes(*leads)
        size = math.prod(batch_shape)

        def flat(a, k):
            core = a.shape[a.ndim - k:]
            return np.broadcast_to(a, batch_shape + core).reshape((size,) + core)

        obst, half, scale, objects, start, target, skipped = (flat(a, k) for a, k in zip(args, _CORE_NDIM))
        poses = np.concatenate([start[:, None, :], objects], 1).astype(np.float32)
        touched = np.zeros(size, bool)
        penetration = np.zeros(size, np.float32)
        speed = np.zeros(size, np.float32)
        with self._lock:
            self.num_calls += 1
            for i in np.flatnonzero(~skipped):
                out = self.simulate_one(obst[i], half[i], scale[i], objects[i], start[i], target[i])
                poses[i], touched[i], penetration[i], speed[i] = out
                self.num_simulated += 1
        core = poses.shape[1:]
        return (poses.reshape(batch_shape + core), touched.reshape(batch_shape),
                penetration.reshape(batch_shape), speed.reshape(batch_shape))


class Box2DEngine:
    """The Box2D transition, called like every engine: ``(world, arrays, state, action)``.

    Holds one `Simulator` per world (created on first use, at trace time, dropped with the world).
    """

    def __init__(self):
        # Weak keys, as the C engine's: a simulator keeps no reference to its world, and goes with it.
        self._simulators: weakref.WeakKeyDictionary[World, Simulator] = weakref.WeakKeyDictionary()
        self._lock = threading.Lock()

    def simulator(self, world: World) -> Simulator:
        with self._lock:
            sim = self._simulators.get(world)
            if sim is None:
                sim = Simulator(world)
                self._simulators[world] = sim
            return sim

    def __call__(self, world: World, arrays: SceneArrays, state: WorldState,
                 action: jax.Array) -> tuple[WorldState, PushInfo]:
        """Gamma(x, a) for one instance (Sec. V-A) in Box2D, judged by `common.finish_push` as
        every engine's push is (blocked pushes come back unsimulated and invalid)."""
        blocked = world_lib.path_blocked(world, arrays, state.pusher_pose, action)
        end = world_lib.target_pose(world, state.pusher_pose, action)
        free = common.contact_free(world, state, end, blocked)
        out = common.host_simulate(self.simulator(world).host_push, world, arrays, state, end, blocked | free)
        poses, touched, penetration, speed = common.contact_free_result(free, state, end, *out)
        return common.finish_push(world, state, blocked, poses, touched, penetration, speed)


push = Box2DEngine()
"""The Box2D transition; a drop-in for `engines.mjx.push` (needs the Box2D package)."""
