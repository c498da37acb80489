"""Trials of one batch: scenes shared by a task's methods, friction noise, `run_batch`."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys

import jax
import numpy as np
from jax.sharding import PartitionSpec

from pushsort_jax import engines as engines_lib
from pushsort_jax import episode as episode_lib
from pushsort_jax import files
from pushsort_jax import world as world_lib
from pushsort_jax.evaluate.programs import TRIAL_AXIS, _global, _program, trial_mesh
from pushsort_jax.experiment import Method, Task, short_hash, to_jsonable
from pushsort_jax.pytree import pad_batch, stack
from pushsort_jax.scene import sample_scenes, scene_from_jsonable, scene_to_jsonable


def friction_scale(seed: int, num_objects: int, noise: float) -> np.ndarray:
    """1 + p z per object (Table III), redrawn while below 0.05; ones when p = 0."""
    if noise == 0:
        return np.ones(num_objects, np.float32)
    rng = np.random.default_rng([seed, 7477])
    out = 1.0 + noise * rng.standard_normal(num_objects)
    while np.any(out < 0.05):
        bad = out < 0.05
        out[bad] = 1.0 + noise * rng.standard_normal(int(bad.sum()))
    return out.astype(np.float32)


@dataclasses.dataclass
class _TaskScenes:
    """Scenes of one task, sampled once and shared by its methods (paired comparisons)."""

    world: world_lib.World
    specs: dict[int, object]

    @classmethod
    def build(cls, task: Task, seeds, physics, cache_dir: str | None = None,
              workers: int | None = 0, keep: bool = True) -> "_TaskScenes":
        """The scenes of ``seeds``, drawn by `sample_scene`, or read from ``cache_dir``'s file of the task's
        distribution (`scene_cache_path`), which gets the newly drawn ones: a run that stops and starts
        again, here or on another machine, draws each of its folder's scenes once (a 30-cube scene takes
        0.6 s of one core; `sample_scenes` draws them in ``workers`` processes). Process 0 writes the file;
        with ``keep`` False nothing is written (a tool that only looks at a folder)."""
        cached = {} if cache_dir is None else _read_scene_cache(scene_cache_path(cache_dir, task.scene))
        missing = [seed for seed in seeds if seed not in cached]
        try:  # in processes, on a host of many cores: 300 scenes in seconds
            drawn = dict(zip(missing, sample_scenes(task.scene, missing, workers)))
        except ValueError as err:
            raise ValueError(f"task {task.name!r}, {err}") from None
        specs = {seed: cached[seed] if seed in cached else drawn[seed] for seed in seeds}
        if keep and cache_dir is not None and set(specs) - set(cached) and jax.process_index() == 0:
            data = dict(distribution=to_jsonable(task.scene),
                        scenes={str(s): scene_to_jsonable(spec) for s, spec in sorted({**cached, **specs}.items())})
            with files.atomic_open(scene_cache_path(cache_dir, task.scene)) as f:
                json.dump(data, f, separators=(",", ":"))
        first = next(iter(specs.values()))
        world = world_lib.cached_world(world_lib.Layout.of(first), physics)
        for seed, spec in specs.items():
            if world_lib.Layout.of(spec) != world.layout:
                raise ValueError(f"task {task.name!r}: scene of seed {seed} has another layout than seed "
                                 f"{next(iter(specs))} (object shapes or obstacle count differ)")
        return cls(world=world, specs=specs)

    def batch_arrays(self, seeds: list[int], friction_noise: float = 0.0, num_obstacles: int | None = None):
        """Host arrays of a batch of this task's ``seeds``: (arrays, states, key data, execute arrays), with
        ``num_obstacles`` obstacle slots (`lane_arrays`)."""
        return lane_arrays([(self.specs[s], s, friction_noise) for s in seeds], num_obstacles)


def scene_cache_path(out_dir: str, distribution) -> str:
    """Where a results folder keeps the scenes it drew from ``distribution`` (a `SceneDistribution`)."""
    return os.path.join(out_dir, f"scenes-{short_hash(to_jsonable(distribution))}.json")


def _read_scene_cache(path: str) -> dict[int, object]:
    """``{seed: SceneSpec}`` of a scene file (`_TaskScenes.build`); empty if there is none or it is unreadable."""
    if not os.path.exists(path):
        return {}
    try:
        with open(path) as f:
            data = json.load(f)
        return {int(s): scene_from_jsonable(spec) for s, spec in data["scenes"].items()}
    except (OSError, ValueError, KeyError, TypeError) as err:
        print(f"ignoring {path}: unreadable ({err}); its scenes are drawn again", file=sys.stderr)
        return {}


def lane_arrays(lanes: list[tuple], num_obstacles: int | None = None) -> tuple:
    """Host arrays of a batch, one ``(scene spec, seed, friction noise)`` per lane (the lanes of one
    layout, of one task or several): (arrays, states, key data, execute arrays). ``num_obstacles``: the
    world's obstacle slots, where its scenes have fewer (`world.shared_layout`; None: the scenes' own)."""
    arrays = [world_lib.scene_arrays(spec, num_obstacles=num_obstacles) for spec, _, _ in lanes]
    execute = [world_lib.scene_arrays(spec, friction_scale(seed, spec.num_objects, noise), num_obstacles)
               for spec, seed, noise in lanes]
    states = [world_lib.initial_state(spec) for spec, _, _ in lanes]
    keys = np.stack([np.asarray(jax.random.key_data(jax.random.key(seed))) for _, seed, _ in lanes])
    return stack(arrays, np), stack(states, np), keys, stack(execute, np)


def method_config(method: Method) -> tuple:
    """The method's closed-loop config and its policy params: with the learned rollout policy
    of ``method.policy`` loaded (`policy.load_policy`: a shipped name, an exported file or a run
    directory) if it names one, else as it is and None."""
    if method.policy is None:
        return method.planner, None
    from pushsort_jax import policy as policy_lib

    rollout_policy, params = policy_lib.load_policy(method.policy)
    return dataclasses.replace(method.planner, rollout_policy=rollout_policy), params


def run_batch(specs, config: episode_lib.PlannerConfig, *, seeds=None, engine: str = "auto",
              physics: world_lib.PhysicsConfig = world_lib.PhysicsConfig(), policy_params=None,
              friction_noise: float = 0.0, devices=None) -> episode_lib.EpisodeState:
    """Closed-loop episodes of one batch of scenes (one layout but for the obstacle count) as ONE sharded program.

    The notebook-sized entry point: ``specs`` (a list of `SceneSpec`), a planner config, and
    per-trial PRNG seeds (default 0..B-1). The scenes may have 1 or more obstacles each: the batch's
    world has the most, and a scene's other slots are parked (`world.shared_layout`), which leaves its
    pushes and rewards as they are and its images to float rounding (so a learned rollout policy's
    trial may part from the one in its own world at a near tie). Returns the batched `episode.EpisodeState` as host
    numpy arrays (``out.success[b]``, ``out.step[b]``, ``out.rewards[b, t]``, ...).
    """
    specs = list(specs)
    if not specs:
        raise ValueError("specs: need at least one scene")
    seeds = list(range(len(specs))) if seeds is None else list(seeds)
    if len(seeds) != len(specs):
        raise ValueError(f"seeds: {len(seeds)} seeds for {len(specs)} scenes")
    if len(set(seeds)) != len(seeds):  # scenes are keyed by seed: a repeat would run one scene twice
        repeated = sorted({s for s in seeds if seeds.count(s) > 1})
        raise ValueError(f"seeds: each scene needs its own seed, got {repeated} more than once")
    _, push_fn, execute_push = engines_lib.resolve_pair(engine)  # a pair PLAN+EXECUTE too
    layouts = [world_lib.Layout.of(spec) for spec in specs]
    for i, layout in enumerate(layouts):
        if world_lib.shared_layout([layouts[0], layout]) is None:
            raise ValueError(f"specs[{i}]: another layout than specs[0] (object shapes, workspace or pusher, or "
                             f"obstacles where specs[0] has none or none where it has some)")
    world = world_lib.cached_world(world_lib.shared_layout(layouts), physics)
    scenes = _TaskScenes(world=world, specs=dict(zip(seeds, specs)))
    mesh = trial_mesh(devices)
    batch = pad_batch(seeds, len(seeds) + -len(seeds) % mesh.devices.size)  # every device the same share
    arrays, states, keys, execute = scenes.batch_arrays(batch, friction_noise, world.num_obstacles)
    problem = episode_lib.Problem(world=world, num_classes=specs[0].num_classes, eps=specs[0].eps, plan_push=push_fn,
                                   execute_push=execute_push)
    spec = PartitionSpec(TRIAL_AXIS)
    out = _program(problem, config, mesh)(
        _global(arrays, mesh, spec), _global(states, mesh, spec), _global(keys, mesh, spec),
        _global(execute, mesh, spec), _global(policy_params, mesh, PartitionSpec()))
    out = out.replace(key=jax.random.key_data(out.key))  # host numpy cannot hold typed keys
    return jax.tree.map(lambda x: np.asarray(x)[: len(specs)], out)


def batch_stats(out: episode_lib.EpisodeState) -> dict:
    """Success rate and mean +- s.e.m. of steps over the successes, as the paper reports them."""
    success = np.asarray(out.success)
    steps = np.asarray(out.step)[success].astype(float)
    return dict(trials=int(success.size), success_rate=float(success.mean()),
                steps_mean=float(steps.mean()) if steps.size else None,
                steps_sem=float(steps.std(ddof=1) / math.sqrt(steps.size)) if steps.size > 1 else None)
