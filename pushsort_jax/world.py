"""The sorting world: a scene compiled to MJCF, the 10 actions and their validity (Sec. V-A).

Physics model (Sec. II: planar, rigid, quasistatic pushing):

* Every object is a body with slide-x, slide-y and hinge-z joints, so ``qpos`` *is* its pose
  ``(x, y, yaw)``. There is no gravity; ground friction is Coulomb friction on those three
  joints (``frictionloss``), which the constraint solver treats together with the contacts.
  It decelerates a free object at ``ground_friction`` m/s^2, far more than the pusher's own
  deceleration, so an object stops as soon as the pusher stops pushing it: quasistatic.
  (Viscous joint damping cannot do this: MuJoCo integrates damping implicitly *after* the
  contact solve, so a heavily damped object absorbs the contact impulse and the pusher sinks
  into it.)
* The pusher is a 2 cm x 5 cm box on its own slide-slide-hinge joints, welded to a mocap
  target that follows the commanded motion. The weld makes it a dynamic body with a real
  velocity, so contacts act on velocities and pushing is rigid, while the mocap keeps its
  motion exact. The pusher path is a smoothstep profile over ``push_steps`` substeps followed
  by ``settle_steps`` substeps at rest, with a feedforward lead on the target (see
  `engines.common.substep_fractions`) so that the pusher ends within a fraction of a
  millimetre of the commanded pose. The next state stores the pusher pose as simulated, so that it never
  starts a push overlapping the object it just pushed.
* Obstacles are static geoms of the world body. Their poses and sizes are per-trial arrays
  written into the model at every push, so one compiled world serves every scene of a layout.

The transition Gamma itself, ``push(world, arrays, state, action)``, is simulated by the
engines of `pushsort_jax.engines` (MJX, MuJoCo C, Warp), which share the push schedule of
`engines.common`; this module holds what they all build on and imports none of them.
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
from pushsort_jax.fields import added_field
from pushsort_jax.geometry import box_footprint, polygons_overlap, swept_overlap
from pushsort_jax.pytree import pytree_dataclass
from pushsort_jax.scene import SceneSpec

NUM_ACTIONS = 10
PUSH_DISTANCE = 0.05
"""Translation of one push: 5 cm (Sec. VI-A)."""
TURN_ANGLE = math.pi / 4
"""Rotation of one turn: 45 degrees (Sec. VI-A)."""

Z_HALF = 0.0125
"""Half-height of every geom (a cube is 2.5 cm tall); geom_rbound, which MJX culls by, stays planar-sized."""


def action_table() -> np.ndarray:
    """The 10 robot-centric actions of Sec. V-A as ``[10, 3]`` (forward, left, turn).

    Actions 0-7 translate 5 cm in the directions 0, 45, ..., 315 degrees relative to the
    pusher's heading (0 = straight ahead along the pusher's +x axis); action 8 turns +45
    degrees (counter-clockwise), action 9 turns -45 degrees.
    """
    rows = []
    for k in range(8):
        a = k * math.pi / 4
        rows.append((PUSH_DISTANCE * math.cos(a), PUSH_DISTANCE * math.sin(a), 0.0))
    rows.append((0.0, 0.0, TURN_ANGLE))
    rows.append((0.0, 0.0, -TURN_ANGLE))
    return np.array(rows, dtype=np.float32)


@dataclasses.dataclass(frozen=True)
class PhysicsConfig:
    """Settings of the simulated transition; ``studies/physics_fidelity/physics_tuning.py`` shows their cost.

    Attributes:
      timestep: MuJoCo timestep (s).
      push_steps: substeps during which the pusher moves (one action).
      settle_steps: substeps after the pusher stopped, so that contacts relax.
      solver_iterations: Newton iterations of the constraint solver (an upper bound: it stops
        at convergence). Dense pushes need ~10-20; with 6, one push in ten of a 20-cube
        scene diverged in an earlier sweep; 10 gives the default's divergences but deeper
        penetration (studies/physics_fidelity/physics_tuning_cpu.txt).
      ls_iterations: line-search iterations per Newton iteration; 6 and 10 cost the same as
        20 here and give the same error statistics (same file).
      condim: contact dimensionality between bodies (1 = frictionless, 3 = sliding friction).
      contact_friction: sliding friction coefficient between objects and with the pusher.
      ground_friction: Coulomb deceleration of a sliding object by the ground (m/s^2),
        i.e. ``mu_ground * g``; applied per object with mass ``object_mass``.
      ground_friction_directions: the directions in which the ground's sliding friction acts.
        2: ``frictionloss`` on the slide-x and slide-y joints, each bounding its own force
        component, so the friction force lies in a square (up to sqrt 2 = 1.41 times
        ``mass * ground_friction`` along a diagonal, and a push off the axes slides an object
        towards an axis). 4: the joints plus two fixed tendons along the diagonals, every
        one with frictionloss ``pi / 8`` of the force: the force then lies in a regular
        octagon within 4 % of the disc of Coulomb friction, in every direction alike (what a
        planar simulator's friction joint gives, e.g. Box2D's).
      ground_friction_hard: whether the ground's friction rows (joints and tendons) get the
        contacts' stiff solref/solimp (``contact_timeconst``, ``contact_solimp``) instead of
        MuJoCo's soft defaults (solref 0.02 s, solimp 0.9-0.95). Soft friction is a regularised
        constraint that lets a loaded object creep: a cube (friction force 10 N) pushed with a
        steady 5 N slides 10.3 mm in 0.2 s with soft friction, 0.5 mm with hard friction, so
        pushed clusters flow apart where Coulomb friction would hold them.
      ground_friction_timeconst: the hard friction rows' solref time constant, as a multiple of
        the timestep; None: the contacts' (``contact_timeconst``, 2). The creep is set by the
        impedance (solimp): at 4 (0.02 s, MuJoCo's default) a cube under half its friction force
        creeps 1.0 mm in 0.2 s (2: 0.5 mm; soft: 10.3 mm), and the engines agree within 0.4 mm
        on dense pushes, where at 2 one push of a dense scene bifurcates (C 12.8 mm from MJX and
        Warp, which agree within 1.7 mm). Only with ``ground_friction_hard``.
      object_mass: mass of a cube (kg); other shapes scale with their area.
      pusher_mass: mass of the pusher (kg).
      pusher_armature: armature of the pusher's slide joints (kg; the hinge gets 1% of it in
        kg m^2), which makes the pusher stiff against contact forces.
      hinge_armature_ratio: rotor inertia added to each object's hinge, as a multiple of its
        own rotational inertia; tiny rotational inertias make box-box contacts stiff, and this
        keeps the solver stable without changing quasistatic outcomes.
      contact_timeconst: solref time constant of contacts and the weld, as a multiple of the
        timestep (MuJoCo's stability limit is 2).
      contact_dampratio: solref damping ratio of contacts (1 = critical).
      contact_solimp: solimp (dmin, dmax, width) of contacts; close to 1 is hard.
      cone: friction cone, "pyramidal" or "elliptic".
      max_geom_pairs, max_contact_points: MJX contact culling (None = every pair, no cap).
      penetration_tolerance: a final penetration deeper than this (objects jammed into each
        other or into an obstacle) makes the resulting state invalid (Sec. II).
      divergence_speed: any joint speed above this (m/s or rad/s) after a push counts as
        divergence of the physics.
      edge_margin: how near the workspace's edge a push may carry an object in this model (m):
        a push that ends with an object's footprint within ``edge_margin`` of an edge, nearer
        to it than before by more than `EDGE_APPROACH`, is invalid (`objects_in_bounds`).
        0 (default): only leaving the workspace is. Meant for a planning model
        (`episode.PlannerConfig.planning_physics`): its pushes carry objects a few millimetres
        farther or shorter than the executed ones (benchmarks/model_agreement.py), and where an
        executed push carries an object out of the workspace the trial fails (invalid_state),
        so the search keeps that safety distance from the edge. Objects resting near the edge
        do not block pushes that leave them there.
      skip_contact_free: answer a push whose pusher path keeps `CONTACT_FREE_SLACK` from
        every object (`push_touches_nothing`) without simulating it: the pusher ends at its
        target, every object stays where it was, no contact. Simulated, such a push moves
        the resting objects by a fraction of a millimetre (tests/test_contact_free.py), and a
        third to a half of a search's pushes are such pushes. Meant for a planning model: the
        host engines (MuJoCo C, Box2D) then skip those pushes; MJX and Warp, which step a whole
        batch at once, simulate them and give the same answer (`engines.common.contact_free`).
      sleep_resting: start every push in MuJoCo C with the objects that rest alone asleep,
        and skip them in every stage of the step until something awake touches them (MuJoCo's
        sleeping, ``mjENBL_SLEEP`` with ``sleep_tolerance`` 0; `engines.mujoco_c.start_asleep`
        picks the objects that neither accelerate at the first substep nor share a constraint
        with another object). Such an object feels no force, so it would not have moved: the
        result is the simulated one up to the solver's round-off (1e-12 m on dense pushes,
        tests/test_sleep_resting.py), and each push's sleep state is written afresh, so it does
        not depend on which push a thread stepped before. Most objects of a push rest: a search at
        Table I's setting runs faster (benchmarks/results/planning_presleep_cpu.txt). Only the C engine
        sleeps; MJX, Warp and Box2D simulate resting objects, which gives the
        same answer.
    """

    timestep: float = 0.005
    push_steps: int = 24
    settle_steps: int = 4
    solver_iterations: int = 20
    ls_iterations: int = 20
    condim: int = 3
    contact_friction: float = 0.4
    ground_friction: float = 100.0
    ground_friction_directions: int = added_field(2)
    ground_friction_hard: bool = added_field(False)
    ground_friction_timeconst: float | None = added_field(None)
    object_mass: float = 0.1
    pusher_mass: float = 1.0
    pusher_armature: float = 10.0
    hinge_armature_ratio: float = 10.0
    contact_timeconst: float = 2.0
    contact_dampratio: float = 1.0
    contact_solimp: tuple[float, float, float] = (0.99, 0.999, 0.001)
    cone: str = "pyramidal"
    max_geom_pairs: int | None = None
    max_contact_points: int | None = None
    penetration_tolerance: float = 0.002
    divergence_speed: float = 20.0
    edge_margin: float = added_field(0.0)
    skip_contact_free: bool = added_field(False)
    sleep_resting: bool = added_field(False)

    def __post_init__(self):
        positive = ("timestep", "object_mass", "pusher_mass", "ground_friction", "penetration_tolerance", "divergence_speed")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be positive, got {getattr(self, name)}")
        for name in ("push_steps", "solver_iterations", "ls_iterations"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be at least 1, got {getattr(self, name)}")
        if self.settle_steps < 0:
            raise ValueError(f"settle_steps: must be non-negative, got {self.settle_steps}")
        if not (isinstance(self.edge_margin, (int, float)) and not isinstance(self.edge_margin, bool)
                and 0 <= self.edge_margin < math.inf):
            raise ValueError(f"edge_margin: must be a non-negative distance in m, got {self.edge_margin!r}")
        if self.ground_friction_directions not in (2, 4) or isinstance(self.ground_friction_directions, bool):
            raise ValueError(f"ground_friction_directions: must be 2 or 4, got {self.ground_friction_directions!r}")
        for name in ("ground_friction_hard", "skip_contact_free", "sleep_resting"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}: must be True or False, got {getattr(self, name)!r}")
        if self.ground_friction_timeconst is not None:
            value = self.ground_friction_timeconst
            if not self.ground_friction_hard:
                raise ValueError("ground_friction_timeconst: only applies with ground_friction_hard=True")
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
                    and value >= 2.0):
                raise ValueError(
                    f"ground_friction_timeconst: must be at least 2 timesteps (MuJoCo's stability limit), got {value!r}")
        if self.condim not in (1, 3):
            raise ValueError(f"condim: must be 1 or 3, got {self.condim}")
        if self.contact_friction < 0:
            raise ValueError(f"contact_friction: must be non-negative, got {self.contact_friction}")
        if self.hinge_armature_ratio < 0:
            raise ValueError(f"hinge_armature_ratio: must be non-negative, got {self.hinge_armature_ratio}")
        if self.contact_timeconst < 2.0:
            raise ValueError(
                f"contact_timeconst: must be at least 2 timesteps (MuJoCo's stability limit), got {self.contact_timeconst}"
            )
        if self.cone not in ("pyramidal", "elliptic"):
            raise ValueError(f"cone: must be 'pyramidal' or 'elliptic', got {self.cone!r}")
        if not (self.contact_dampratio > 0):
            raise ValueError(f"contact_dampratio: must be positive, got {self.contact_dampratio}")
        if not (len(self.contact_solimp) == 3 and 0 < self.contact_solimp[0] <= self.contact_solimp[1] < 1 and self.contact_solimp[2] > 0):
            raise ValueError(f"contact_solimp: expected 0 < dmin <= dmax < 1 and width > 0, got {self.contact_solimp}")
        for name in ("max_geom_pairs", "max_contact_points"):
            v = getattr(self, name)
            if v is not None and v < 1:
                raise ValueError(f"{name}: must be None or at least 1, got {v}")

    @property
    def num_substeps(self) -> int:
        return self.push_steps + self.settle_steps

    @classmethod
    def parse(cls, text: str, base: "PhysicsConfig | None" = None) -> "PhysicsConfig":
        """``base`` (default: the defaults) with the overrides of ``text``,
        ``"FIELD=VALUE,FIELD=VALUE"`` (e.g. ``"push_steps=12,settle_steps=2"``); ``""`` or
        ``"exact"`` is ``base`` itself. A ValueError starting ``physics:`` names an unknown field or
        a bad value."""
        base = cls() if base is None else base
        text = text.strip()
        if text in ("", "exact"):
            return base
        fields = {f.name: f for f in dataclasses.fields(cls)}
        changes = {}
        for item in text.split(","):
            name, sep, value = (part.strip() for part in item.partition("="))
            if not sep or not name or not value:
                raise ValueError(f"physics: expected FIELD=VALUE[,FIELD=VALUE...], got {item!r} in {text!r}")
            if name not in fields:
                raise ValueError(f"physics: unknown field {name!r}; fields: {', '.join(fields)}")
            # The field's declared type, as written ("float | None"): a string under postponed
            # annotations, else the class (its name) or a union (its str).
            declared = fields[name].type
            kind = declared if isinstance(declared, str) else getattr(declared, "__name__", str(declared))
            optional = "None" in kind
            try:
                if optional and value == "None":
                    parsed = None
                elif kind.startswith("bool"):
                    parsed = {"true": True, "false": False}[value.lower()]
                elif kind.startswith("tuple"):
                    parsed = tuple(float(v) for v in value.split(":"))
                elif kind.startswith("int"):
                    parsed = int(value)
                elif kind.startswith("float"):
                    parsed = float(value)
                else:
                    parsed = value
            except (KeyError, ValueError):
                expected = kind.replace(" | None", " or None")
                raise ValueError(f"physics: {name}={value!r} is not a valid {expected}") from None
            changes[name] = parsed
        try:
            return dataclasses.replace(base, **changes)
        except ValueError as err:  # a field's own check, e.g. "push_steps: must be at least 1"
            raise ValueError(f"physics: {err}") from None

    def overrides(self, base: "PhysicsConfig | None" = None) -> str:
        """The fields that differ from ``base`` (default: the defaults), as `parse` reads them;
        ``"exact"`` if none."""
        base = type(self)() if base is None else base
        parts = []
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value != getattr(base, f.name):
                parts.append(f"{f.name}={':'.join(map(str, value)) if isinstance(value, tuple) else value}")
        return ",".join(parts) or "exact"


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


@pytree_dataclass
class PushInfo:
    """What the planner needs to know about one push.

    Attributes:
      contact: ``[]`` bool, the pusher touched an object during the push.
      valid: ``[]`` bool, the action was allowed and the resulting state is valid.
      path_blocked: ``[]`` bool, the pusher's own path left the workspace or hit an obstacle;
        such a push is not simulated and the state is returned unchanged.
      diverged: ``[]`` bool, the physics produced NaN or runaway speeds.
      penetration: ``[]`` float, deepest remaining penetration after the push (m).
      overflow: ``[]`` bool, the engine's contact or constraint buffers overflowed, so
        contacts were dropped: the push failed and is invalid (Warp engine; False elsewhere).
      solver_limit: ``[]`` bool, the constraint solver or its line search stopped at its
        iteration limit on some substep (Warp engine; False elsewhere). Counted, not invalid.
    """

    contact: jax.Array
    valid: jax.Array
    path_blocked: jax.Array
    diverged: jax.Array
    penetration: jax.Array
    overflow: jax.Array
    solver_limit: jax.Array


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


def scene_arrays(spec: SceneSpec, friction_scale: Sequence[float] | None = None) -> SceneArrays:
    """The per-trial arrays of a scene."""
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
    return SceneArrays(
        classes=jnp.asarray(spec.classes, dtype=jnp.int32),
        obstacle_poses=jnp.asarray(poses),
        obstacle_half_extents=jnp.asarray(half),
        friction_scale=jnp.asarray(friction_scale),
    )


# ----------------------------------------------------------------------------------------
# Planar geometry in JAX


def _rot(yaw: jax.Array) -> jax.Array:
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.array([[c, -s], [s, c]])


def transform(points: jax.Array, pose: jax.Array) -> jax.Array:
    """Map ``[..., 2]`` points from a frame at ``pose`` to the world."""
    return points @ _rot(pose[2]).T + pose[:2]


def rect_vertices(pose: jax.Array, half_extents: jax.Array) -> jax.Array:
    """``[4, 2]`` corners of a rectangle at ``pose`` (counter-clockwise)."""
    return box_footprint(pose[:2], pose[2], half_extents)


def object_footprints(world: World, state: WorldState) -> jax.Array:
    """``[N, 4, 2]`` world-frame footprint-hull vertices of every object (for Eq. 2)."""
    return jax.vmap(transform)(jnp.asarray(world.outlines), state.object_poses)


def obstacle_footprints(arrays: SceneArrays) -> jax.Array:
    """``[M, 4, 2]`` corners of every obstacle."""
    return jax.vmap(rect_vertices)(arrays.obstacle_poses, arrays.obstacle_half_extents)


def _inside(points: jax.Array, workspace: tuple[float, float]) -> jax.Array:
    w, h = workspace
    return jnp.all((jnp.abs(points[..., 0]) <= w / 2) & (jnp.abs(points[..., 1]) <= h / 2))


def target_pose(world: World, pusher_pose: jax.Array, action: jax.Array) -> jax.Array:
    """The pusher pose after ``action`` (robot-centric, Sec. V-A)."""
    delta = jnp.asarray(world.actions)[action]
    xy = pusher_pose[:2] + _rot(pusher_pose[2]) @ delta[:2]
    yaw = pusher_pose[2] + delta[2]
    # Keep yaw in (-pi, pi] so that poses stay comparable.
    yaw = jnp.arctan2(jnp.sin(yaw), jnp.cos(yaw))
    return jnp.concatenate([xy, yaw[None]])


def pusher_path(start: jax.Array, end: jax.Array, fractions: jax.Array) -> jax.Array:
    """``[S, 3]`` poses at ``fractions [S]`` of the straight pusher motion from ``start`` to
    ``end``, unwrapping yaw along the short way."""
    dyaw = jnp.arctan2(jnp.sin(end[2] - start[2]), jnp.cos(end[2] - start[2]))
    delta = jnp.concatenate([end[:2] - start[:2], dyaw[None]])
    return start + fractions[:, None] * delta


def path_blocked(world: World, arrays: SceneArrays, pusher_pose: jax.Array, action: jax.Array) -> jax.Array:
    """True if the pusher's own motion would leave its region (the workspace, widened by
    ``layout.pusher_margin``) or enter an obstacle.

    The path is checked at every substep position (at most 3.1 mm apart for 16 or more
    substeps, well below the smallest obstacle side), which is what the simulation would do.
    """
    end = target_pose(world, pusher_pose, action)
    fractions = jnp.linspace(0.0, 1.0, world.physics.push_steps + 1)
    poses = pusher_path(pusher_pose, end, fractions)
    half = jnp.asarray(world.layout.pusher_half_extents)
    rects = jax.vmap(rect_vertices, in_axes=(0, None))(poses, half)  # [S, 4, 2]
    outside = ~_inside(rects, world.layout.pusher_region)
    if world.num_obstacles == 0:
        return outside
    obstacles = obstacle_footprints(arrays)
    hits = jax.vmap(lambda r: jax.vmap(lambda o: polygons_overlap(r, o))(obstacles))(rects)
    return outside | jnp.any(hits)


CONTACT_FREE_SLACK = 1e-3
"""Clearance (m) a push must keep from every object to be answered without simulation: it
covers the pusher's tracking error (about 0.1 mm) with a wide margin."""


