"""Scenes of the planar push-sorting problem (Sec. II and Sec. VI-A of the paper).

A scene is plain, frozen data: the workspace, the movable objects with their classes and
shapes, the immovable obstacles, the pusher and the sortedness margin epsilon. Nothing here
touches JAX or MuJoCo; `world.py` compiles a scene to MJCF and a MuJoCo model. The objects'
shapes are `shapes`.

Conventions: lengths in metres, angles in radians, the workspace is the axis-aligned
rectangle centred on the origin, ``x in [-w/2, w/2]``, ``y in [-h/2, h/2]``. A pose is
``(x, y, yaw)``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from typing import Sequence

import numpy as np

from pushsort_jax.fields import added_field
from pushsort_jax.geometry import polygons_overlap
from pushsort_jax.shapes import (  # noqa: F401 - re-exported: users import them from here
    CUBE_SIZE, PUSHER_HALF_EXTENTS, SHAPES, Shape, U_OUTER, U_WALL, box_parts, shape_area, shape_outline,
    shape_radius,
)


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """One movable object: its shape, class id in ``[0, num_classes)`` and initial pose."""

    shape: str
    class_id: int
    pose: tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class ObstacleSpec:
    """An immovable rectangular obstacle (Sec. VI-A: area at most two cube areas)."""

    center: tuple[float, float]
    half_extents: tuple[float, float]
    yaw: float = 0.0


def _is_margin(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value >= 0


@dataclasses.dataclass(frozen=True)
class PusherSpec:
    """The planar pusher: a rigid rectangle, driven kinematically (see `world.py`).

    Attributes:
      pose: ``(x, y, yaw)`` at the start.
      half_extents: half sizes of its rectangle (m), along its heading and across it.
      margin: how far (m) the pusher may move beyond the workspace's edges. 0: it stays inside
        the workspace, like the objects. The objects' bounds are the sorting region's; a robot
        arm's pusher can reach past them (there is no wall), and a pusher confined to them can
        never get behind a cube that lies closer to an edge than the pusher is thick.
    """

    pose: tuple[float, float, float]
    half_extents: tuple[float, float] = PUSHER_HALF_EXTENTS
    margin: float = 0.0


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    """A complete sorting problem.

    Attributes:
      objects: the movable objects ``M`` with their classes ``C``.
      pusher: the robot ``R``.
      num_classes: ``|C|``; every class in ``range(num_classes)`` must have an object.
      obstacles: the immovable obstacles ``O``.
      workspace: ``(width, height)`` of the bounded workspace; default 0.5 m x 0.5 m.
      eps: the separation margin epsilon of Eq. (2); default 0.05 m.
    """

    objects: tuple[ObjectSpec, ...]
    pusher: PusherSpec
    num_classes: int
    obstacles: tuple[ObstacleSpec, ...] = ()
    workspace: tuple[float, float] = (0.5, 0.5)
    eps: float = 0.05

    def __post_init__(self):
        validate_scene(self)

    @property
    def num_objects(self) -> int:
        return len(self.objects)

    @property
    def shapes(self) -> tuple[str, ...]:
        return tuple(o.shape for o in self.objects)

    @property
    def classes(self) -> np.ndarray:
        return np.array([o.class_id for o in self.objects], dtype=np.int32)

    @property
    def object_poses(self) -> np.ndarray:
        return np.array([o.pose for o in self.objects], dtype=np.float32).reshape(-1, 3)


# ----------------------------------------------------------------------------------------
# Geometry on the host (numpy), used for validation and generation.


def rect_corners(center, half_extents, yaw) -> np.ndarray:
    """Corners ``[4, 2]`` of a rotated rectangle, counter-clockwise."""
    hx, hy = half_extents
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.asarray(center, dtype=float)


def object_rects(shape: str, pose) -> list[np.ndarray]:
    """World-frame corners of each box of an object."""
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    out = []
    for cx, cy, hx, hy in box_parts(shape):
        center = (x + c * cx - s * cy, y + s * cx + c * cy)
        out.append(rect_corners(center, (hx, hy), yaw))
    return out


def rects_overlap(rects_a: Sequence[np.ndarray], rects_b: Sequence[np.ndarray], gap: float = 0.0) -> bool:
    """True if any box of a comes within ``gap`` of any box of b (`geometry.polygons_overlap`)."""
    return any(bool(polygons_overlap(ra, rb, gap, xp=np)) for ra in rects_a for rb in rects_b)


def inside_workspace(rects: Sequence[np.ndarray], workspace) -> bool:
    w, h = workspace
    pts = np.concatenate(list(rects))
    return bool(np.all(np.abs(pts[:, 0]) <= w / 2) and np.all(np.abs(pts[:, 1]) <= h / 2))


def validate_scene(spec: SceneSpec) -> None:
    """Raise ValueError naming the offending field if ``spec`` is not a valid scene."""
    w, h = spec.workspace
    if not (w > 0 and h > 0):
        raise ValueError(f"workspace: sizes must be positive, got {spec.workspace}")
    if not spec.eps > 0:
        raise ValueError(f"eps: must be positive, got {spec.eps}")
    if spec.num_classes < 2:
        raise ValueError(f"num_classes: sorting needs at least 2 classes, got {spec.num_classes}")
    if spec.num_classes > len(spec.objects):
        raise ValueError(
            f"num_classes: {spec.num_classes} classes need at least as many objects, "
            f"got {len(spec.objects)}"
        )
    used = set()
    rects = []
    for i, obj in enumerate(spec.objects):
        if obj.shape not in SHAPES:
            raise ValueError(f"objects[{i}].shape: unknown shape {obj.shape!r}; expected one of {SHAPES}")
        if not (0 <= obj.class_id < spec.num_classes):
            raise ValueError(
                f"objects[{i}].class_id: {obj.class_id} is not in [0, {spec.num_classes})"
            )
        if len(obj.pose) != 3 or not all(math.isfinite(v) for v in obj.pose):
            raise ValueError(f"objects[{i}].pose: expected a finite (x, y, yaw), got {obj.pose}")
        used.add(obj.class_id)
        r = object_rects(obj.shape, obj.pose)
        if not inside_workspace(r, spec.workspace):
            raise ValueError(f"objects[{i}].pose: object {i} at {obj.pose} is out of the workspace bounds")
        rects.append(r)
    missing = sorted(set(range(spec.num_classes)) - used)
    if missing:
        raise ValueError(f"objects: classes {missing} have no object (num_classes={spec.num_classes})")
    for i in range(len(rects)):
        for j in range(i + 1, len(rects)):
            if rects_overlap(rects[i], rects[j]):
                raise ValueError(f"objects[{j}].pose: object {j} overlaps object {i}")
    obstacle_rects = []
    max_area = 2 * CUBE_SIZE**2 * (1 + 1e-9)
    for k, ob in enumerate(spec.obstacles):
        hx, hy = ob.half_extents
        if not (hx > 0 and hy > 0):
            raise ValueError(f"obstacles[{k}].half_extents: must be positive, got {ob.half_extents}")
        if 4 * hx * hy > max_area:
            raise ValueError(
                f"obstacles[{k}].half_extents: area {4 * hx * hy:.6f} m^2 exceeds two cube areas "
                f"({2 * CUBE_SIZE**2:.6f} m^2, Sec. VI-A)"
            )
        r = [rect_corners(ob.center, ob.half_extents, ob.yaw)]
        if not inside_workspace(r, spec.workspace):
            raise ValueError(f"obstacles[{k}].center: obstacle {k} is out of the workspace bounds")
        for i, orect in enumerate(rects):
            if rects_overlap(orect, r):
                raise ValueError(f"obstacles[{k}]: obstacle {k} overlaps object {i}")
        obstacle_rects.append(r)
    px, py = spec.pusher.half_extents
    if not (px > 0 and py > 0):
        raise ValueError(f"pusher.half_extents: must be positive, got {spec.pusher.half_extents}")
    if not _is_margin(spec.pusher.margin):
        raise ValueError(f"pusher.margin: must be a finite number >= 0 (m), got {spec.pusher.margin!r}")
    pr = [rect_corners(spec.pusher.pose[:2], spec.pusher.half_extents, spec.pusher.pose[2])]
    if not inside_workspace(pr, spec.workspace):
        raise ValueError(f"pusher.pose: the pusher at {spec.pusher.pose} is out of the workspace bounds")
    for i, orect in enumerate(rects):
        if rects_overlap(orect, pr):
            raise ValueError(f"pusher.pose: the pusher overlaps object {i}")
    for k, orect in enumerate(obstacle_rects):
        if rects_overlap(orect, pr):
            raise ValueError(f"pusher.pose: the pusher overlaps obstacle {k}")


# ----------------------------------------------------------------------------------------
# Random scenes reproducing the paper's experiments (Sec. VI).


def scene_to_jsonable(spec: SceneSpec) -> dict:
    """``spec`` as plain JSON types; `scene_from_jsonable` gives it back exactly (floats round-trip)."""
    return dataclasses.asdict(spec)


def scene_from_jsonable(data: dict) -> SceneSpec:
    """The `SceneSpec` that `scene_to_jsonable` wrote (validated again, as every spec is)."""
    pusher = data["pusher"]
    return SceneSpec(
        objects=tuple(ObjectSpec(o["shape"], int(o["class_id"]), tuple(o["pose"])) for o in data["objects"]),
        pusher=PusherSpec(tuple(pusher["pose"]), tuple(pusher["half_extents"]), pusher["margin"]),
        num_classes=int(data["num_classes"]),
        obstacles=tuple(ObstacleSpec(tuple(o["center"]), tuple(o["half_extents"]), o["yaw"]) for o in data["obstacles"]),
        workspace=tuple(data["workspace"]), eps=data["eps"])


@dataclasses.dataclass(frozen=True)
class SceneDistribution:
    """A distribution over random, densely packed, valid, unsorted scenes.

    Attributes:
      num_objects: ``|M|`` (the paper uses 20-40).
      num_classes: ``|C|`` (2-4); classes have equal size (up to one object) and are assigned
        to positions at random.
      u_share: fraction of objects that are U-shapes (Fig. 5: 0.1-0.5).
      num_obstacles: number of random rectangular obstacles (Fig. 5/6: 1-3).
      workspace: ``(width, height)``.
      eps: epsilon of Eq. (2).
      packing: fraction of the square packing region covered by objects. The objects are
        placed uniformly at random, without overlap, in a centred square whose area is the
        objects' total area divided by ``packing``. Higher is denser.
      min_gap: smallest distance between two objects when placed, so that contacts start open.
      pusher_gap: ``(low, high)``: the pusher starts at a random pose whose distance to the
        nearest object lies in this range, i.e. beside the clump, so that a search of a few
        hundred iterations can reach an object (a pusher 25 cm away would see g(x) flat in
        every rollout and trip the IsTrapped test of Sec. V-B at once).
      pusher_half_extents: half sizes of the pusher's rectangle (m): along its heading (the
        direction of action 0) and across it. The paper gives none; ours is 2 cm x 5 cm.
      pusher_margin: how far (m) the pusher may move beyond the workspace's edges
        (`PusherSpec.margin`); the objects stay inside. The paper does not say; 0 confines it.
    """

    num_objects: int = 20
    num_classes: int = 2
    u_share: float = 0.0
    num_obstacles: int = 0
    workspace: tuple[float, float] = (0.5, 0.5)
    eps: float = 0.05
    packing: float = 0.45
    min_gap: float = 0.001
    pusher_gap: tuple[float, float] = (0.01, 0.06)
    pusher_half_extents: tuple[float, float] = added_field(PUSHER_HALF_EXTENTS)
    pusher_margin: float = added_field(0.0)

    def __post_init__(self):
        if self.num_objects < 2:
            raise ValueError(f"num_objects: need at least 2 objects, got {self.num_objects}")
        if self.num_classes < 2:
            raise ValueError(f"num_classes: sorting needs at least 2 classes, got {self.num_classes}")
        if self.num_classes > self.num_objects:
            raise ValueError(
                f"num_classes: {self.num_classes} classes need at least as many objects, got "
                f"num_objects={self.num_objects}"
            )
        if not 0.0 <= self.u_share <= 1.0:
            raise ValueError(f"u_share: must be in [0, 1], got {self.u_share}")
        if self.num_obstacles < 0:
            raise ValueError(f"num_obstacles: must be non-negative, got {self.num_obstacles}")
        if not (self.workspace[0] > 0 and self.workspace[1] > 0):
            raise ValueError(f"workspace: sizes must be positive, got {self.workspace}")
        if not self.eps > 0:
            raise ValueError(f"eps: must be positive, got {self.eps}")
        if not 0.0 < self.packing < 0.9:
            raise ValueError(f"packing: must be in (0, 0.9), got {self.packing}")
        if self.min_gap < 0:
            raise ValueError(f"min_gap: must be non-negative, got {self.min_gap}")
        if not (len(self.pusher_gap) == 2 and 0 < self.pusher_gap[0] < self.pusher_gap[1]):
            raise ValueError(f"pusher_gap: expected 0 < low < high, got {self.pusher_gap}")
        if not (len(self.pusher_half_extents) == 2 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0
                for v in self.pusher_half_extents)):
            raise ValueError(f"pusher_half_extents: expected two positive sizes (m), got {self.pusher_half_extents}")
        object.__setattr__(self, "pusher_half_extents", tuple(float(v) for v in self.pusher_half_extents))
        if not _is_margin(self.pusher_margin):
            raise ValueError(f"pusher_margin: must be a finite number >= 0 (m), got {self.pusher_margin!r}")

    @property
    def num_u(self) -> int:
        return int(round(self.u_share * self.num_objects))

    @property
    def shapes(self) -> tuple[str, ...]:
        """Object shapes in a fixed order (U-shapes first), the same for every sample."""
        return ("u",) * self.num_u + ("cube",) * (self.num_objects - self.num_u)


def _placement_attempts(n: int) -> int:
    return 2000 * n


def sample_scene(dist: SceneDistribution, seed: int, max_tries: int = 50) -> SceneSpec:
    """Draw a valid, unsorted scene. The same ``(dist, seed)`` always gives the same scene.

    Raises ValueError (naming ``packing`` / ``num_obstacles``) if the distribution's density
    cannot be placed in the workspace. Evaluation results depend on which scene a seed
    gives, so this sampler's draws stay as they are; the autoencoder's images come from
    another distribution, `training.sample_image_scene` (JAX, on the device).
    """
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed: must be a non-negative int, got {seed!r}")
    rng = np.random.default_rng(seed)
    shapes = dist.shapes
    total_area = sum(shape_area(s) for s in shapes)
    side = math.sqrt(total_area / dist.packing)
    w, h = dist.workspace
    margin = max(shape_radius(s) for s in shapes)
    if side + 2 * margin > min(w, h):
        raise ValueError(
            f"packing: {dist.num_objects} objects at packing {dist.packing} need a "
            f"{side:.3f} m square region, which does not fit the {w} x {h} m workspace"
        )
    for _ in range(max_tries):
        spec = _try_sample(dist, rng, shapes, side)
        if spec is None:
            continue
        footprints = np.stack([object_outline_world(o.shape, o.pose) for o in spec.objects])
        obstacle_fp = np.stack(
            [rect_corners(o.center, o.half_extents, o.yaw) for o in spec.obstacles]
        ) if spec.obstacles else np.zeros((0, 4, 2))
        if not _is_sorted_host(footprints, spec.classes, obstacle_fp, spec.num_classes, spec.eps):
            return spec
    raise ValueError(
        f"packing: could not place {dist.num_objects} objects and {dist.num_obstacles} obstacles "
        f"at packing {dist.packing} in {max_tries} tries; lower packing or num_obstacles"
    )


def sample_scenes(dist: SceneDistribution, seeds: Sequence[int], workers: int | None = 0) -> list[SceneSpec]:
    """`sample_scene` for each of ``seeds``, in that order, drawn in ``workers`` processes.

    ``workers``: 0 (default) draws them here, -1 in one process per CPU, ``None`` in one per CPU
    where there are more than 2 CPUs and 16 seeds or more, else here. A 20-cube scene takes
    0.3 s of one core and a 30-cube scene 0.6 s, so on a 16-core GPU host a batch of 300 scenes
    is drawn in seconds rather than minutes. The scenes are the same either way. The processes
    are spawned, so a script that calls this at its top level needs the ``if __name__ ==
    "__main__":`` guard (the CLI and notebooks need nothing). A seed that cannot be drawn raises
    ValueError naming it.
    """
    seeds = list(seeds)  # each checked by `sample_scene`
    cpus = os.cpu_count() or 1
    if workers is None:
        workers = -1 if cpus > 2 and len(seeds) >= 16 else 0
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < -1:
        raise ValueError(f"workers: must be -1, 0 or a number of processes, got {workers!r}")
    workers = cpus if workers == -1 else workers
    if workers == 0 or len(seeds) < 2:
        return [_sample_one((dist, s)) for s in seeds]
    import concurrent.futures
    import multiprocessing

    # spawn, not fork: the caller may hold JAX's threads or a GPU; the workers stay on the CPU.
    with concurrent.futures.ProcessPoolExecutor(min(workers, len(seeds)), mp_context=multiprocessing.get_context("spawn"),
                                                initializer=_cpu_only) as pool:
        return list(pool.map(_sample_one, [(dist, s) for s in seeds]))


def _sample_one(args) -> SceneSpec:
    dist, seed = args
    try:
        return sample_scene(dist, seed=seed)
    except ValueError as err:
        raise ValueError(f"seed {seed}: {err}") from None


def _cpu_only():
    import jax

    jax.config.update("jax_platforms", "cpu")


@functools.lru_cache(maxsize=None)
def _jitted_is_sorted(num_classes: int):
    # Imported lazily so that building scenes does not import JAX. Jitted once per class
    # count (and shape): eager op-by-op dispatch cost ~1.5 s per scene.
    import jax

    from pushsort_jax.objective import is_sorted

    return jax.jit(functools.partial(is_sorted, num_classes=num_classes))


def _is_sorted_host(footprints, classes, obstacle_footprints, num_classes, eps) -> bool:
    """Eq. (2) on host arrays, through the exact JAX implementation."""
    return bool(_jitted_is_sorted(num_classes)(np.asarray(footprints, np.float32), np.asarray(classes, np.int32),
                                               np.asarray(obstacle_footprints, np.float32), eps=eps))


def object_outline_world(shape: str, pose) -> np.ndarray:
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    local = shape_outline(shape)
    return local @ np.array([[c, s], [-s, c]]) + np.array([x, y])


def _try_sample(dist: SceneDistribution, rng, shapes, side) -> SceneSpec | None:
    w, h = dist.workspace
    placed: list[tuple[str, tuple[float, float, float], list[np.ndarray]]] = []
    # Place the larger U-shapes first: they are the hardest to fit.
    for shape in shapes:
        for _ in range(_placement_attempts(1)):
            pose = (
                float(rng.uniform(-side / 2, side / 2)),
                float(rng.uniform(-side / 2, side / 2)),
                float(rng.uniform(-math.pi, math.pi)),
            )
            r = object_rects(shape, pose)
            if not inside_workspace(r, (w - 0.002, h - 0.002)):
                continue
            if any(rects_overlap(r, other, dist.min_gap) for _, _, other in placed):
                continue
            placed.append((shape, pose, r))
            break
        else:
            return None
    # Equal class sizes (up to one), randomly assigned to the placed objects.
    classes = np.arange(len(shapes)) % dist.num_classes
    rng.shuffle(classes)
    objects = tuple(ObjectSpec(s, int(c), p) for (s, p, _), c in zip(placed, classes))
    obstacles = []
    all_rects = [r for _, _, r in placed]
    for _ in range(dist.num_obstacles):
        for _ in range(_placement_attempts(1)):
            # Area at most two cube areas (Sec. VI-A), aspect ratio at most 4.
            area = rng.uniform(0.5, 2.0) * CUBE_SIZE**2
            aspect = rng.uniform(1.0, 4.0)
            hx = math.sqrt(area * aspect) / 2
            hy = area / (4 * hx)
            center = (float(rng.uniform(-w / 2 + 0.03, w / 2 - 0.03)), float(rng.uniform(-h / 2 + 0.03, h / 2 - 0.03)))
            yaw = float(rng.uniform(-math.pi, math.pi))
            r = [rect_corners(center, (hx, hy), yaw)]
            # Keep obstacles a pusher-width away from objects and each other so that every
            # object starts reachable.
            if not inside_workspace(r, (w - 0.01, h - 0.01)):
                continue
            if any(rects_overlap(r, other, 0.03) for other in all_rects):
                continue
            obstacles.append(ObstacleSpec(center, (hx, hy), yaw))
            all_rects.append(r)
            break
        else:
            return None
    pusher = None
    for _ in range(_placement_attempts(1)):
        pose = (
            float(rng.uniform(-w / 2 + 0.04, w / 2 - 0.04)),
            float(rng.uniform(-h / 2 + 0.04, h / 2 - 0.04)),
            float(rng.choice(np.arange(8)) * math.pi / 4),
        )
        r = [rect_corners(pose[:2], dist.pusher_half_extents, pose[2])]
        low, high = dist.pusher_gap
        if any(rects_overlap(r, other, low) for other in all_rects):
            continue
        if not any(rects_overlap(r, other, high) for _, _, other in placed):
            continue
        pusher = PusherSpec(pose, tuple(dist.pusher_half_extents), float(dist.pusher_margin))
        break
    if pusher is None:
        return None
    return SceneSpec(
        objects=objects,
        pusher=pusher,
        num_classes=dist.num_classes,
        obstacles=tuple(obstacles),
        workspace=dist.workspace,
        eps=dist.eps,
    )


def aim_pusher(spec: SceneSpec, gap: float = 0.01) -> SceneSpec:
    """The scene with the pusher ``gap`` metres left of the leftmost object, facing +x.

    Action 0 (straight ahead) then pushes that object into the others: a push that is sure to
    make contact, for tests and benchmarks. Raises ValueError if the pusher does not fit there.
    """
    poses = spec.object_poses
    target = int(np.argmin(poses[:, 0]))
    x = poses[target, 0] - shape_radius(spec.objects[target].shape) - spec.pusher.half_extents[0] - gap
    pusher = PusherSpec((float(x), float(poses[target, 1]), 0.0), spec.pusher.half_extents)
    return dataclasses.replace(spec, pusher=pusher)


def sample_aimed_scenes(dist: SceneDistribution, count: int, first_seed: int = 0) -> list[SceneSpec]:
    """``count`` scenes of ``dist`` passed through `aim_pusher`, from consecutive seeds
    (seeds whose pusher does not fit beside the clump are skipped)."""
    out, seed = [], first_seed
    while len(out) < count:
        try:
            out.append(aim_pusher(sample_scene(dist, seed=seed)))
        except ValueError:
            pass
        seed += 1
    return out
