"""The MJCF builder and the compiled world: a scene's layout (`Layout`: the object shapes and
obstacles that fix a model's geoms) compiled with a `physics.PhysicsConfig` into MJCF and a MuJoCo
model (`World`, `make_world`), and the per-trial pytrees a push takes (`SceneArrays`, `WorldState`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from pushsort_jax import scene as scene_lib
from pushsort_jax.actions import action_table
from pushsort_jax.physics import PhysicsConfig
from pushsort_jax.pytree import pytree_dataclass
from pushsort_jax.scene import SceneSpec

Z_HALF = 0.0125
"""Half-height of every geom (a cube is 2.5 cm tall); geom_rbound, which MJX culls by, stays planar-sized."""


# ----------------------------------------------------------------------------------------
# Pytrees


@pytree_dataclass
class WorldState:
    """The compact state x of Sec. II: what a search tree stores per node.

    Attributes:
      object_poses: ``[N, 3]`` pose ``(x, y, yaw)`` of every object.
      pusher_pose: ``[3]`` pose of the pusher.
    """

    object_poses: jax.Array
    pusher_pose: jax.Array


@pytree_dataclass
class SceneArrays:
    """Per-trial data of a scene that is not state: classes, obstacles, friction.

    Attributes:
      classes: ``[N]`` int32 class of each object.
      obstacle_poses: ``[M, 3]`` pose of each obstacle.
      obstacle_half_extents: ``[M, 2]`` half sizes of each obstacle.
      friction_scale: ``[N]`` multiplier of each object's ground friction (1 = nominal); the
        noise experiment (Table III) perturbs it in the executed model only.
    """

    classes: jax.Array
    obstacle_poses: jax.Array
    obstacle_half_extents: jax.Array
    friction_scale: jax.Array


# ----------------------------------------------------------------------------------------
# MJCF


@dataclasses.dataclass(frozen=True)
class Layout:
    """What fixes the compiled model: object shapes, obstacle count, workspace, pusher.

    ``pusher_margin``: how far the pusher may move beyond the workspace's edges
    (`scene.PusherSpec.margin`; the MJCF has no walls, so it only changes `path_blocked`).
    """

    shapes: tuple[str, ...]
    num_obstacles: int
    workspace: tuple[float, float]
    pusher_half_extents: tuple[float, float]
    pusher_margin: float = 0.0

    @classmethod
    def of(cls, spec: SceneSpec) -> "Layout":
        return cls(spec.shapes, len(spec.obstacles), spec.workspace, spec.pusher.half_extents,
                   float(spec.pusher.margin))

    @property
    def pusher_region(self) -> tuple[float, float]:
        """``(width, height)`` of the centred region the pusher must stay in."""
        w, h = self.workspace
        return (w + 2 * self.pusher_margin, h + 2 * self.pusher_margin)


def mean_radius(shape: str) -> float:
    """Mean distance of the footprint's area from its centroid: the lever arm of its rotational
    ground friction (the MuJoCo hinge's frictionloss, the Box2D friction joint's torque)."""
    parts = scene_lib.box_parts(shape)
    g = np.linspace(-1, 1, 41)
    total, weight = 0.0, 0.0
    for cx, cy, hx, hy in parts:
        xs, ys = np.meshgrid(cx + g * hx, cy + g * hy)
        total += np.hypot(xs, ys).sum() * hx * hy
        weight += xs.size * hx * hy
    return total / weight


def _rot_inertia(shape: str, mass: float) -> float:
    parts = scene_lib.box_parts(shape)
    area = sum(4 * hx * hy for _, _, hx, hy in parts)
    inertia = 0.0
    for cx, cy, hx, hy in parts:
        m = mass * 4 * hx * hy / area
        inertia += m * ((2 * hx) ** 2 + (2 * hy) ** 2) / 12 + m * (cx * cx + cy * cy)
    return inertia


def build_mjcf(layout: Layout, physics: PhysicsConfig) -> str:
    """MJCF of a layout. Bodies sit at the origin; ``qpos`` carries every pose."""
    p = physics
    tc = p.contact_timeconst * p.timestep
    # The contacts' impedance (solref, solimp), which hard ground friction shares.
    contact_solref = f"{tc} {p.contact_dampratio}"
    contact_solimp = f'{" ".join(map(str, p.contact_solimp))} 0.5 2'
    cube_area = scene_lib.shape_area("cube")
    lines = [
        '<mujoco model="pushsort">',
        f'  <option timestep="{p.timestep}" gravity="0 0 0" iterations="{p.solver_iterations}" '
        f'ls_iterations="{p.ls_iterations}" solver="Newton" cone="{p.cone}" integrator="Euler">',
        '    <flag warmstart="disable"/>',
        "  </option>",
    ]
    custom = []
    if p.max_geom_pairs is not None:
        custom.append(f'    <numeric name="max_geom_pairs" data="{p.max_geom_pairs}"/>')
    if p.max_contact_points is not None:
        custom.append(f'    <numeric name="max_contact_points" data="{p.max_contact_points}"/>')
    if custom:
        lines += ["  <custom>", *custom, "  </custom>"]
    lines += [
        "  <default>",
        # Contacts: hard impedance (d close to 1) so that pushed objects keep the pusher's
        # speed instead of letting it sink in; contype/conaffinity keep the pusher out of
        # obstacles (its path is checked geometrically instead).
        f'    <geom condim="{p.condim}" friction="{p.contact_friction} 0.005 0.0001" '
        f'solref="{contact_solref}" solimp="{contact_solimp}"/>',
        "  </default>",
        "  <worldbody>",
    ]
    for k in range(layout.num_obstacles):
        # Placeholder geometry: obstacle poses and sizes are written per trial.
        lines.append(
            f'    <geom name="obstacle{k}" type="box" size="0.01 0.01 {Z_HALF}" pos="{10 + k} 10 0" '
            'contype="0" conaffinity="1" rgba="0.4 0.4 0.4 1"/>'
        )
    lines.append('    <body name="pusher_target" mocap="true"/>')
    phx, phy = layout.pusher_half_extents
    lines += [
        '    <body name="pusher">',
        # Heavy armature: contact forces cannot deflect the pusher, the weld alone moves it.
        f'      <joint name="pusher_x" type="slide" axis="1 0 0" armature="{p.pusher_armature}"/>',
        f'      <joint name="pusher_y" type="slide" axis="0 1 0" armature="{p.pusher_armature}"/>',
        f'      <joint name="pusher_yaw" type="hinge" axis="0 0 1" armature="{p.pusher_armature * 0.01}"/>',
        f'      <geom name="pusher" type="box" size="{phx} {phy} {Z_HALF}" mass="{p.pusher_mass}" '
        'contype="2" conaffinity="1" rgba="0.1 0.1 0.1 1"/>',
        "    </body>",
    ]
    # The ground friction rows' impedance: MuJoCo's soft default, or the contacts' stiff one.
    friction_tc = tc if p.ground_friction_timeconst is None else p.ground_friction_timeconst * p.timestep
    friction_solref = f"{friction_tc} {p.contact_dampratio}"
    hard = f' solreffriction="{friction_solref}" solimpfriction="{contact_solimp}"' if p.ground_friction_hard else ""
    tendons = []
    for i, shape in enumerate(layout.shapes):
        area = scene_lib.shape_area(shape)
        mass = p.object_mass * area / cube_area
        friction = p.ground_friction * mass
        # Sliding friction per direction: the square of two joints, or the octagon of the joints
        # and two diagonal tendons, each pi/8 of the force (the octagon's mean width is then
        # that of the disc of radius `friction`).
        sliding = friction if p.ground_friction_directions == 2 else friction * math.pi / 8
        if p.ground_friction_directions == 4:
            r = math.sqrt(0.5)
            for k, sign in enumerate((1, -1)):
                tendons += [f'    <fixed name="object{i}_diagonal{k}" frictionloss="{sliding}"{hard}>',
                            f'      <joint joint="object{i}_x" coef="{r}"/>',
                            f'      <joint joint="object{i}_y" coef="{sign * r}"/>',
                            "    </fixed>"]
        armature = p.hinge_armature_ratio * _rot_inertia(shape, mass)
        lines += [
            f'    <body name="object{i}">',
            f'      <joint name="object{i}_x" type="slide" axis="1 0 0" frictionloss="{sliding}"{hard} damping="{0.1 * mass}"/>',
            f'      <joint name="object{i}_y" type="slide" axis="0 1 0" frictionloss="{sliding}"{hard} damping="{0.1 * mass}"/>',
            f'      <joint name="object{i}_yaw" type="hinge" axis="0 0 1" frictionloss="{friction * mean_radius(shape)}"{hard} '
            f'armature="{armature}" damping="{0.1 * mass * mean_radius(shape) ** 2}"/>',
        ]
        parts = scene_lib.box_parts(shape)
        for j, (cx, cy, hx, hy) in enumerate(parts):
            part_mass = mass * 4 * hx * hy / area
            lines.append(
                f'      <geom name="object{i}_{j}" type="box" pos="{cx} {cy} 0" size="{hx} {hy} {Z_HALF}" '
                f'mass="{part_mass}" contype="1" conaffinity="3"/>'
            )
        lines.append("    </body>")
    lines.append("  </worldbody>")
    if tendons:
        lines += ["  <tendon>", *tendons, "  </tendon>"]
    lines += [
        "  <equality>",
        f'    <weld body1="pusher_target" body2="pusher" solref="{tc} 1" solimp="0.99 0.999 0.001 0.5 2"/>',
        "  </equality>",
        "</mujoco>",
    ]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------
# The compiled world


@dataclasses.dataclass(frozen=True, eq=False)
class World:
    """A compiled layout: the MuJoCo model plus index tables resolved once.

    Hashable by identity, so it can be closed over or passed as a static argument.
    """

    layout: Layout
    physics: PhysicsConfig
    mjcf: str
    mj_model: mujoco.MjModel
    obstacle_geoms: np.ndarray  # [M] geom ids
    pusher_geom: int
    object_geoms: np.ndarray  # [G] geom ids of all object parts
    geom_object: np.ndarray  # [ngeom] object index of a geom, -1 otherwise
    outlines: np.ndarray  # [N, 4, 2] footprint-hull vertices in each object's frame
    actions: np.ndarray  # [10, 3]

    @property
    def num_objects(self) -> int:
        return len(self.layout.shapes)

    @property
    def num_obstacles(self) -> int:
        return self.layout.num_obstacles


def make_world(layout: Layout | SceneSpec, physics: PhysicsConfig = PhysicsConfig()) -> World:
    """Compile a layout (or the layout of a scene) once: MJCF, MjModel, index tables.

    Engines derive their own models from it on first use (`engines.mjx` its mjx.Model).
    """
    if isinstance(layout, SceneSpec):
        layout = Layout.of(layout)
    xml = build_mjcf(layout, physics)
    mj_model = mujoco.MjModel.from_xml_string(xml)
    name = lambda t, n: mujoco.mj_name2id(mj_model, t, n)
    obstacle_geoms = np.array(
        [name(mujoco.mjtObj.mjOBJ_GEOM, f"obstacle{k}") for k in range(layout.num_obstacles)], dtype=np.int32
    )
    geom_object = np.full(mj_model.ngeom, -1, dtype=np.int32)
    object_geoms = []
    for i, shape in enumerate(layout.shapes):
        for j in range(len(scene_lib.box_parts(shape))):
            g = name(mujoco.mjtObj.mjOBJ_GEOM, f"object{i}_{j}")
            geom_object[g] = i
            object_geoms.append(g)
    outlines = np.stack([scene_lib.shape_outline(s) for s in layout.shapes]).astype(np.float32)
    return World(
        layout=layout,
        physics=physics,
        mjcf=xml,
        mj_model=mj_model,
        obstacle_geoms=obstacle_geoms,
        pusher_geom=name(mujoco.mjtObj.mjOBJ_GEOM, "pusher"),
        object_geoms=np.array(object_geoms, dtype=np.int32),
        geom_object=geom_object,
        outlines=outlines,
        actions=action_table(),
    )


def shared_layout(layouts: Sequence[Layout]) -> Layout | None:
    """The layout whose world runs scenes of all ``layouts``: theirs, with the most obstacle slots any of
    them has (the others' slots parked, `scene_arrays`); None if they differ in anything else (object
    shapes, workspace, pusher), or if some have no obstacles and others do: MuJoCo C collides the objects
    of a world with obstacles otherwise (`engines.mujoco_c.mj_model_for` turns its midphase off). Warp's
    contact buffer grows with the slots, so a scene that overflows it in its own world may not in a
    wider one."""
    if not layouts:
        raise ValueError("layouts: need at least one layout")
    if len({layout.num_obstacles > 0 for layout in layouts}) > 1:
        return None
    most = max(layout.num_obstacles for layout in layouts)
    widened = {dataclasses.replace(layout, num_obstacles=most) for layout in layouts}
    return widened.pop() if len(widened) == 1 else None


@functools.lru_cache(maxsize=16)
def cached_world(layout: Layout, physics: PhysicsConfig = PhysicsConfig()) -> World:
    """`make_world` once per (layout, physics) and process: programs keyed by the World
    (which hashes by identity) then compile once however often a layout comes back."""
    return make_world(layout, physics)


def initial_state(spec: SceneSpec) -> WorldState:
    """The compact state of a scene's initial configuration."""
    return WorldState(
        object_poses=jnp.asarray(spec.object_poses, dtype=jnp.float32),
        pusher_pose=jnp.asarray(spec.pusher.pose, dtype=jnp.float32),
    )


