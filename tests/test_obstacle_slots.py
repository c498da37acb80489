"""Scenes of fewer obstacles than their world has slots (`world.shared_layout`, `PARKED_OBSTACLE_POSE`).

Figs. 5-6 run tasks of 1, 2 and 3 obstacles; with the spare slots parked 100 m off, one compiled world
runs all three, so `pushsort eval --mix-tasks` puts them in one batch. The oracle is the scene in a world
of its own obstacle count: g(x) (Eqs. 3-7) and Sorted(x) (Eq. 2) are the same numbers, I(x) the same to
float rounding, and an evaluation's trials (random rollout policy, MuJoCo C) the same trials, bit for bit.
"""

from __future__ import annotations

import dataclasses
import json
import os
import textwrap

import jax
import numpy as np
import pytest

from pushsort_jax import evaluate, experiment, render, rewards
from pushsort_jax import world as world_lib
from pushsort_jax.evaluate import lanes
from pushsort_jax.scene import SceneDistribution, sample_scene

CONFIG = textwrap.dedent('''
    import dataclasses

    from pushsort_jax.configs.smoke import EXPERIMENT as SMOKE
    from pushsort_jax.experiment import Task
    from pushsort_jax.scene import SceneDistribution

    # The smoke config's Ours, 8 actions, trap test off (no trial ends before its step cap by it).
    EXPERIMENT = dataclasses.replace(
        SMOKE, name="obstacle_slots", description="6 cubes, 2 classes, 1 and 2 obstacles; one U-shape task",
        tasks=tuple(Task(f"6 objs, {k} obstacles", SceneDistribution(num_objects=6, num_classes=2, num_obstacles=k))
                    for k in (1, 2))
              + (Task("6 objs, 2 U", SceneDistribution(num_objects=6, num_classes=2, num_obstacles=1, u_share=0.34)),),
        methods=tuple(dataclasses.replace(m, planner=dataclasses.replace(m.planner, max_steps=8, use_trap_test=False))
                      for m in SMOKE.methods[:1]),
        trials=2, batch_size=4)
''')
TASKS = ["6 objs, 1 obstacles", "6 objs, 2 obstacles"]
ONE = sample_scene(SceneDistribution(num_objects=10, num_classes=2, num_obstacles=1), seed=4)


def lines(path):
    with open(path) as f:
        return [json.loads(line) for line in f]


def test_the_shared_layout_has_the_most_obstacle_slots():
    one = world_lib.Layout.of(ONE)
    three = dataclasses.replace(one, num_obstacles=3)
    assert world_lib.shared_layout([one, three, one]) == three
    assert world_lib.shared_layout([one]) == one
    other_shapes = dataclasses.replace(three, shapes=("u",) + one.shapes[1:])
    assert world_lib.shared_layout([one, other_shapes]) is None
    assert world_lib.shared_layout([one, dataclasses.replace(one, workspace=(0.6, 0.5))]) is None
    # No obstacles and some do not mix: MuJoCo C collides a world with obstacles otherwise (midphase off).
    assert world_lib.shared_layout([one, dataclasses.replace(one, num_obstacles=0)]) is None


def test_run_batch_refuses_scenes_it_cannot_share_a_world_between_before_compiling():
    from pushsort_jax.evaluate import run_batch

    bare = sample_scene(SceneDistribution(num_objects=10, num_classes=2), seed=4)
    with pytest.raises(ValueError, match=r"^specs\[1\]: another layout than specs\[0\]"):
        run_batch([ONE, bare], object())


def test_spare_slots_are_parked_and_too_few_slots_are_refused():
    arrays = world_lib.scene_arrays(ONE, num_obstacles=3)
    native = world_lib.scene_arrays(ONE)
    np.testing.assert_array_equal(arrays.obstacle_poses[:1], native.obstacle_poses)
    np.testing.assert_array_equal(arrays.obstacle_poses[1:], np.float32([world_lib.PARKED_OBSTACLE_POSE] * 2))
    np.testing.assert_array_equal(arrays.obstacle_half_extents[1:], np.float32([world_lib.PARKED_OBSTACLE_HALF_EXTENTS] * 2))
    np.testing.assert_array_equal(world_lib.scene_arrays(ONE, num_obstacles=np.int64(3)).obstacle_poses,
                                  arrays.obstacle_poses)
    for bad in (0, True, 2.0):
        with pytest.raises(ValueError, match=f"num_obstacles: need an int of at least the scene's 1 obstacles, got {bad}"):
            world_lib.scene_arrays(ONE, num_obstacles=bad)