def push_touches_nothing(world: World, state: WorldState, end: jax.Array) -> jax.Array:
    """True if the pusher's straight motion from ``state.pusher_pose`` to ``end`` keeps more
    than `CONTACT_FREE_SLACK` from every object's footprint hull.

    Such a push has a known outcome without simulation: the pusher ends at ``end`` and every
    object stays where it is (objects at rest, no contact: Gamma leaves them). The region the
    pusher sweeps: for a translation, its rectangle swept along the shift (exact,
    `geometry.swept_overlap`); with a turn, the regular octagon around its centre that holds
    the disc of its corner radius, swept along the shift. Conservative: False does not mean
    that the push touches something. Obstacles are `path_blocked`'s matter.
    """
    start = state.pusher_pose
    shift = end[:2] - start[:2]
    turn = jnp.arctan2(jnp.sin(end[2] - start[2]), jnp.cos(end[2] - start[2]))
    half = world.layout.pusher_half_extents
    rect = rect_vertices(start, jnp.asarray(half, start.dtype))
    corners = np.arange(8) * (np.pi / 4) + np.pi / 8
    reach = math.hypot(*half) / math.cos(math.pi / 8)  # the octagon's apothem is the corner radius
    disc = start[:2] + jnp.asarray(reach * np.stack([np.cos(corners), np.sin(corners)], 1), start.dtype)
    objects = object_footprints(world, state)  # [N, 4, 2]
    hits = lambda shape: jax.vmap(lambda o: swept_overlap(shape, shift, o, CONTACT_FREE_SLACK))(objects)
    return ~jnp.any(jnp.where(jnp.abs(turn) > 0, hits(disc), hits(rect)))