PARKED_OBSTACLE_POSE = (100.0, 100.0, 0.0)
"""Where an obstacle slot that a scene leaves empty sits (`scene_arrays`' ``num_obstacles``): 100 m off,
so that no push, hull test (Eq. 2) or pixel of I(x) reaches it and its term of Eq. (5),
ln(1 - exp(-lambda d^2)), is exactly 0 in float32 for any lambda above 1e-3 m^-2 (the default is 100).
One compiled world then runs scenes of fewer obstacles."""
PARKED_OBSTACLE_HALF_EXTENTS = (0.0125, 0.0125)


def park_obstacles(arrays: SceneArrays, num_obstacles: int) -> SceneArrays:
    """``arrays`` in a world of ``num_obstacles`` obstacle slots (at least its own obstacles): the slots
    past its obstacles parked at `PARKED_OBSTACLE_POSE`."""
    m = arrays.obstacle_poses.shape[0]
    if isinstance(num_obstacles, bool) or not isinstance(num_obstacles, (int, np.integer)) or num_obstacles < m:
        raise ValueError(f"num_obstacles: need an int of at least the scene's {m} obstacles, got {num_obstacles!r}")
    spare = int(num_obstacles) - m
    pad = lambda x, value: jnp.asarray(np.concatenate(  # noqa: E731
        [np.asarray(x, np.float32), np.tile(np.float32(value), (spare, 1))]))
    return arrays.replace(obstacle_poses=pad(arrays.obstacle_poses, PARKED_OBSTACLE_POSE),
                          obstacle_half_extents=pad(arrays.obstacle_half_extents, PARKED_OBSTACLE_HALF_EXTENTS))


