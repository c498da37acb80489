"""Shared test fixtures: small scenes, so that every jitted function compiles quickly."""

import dataclasses
import functools
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pushsort_jax as P
from pushsort_jax import policy as policy_lib
from pushsort_jax import scene as scene_lib
from pushsort_jax import world as world_lib
from pushsort_jax.engines import mjx
from pushsort_jax.pytree import stack

# XLA's CPU compiler options for the test session and every process it starts (the evals of
# test_evaluate, test_install's venv and the notebooks' kernels inherit the environment). The
# suite's time is mostly XLA compiling the tests' programs on the CPU, programs that spend their
# run time in MuJoCo's C engine (host callbacks) or in small kernels: the elemental emitters
# instead of the fusion emitters, and LLVM -O1 instead of -O2, compile them about twice as fast
# and run them as fast (-O0 would slow the training tests' image and network kernels several
# fold). XLA reads XLA_FLAGS when JAX starts its backend, which no import above does, so this
# comes before any JAX computation. A flag already in XLA_FLAGS is left as given;
# PUSHSORT_TEST_XLA_DEFAULTS=1 keeps XLA's defaults.
TEST_XLA_FLAGS = ("--xla_cpu_use_fusion_emitters=false", "--xla_backend_optimization_level=1")
if os.environ.get("PUSHSORT_TEST_XLA_DEFAULTS") != "1":
    _given = os.environ.get("XLA_FLAGS", "")
    os.environ["XLA_FLAGS"] = " ".join(
        [f for f in TEST_XLA_FLAGS if f.split("=")[0] not in _given] + [_given]).strip()


def aimed_scene(seed: int, num_objects: int = 8, num_obstacles: int = 0, num_classes: int = 2) -> scene_lib.SceneSpec:
    """A random dense scene whose action 0 is sure to push an object (`scene.aim_pusher`)."""
    dist = scene_lib.SceneDistribution(num_objects=num_objects, num_classes=num_classes, num_obstacles=num_obstacles)
    for s in range(seed * 100, seed * 100 + 100):
        try:
            return scene_lib.aim_pusher(scene_lib.sample_scene(dist, seed=s))
        except ValueError:
            continue
    raise RuntimeError("no aimed scene found")


NUM_OBJECTS = 8