def test_parked_slots_change_no_reward_sortedness_or_image():
    layout = world_lib.Layout.of(ONE)
    worlds = world_lib.cached_world(layout), world_lib.cached_world(dataclasses.replace(layout, num_obstacles=3))
    state = world_lib.initial_state(ONE)
    draw = jax.jit(lambda w, a, st: render.render(w, a, st, 64), static_argnums=0)
    # The scene as drawn, its cubes gathered at the origin, and the classes in two rows 30 cm apart, clear of
    # the obstacle (sorted: a parked slot inside a class hull would make it unsorted).
    gathered = state.replace(object_poses=state.object_poses * np.array([0.2, 0.2, 1.0], np.float32))
    rows = np.stack([np.arange(10) % 5 * 0.04 - 0.08, np.where(ONE.classes == 0, -0.15, 0.15), np.zeros(10)], 1)
    clear = dataclasses.replace(ONE, obstacles=(dataclasses.replace(ONE.obstacles[0], center=(0.2, 0.0), yaw=0.0),))
    arrays = world_lib.scene_arrays(clear), world_lib.scene_arrays(clear, num_obstacles=3)
    sorted_rows = state.replace(object_poses=np.asarray(rows, np.float32))
    seen = []
    for st in (state, gathered, sorted_rows):
        for g_fn in (rewards.reward, rewards.WallReward()):
            g = [float(g_fn(w, a, st, num_classes=2, lam=rewards.DEFAULT_LAMBDA)) for w, a in zip(worlds, arrays)]
            assert g[0] == g[1] and np.isfinite(g[0])
        done = [bool(rewards.sorted_state(w, a, st, num_classes=2, eps=ONE.eps)) for w, a in zip(worlds, arrays)]
        assert done[0] == done[1]
        seen.append(done[0])
        images = [np.asarray(draw(w, a, st)) for w, a in zip(worlds, arrays)]
        # The same to float rounding (the compositing of 3 layers fuses otherwise than of 1): 1 ulp at 9 pixels.
        np.testing.assert_allclose(images[0], images[1], rtol=0, atol=3e-7)
        assert (images[0] == np.asarray(render.OBSTACLE_COLOR, np.float32)).all(-1).any()  # the real one is drawn
    assert seen == [False, False, True]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One evaluation with the two obstacle counts in one batch, and the same cells each in its own world."""
    path = tmp_path_factory.mktemp("config") / "obstacle_slots.py"
    path.write_text(CONFIG)
    exp = experiment.load_experiment(str(path))
    kw = dict(engine="mujoco", batch_size=4, segment_actions=2, tasks=TASKS, progress=False)
    together, apart = (str(tmp_path_factory.mktemp(name)) for name in ("together", "apart"))
    evaluate.run(exp, together, mix_tasks=True, **kw)
    evaluate.run(exp, apart, **kw)
    return exp, lines(os.path.join(together, "results.jsonl")), lines(os.path.join(apart, "results.jsonl"))


def test_tasks_of_other_obstacle_counts_form_one_batch(runs):
    exp, _, _ = runs
    todo = {(t.name, m.name): [0, 1] for t, m in exp.cells()}
    world_of = lambda task: (world_lib.Layout.of(sample_scene(task.scene, 0)), exp.task_physics(task))  # noqa: E731
    batches = [[t.name for t in tasks] for _, tasks in lanes._batches(exp, todo, world_of, mix_tasks=True)]
    assert batches == [TASKS, ["6 objs, 2 U"]]  # a U-shape is another layout, whatever its obstacles


def test_a_scene_in_a_wider_world_runs_the_trial_it_runs_in_its_own(runs):
    _, together, apart = runs
    by_key = {(r["task"], r["seed"]): r for r in apart}
    assert sorted(by_key) == sorted((r["task"], r["seed"]) for r in together) == [(t, s) for t in TASKS for s in (0, 1)]
    for r in together:
        a = by_key[(r["task"], r["seed"])]
        assert r["batch_tasks"] == TASKS and "batch_tasks" not in a
        assert (r["steps"], r["success"], r["failure_reason"], r["actions"]) == (
            a["steps"], a["success"], a["failure_reason"], a["actions"])
        assert r["rewards"] == a["rewards"] and r["final_object_poses"] == a["final_object_poses"]
    # Both tasks' trials pushed cubes, so the padded world's physics was asked, not only its search.
    assert {r["task"] for r in together if r["rewards"][-1] != r["rewards"][0]} == set(TASKS)