def scene_arrays(spec: SceneSpec, friction_scale: Sequence[float] | None = None,
                 num_obstacles: int | None = None) -> SceneArrays:
    """The per-trial arrays of a scene; with ``num_obstacles`` (the world's obstacle slots), the slots
    past the scene's obstacles are parked (`park_obstacles`)."""
    m = len(spec.obstacles)
    poses = np.array([(*o.center, o.yaw) for o in spec.obstacles], dtype=np.float32).reshape(m, 3)
    half = np.array([o.half_extents for o in spec.obstacles], dtype=np.float32).reshape(m, 2)
    n = spec.num_objects
    if friction_scale is None:
        friction_scale = np.ones(n, np.float32)
    friction_scale = np.asarray(friction_scale, np.float32)
    if friction_scale.shape != (n,):
        raise ValueError(f"friction_scale: expected shape ({n},), got {friction_scale.shape}")
    if not np.all(friction_scale > 0):
        raise ValueError("friction_scale: every object's friction multiplier must be positive")
    arrays = SceneArrays(
        classes=jnp.asarray(spec.classes, dtype=jnp.int32),
        obstacle_poses=jnp.asarray(poses),
        obstacle_half_extents=jnp.asarray(half),
        friction_scale=jnp.asarray(friction_scale),
    )
    return arrays if num_obstacles is None else park_obstacles(arrays, num_obstacles)
