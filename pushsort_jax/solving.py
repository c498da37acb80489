"""One random scene sorted by the closed loop and saved: what ``pushsort solve`` runs.

`solve_and_save` is the library function; `cli.py` only maps the command's flags onto
`scene.SceneDistribution` and `episode.PlannerConfig` and turns its `InputError` into one line.
A notebook calls it with the same dataclasses.
"""

from __future__ import annotations

import dataclasses
import os

import jax

from pushsort_jax import engines
from pushsort_jax import episode as episode_lib
from pushsort_jax import files
from pushsort_jax import mcts as mcts_lib
from pushsort_jax import world as world_lib
from pushsort_jax.errors import InputError
from pushsort_jax.experiment import to_jsonable
from pushsort_jax.scene import SceneDistribution, sample_scene


def solve_and_save(dist: SceneDistribution, config: episode_lib.PlannerConfig, out: str, *, seed: int = 0,
                   engine: str = "auto", policy: str | None = None, log=print) -> dict:
    """Sort the scene of ``seed`` from ``dist`` with Algorithm 1 (`episode.solve`); write
    ``OUT/result.json`` and ``OUT/episode.gif``. ``engine`` is a name or a pair PLAN+EXECUTE
    (`engines.resolve_pair`).

    ``config.planner`` is the search (an `mcts.MCTSConfig` for MCTS); ``policy``, a learned
    rollout policy (Sec. V-D) by what `policy.load_policy` takes (the shipped name
    ``"learned"``, an exported file or a training run directory), replaces
    ``config.rollout_policy``; ``log`` gets the header and one line per executed action.
    Returns `episode.solve`'s result dict with engine, config, scene, seed, versions and the
    ``paths`` written. Raises `errors.InputError` (a ValueError) naming the engine, the policy, the
    scene or the output directory.
    """
    from pushsort_jax import show

    try:
        engine, push_fn, execute_push = engines.resolve_pair(engine)  # a pair PLAN+EXECUTE too
        policy_params = None
        if policy is not None:
            from pushsort_jax import policy as policy_lib

            try:
                rollout, policy_params = policy_lib.load_policy(policy)
            except (ValueError, OSError) as err:
                raise ValueError(f"policy: {err}") from None
            config = dataclasses.replace(config, rollout_policy=rollout)
        spec = sample_scene(dist, seed=seed)
        if isinstance(config.planner, (mcts_lib.MCTSConfig, mcts_lib.RootParallelMCTS)):  # before allocating
            config.planner.check_memory(world_lib.initial_state(spec), world_lib.NUM_ACTIONS)
        search, trees = config.planner, 1
        if isinstance(search, mcts_lib.RootParallelMCTS):  # the log names the trees' own search
            search, trees = search.search, search.num_trees
        files.make_dir(out)
    except ValueError as err:
        raise InputError(str(err)) from None
    log(f"engine: {engine}   device: {jax.devices()[0].platform}   scene: {spec.num_objects} objects, "
        f"{spec.num_classes} classes, {len(spec.obstacles)} obstacles, seed {seed}")
    forest = f"{trees} root-parallel trees of " if trees > 1 else ""
    log(f"planner: {forest}n_max {search.max_iterations}, K {search.num_leaves}, d_max {search.rollout_depth}, "
        f"variant {search.variant}, lambda {config.lam}, rollout policy {policy or 'uniform'}, trap test "
        f"{'on' if config.use_trap_test else 'off'}  (the first step includes compilation)")
    if config.planning_physics is not None:
        log(f"planning physics: {config.planning_physics.overrides()} ({config.planning_physics.num_substeps} "
            f"substeps of {config.planning_physics.timestep * 1000:g} ms); executing in the default model"
            f"{', which checks every chosen action first' if config.check_action else ''}")
    if config.rollout_physics is not None:
        log(f"rollout physics: {config.rollout_physics.overrides()} ({config.rollout_physics.num_substeps} "
            f"substeps of {config.rollout_physics.timestep * 1000:g} ms); expansions stay in the planning model")

    def line(row):
        log(f"step {row['step']:3d}  g(x) {row['reward']:+9.4f}  g_hat {row['best_reward']:+9.4f}  "
            f"action {row['action']}  contact {int(row['contact'])}  {row['seconds']:6.2f}s")

    result, carry = episode_lib.solve(spec, config, jax.random.key(seed), push_fn=push_fn, on_step=line,
                                      policy_params=policy_params, execute_push=execute_push)
    result.update(engine=engine, config=to_jsonable(config), scene=to_jsonable(dist), seed=seed,
                  versions=episode_lib.versions())
    paths = dict(result=os.path.join(out, "result.json"), gif=os.path.join(out, "episode.gif"))
    files.write_json(paths["result"], result)
    steps = result["steps"]
    show.save_gif(paths["gif"], spec, carry.object_poses[: steps + 1], carry.pusher_poses[: steps + 1],
                  [f"step {t}  g={float(carry.rewards[t]):+.3f}" for t in range(steps + 1)])
    return dict(result, paths=paths)