def action_mask(world: World, arrays: SceneArrays, state: WorldState) -> jax.Array:
    """``[10]`` bool: actions whose pusher path is clear (a-priori validity)."""
    return ~jax.vmap(lambda a: path_blocked(world, arrays, state.pusher_pose, a))(jnp.arange(NUM_ACTIONS))


EDGE_APPROACH = 0.001
"""How much nearer to the edge (m) an object must end than it started for
`PhysicsConfig.edge_margin` to judge it: objects only nudged by a push stay allowed."""


def edge_clearance(world: World, state: WorldState) -> jax.Array:
    """``[N]`` each object's distance (m) from the workspace's nearest edge, over its footprint's
    vertices; negative where the footprint leaves the workspace."""
    w, h = world.layout.workspace
    points = object_footprints(world, state)
    return jnp.min(jnp.minimum(w / 2 - jnp.abs(points[..., 0]), h / 2 - jnp.abs(points[..., 1])), axis=-1)


def objects_in_bounds(world: World, state: WorldState, before: WorldState | None = None) -> jax.Array:
    """True if every object's footprint lies inside the workspace, and, with the world's
    ``physics.edge_margin`` and the state ``before`` the push, no object ended within that
    margin of an edge more than `EDGE_APPROACH` nearer to it than it started."""
    inside = _inside(object_footprints(world, state), world.layout.workspace)
    margin = world.physics.edge_margin
    if before is None or not margin:  # static: the default judges as it always did
        return inside
    clearance, start = edge_clearance(world, state), edge_clearance(world, before)
    return inside & ~jnp.any((clearance < margin) & (clearance < start - EDGE_APPROACH))