def grid_scene(num_objects: int = 6, seed: int = 0) -> scene_lib.SceneSpec:
    """Cubes of 2 classes on a 6 cm grid (random yaws), the pusher to the left, one obstacle:
    the scene of the learned-policy tests (one layout for any seed)."""
    rng = np.random.default_rng(seed)
    objects = tuple(scene_lib.ObjectSpec("cube", i % 2, ((i % 3 - 1) * 0.06, (i // 3) * 0.06, float(rng.uniform(-3, 3))))
                    for i in range(num_objects))
    return scene_lib.SceneSpec(objects=objects, pusher=scene_lib.PusherSpec((-0.12, 0.0, 0.0)), num_classes=2,
                               obstacles=(scene_lib.ObstacleSpec((0.15, -0.15), (0.02, 0.01), 0.3),))


def fixed_logits_policy(params: policy_lib.PolicyParams, logits) -> policy_lib.PolicyParams:
    """``params`` with the last Dense layer (the logits) replaced: kernel 0, bias ``logits`` [A],
    so pi_roll's logits are ``logits`` whatever the state (zeros: uniform rollouts, whose
    `mcts.uniform_rollout_policy` logits are zeros too)."""
    network = dict(params.network)
    head = max((k for k in network if k.startswith("Dense_")), key=lambda k: int(k.split("_")[1]))
    bias = network[head]["bias"]
    network[head] = dict(kernel=jnp.zeros_like(network[head]["kernel"]), bias=jnp.asarray(logits, bias.dtype))
    return dataclasses.replace(params, network=network)


def ranking_policy(params: policy_lib.PolicyParams) -> policy_lib.PolicyParams:
    """``params`` whose logits are 100 x (A - 1 - a): pi_roll always picks the lowest-index
    valid action, whatever the state."""
    return fixed_logits_policy(params, 100.0 * np.arange(world_lib.NUM_ACTIONS - 1, -1, -1))


BACK = 4  # straight back: away from the object an aimed push faces


def transition_scenes() -> list[scene_lib.SceneSpec]:
    """Four aimed 8-cube scenes with one obstacle: the layout of the transition tests."""
    return [aimed_scene(seed, num_objects=NUM_OBJECTS, num_obstacles=1) for seed in range(4)]


@pytest.fixture(scope="module")
def scenes():
    return transition_scenes()


@pytest.fixture(scope="module")
def world(scenes):
    return P.make_world(scenes[0])


@dataclasses.dataclass(frozen=True)
class Cases:
    """One batch of pushes: per-push ``arrays``, ``states``, ``actions`` [B] and ``kinds``."""

    arrays: list
    states: list
    actions: np.ndarray
    kinds: list

    def batch(self):
        return stack(self.arrays), stack(self.states), jnp.asarray(self.actions)

    def where(self, kind: str) -> list[int]:
        """Indices of the pushes of one kind, in batch order."""
        return [i for i, k in enumerate(self.kinds) if k == kind]


def _touching_neighbour(spec: scene_lib.SceneSpec) -> world_lib.WorldState:
    """The scene's state with one object moved against the outer side of another, 1 mm deep.

    The pair sits on the side of the clump away from the pusher, so stepping back touches
    nothing while two objects are in contact.
    """
    poses = spec.object_poses.copy()
    outward = poses[:, :2] - poses[:, :2].mean(0)
    heading = np.array([math.cos(spec.pusher.pose[2]), math.sin(spec.pusher.pose[2])])
    anchor = int(np.argmax(outward @ heading))
    yaw = poses[anchor, 2]
    sides = [np.array([math.cos(yaw + q * math.pi / 2), math.sin(yaw + q * math.pi / 2)]) for q in range(4)]
    side = max(sides, key=lambda d: d @ outward[anchor])
    mover = (anchor + 1) % spec.num_objects
    poses[mover] = (*(poses[anchor, :2] + (scene_lib.CUBE_SIZE - 0.001) * side), yaw)
    return world_lib.WorldState(object_poses=jnp.asarray(poses, jnp.float32),
                                pusher_pose=jnp.asarray(spec.pusher.pose, jnp.float32))


@pytest.fixture(scope="session")
def cases():
    """Every kind of push the transition contract speaks about, in one batch.

    Kinds: "wall" (pusher path leaves the workspace), "obstacle" (path enters the obstacle),
    "edge" (an object is shoved out of bounds), "aimed" (action 0 of an aimed scene pushes an
    object; the i-th is ``transition_scenes()[i]``), "back" (stepping back: touches nothing),
    "others" (stepping back while two objects touch each other: the pusher still touches
    nothing), "random" (random actions on the dense scenes).
    """
    scenes = transition_scenes()
    spec = scenes[0]
    w = spec.workspace[0]
    ob = spec.obstacles[0]
    wall = dataclasses.replace(spec, pusher=scene_lib.PusherSpec((w / 2 - 0.03, -0.2, 0.0)))
    into_obstacle = dataclasses.replace(
        spec, pusher=scene_lib.PusherSpec((ob.center[0] - 0.04 - max(ob.half_extents), ob.center[1], 0.0))
    )
    objects = list(spec.objects)
    objects[0] = dataclasses.replace(objects[0], pose=(-w / 2 + 0.04, 0.2, 0.0))
    edge = dataclasses.replace(spec, objects=tuple(objects), pusher=scene_lib.PusherSpec((-w / 2 + 0.07, 0.2, math.pi)))
    rng = np.random.default_rng(0)
    specs = [wall, into_obstacle, edge, *scenes, *scenes, *scenes]
    actions = [0, 0, 0] + [0] * 4 + [BACK] * 4 + [int(a) for a in rng.integers(0, P.NUM_ACTIONS, 4)]
    kinds = ["wall", "obstacle", "edge"] + ["aimed"] * 4 + ["back"] * 4 + ["random"] * 4
    arrays = [P.scene_arrays(s) for s in specs] + [P.scene_arrays(s) for s in scenes[:2]]
    states = [P.initial_state(s) for s in specs] + [_touching_neighbour(s) for s in scenes[:2]]
    return Cases(arrays, states, np.array(actions + [BACK] * 2, np.int32), kinds + ["others"] * 2)


@pytest.fixture(scope="session")
def mjx_results(cases):
    """MJX's ``(new_state, info)`` on the whole case batch, host arrays: compiled and run once
    for the session, since MJX's JAX engine is the slowest to compile (about a minute on a
    CPU) and test_world and test_engines check the same pushes."""
    world = P.make_world(transition_scenes()[0])
    return jax.device_get(jax.jit(jax.vmap(functools.partial(mjx.push, world)))(*cases.batch()))
