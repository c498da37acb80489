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

The world's ideas, one module each, all re-exported here (``world.PushInfo``, ``world.World``, ...):
`physics` (`PhysicsConfig`: the physics settings), `actions` (the 10 actions), `mjcf` (the MJCF
builder, the compiled `World`, the per-trial `SceneArrays` and `WorldState`) and `validity` (the
push path, valid actions, `PushInfo` and the objects-in-bounds test).
"""


from __future__ import annotations

from pushsort_jax.actions import (  # noqa: F401
    NUM_ACTIONS, PUSH_DISTANCE, TURN_ANGLE, action_table,
)
from pushsort_jax.physics import (  # noqa: F401
    PhysicsConfig,
)
from pushsort_jax.mjcf import (  # noqa: F401
    PARKED_OBSTACLE_HALF_EXTENTS, PARKED_OBSTACLE_POSE, Layout, SceneArrays, World, WorldState, Z_HALF, _rot_inertia,
    build_mjcf, cached_world, initial_state, make_world, mean_radius, park_obstacles, scene_arrays, shared_layout,
)
from pushsort_jax.validity import (  # noqa: F401
    CONTACT_FREE_SLACK, EDGE_APPROACH, PushInfo, _inside, _rot, action_mask, edge_clearance,
    object_footprints, objects_in_bounds, obstacle_footprints, path_blocked, push_touches_nothing,
    pusher_path, rect_vertices, target_pose, transform,
)
