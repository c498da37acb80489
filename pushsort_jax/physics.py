"""Physics settings of the transition model (Sec. II: planar, rigid, quasistatic pushing):
`PhysicsConfig`, the timestep, substeps, solver and friction of every push, and the planning
models' shortcuts (`PhysicsConfig.parse` reads them from text). `mjcf.build_mjcf` compiles them
into a world; the module docstring of `world` describes the physics model.
"""

from __future__ import annotations

import dataclasses
import math

from pushsort_jax.fields import added_field, parse_overrides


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
        sleeping, ``mjENBL_SLEEP`` with ``sleep_tolerance`` 0; `engines.mujoco_sleep.start_asleep`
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
        return parse_overrides(cls, text, base, what="physics", identity=("", "exact"))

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
