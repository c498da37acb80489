"""Config fields added after results were saved (`fields.added_field`), and the two of the physics
fidelity study (studies/physics_fidelity/): a task's own physics (`experiment.Task.physics`) and the pusher's size
(`scene.SceneDistribution.pusher_half_extents`).

Oracle for the hash: the config hash written into committed results by the code before these
fields existed; a config that does not use them must still produce it.
"""

from __future__ import annotations

import glob
import json
import os

import numpy as np
import pytest

from pushsort_jax import episode, experiment
from pushsort_jax.evaluate.trials import _TaskScenes
from pushsort_jax.experiment import Experiment, Method, Task, to_jsonable
from pushsort_jax.scene import SceneDistribution, sample_scene
from pushsort_jax.world import PhysicsConfig

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def committed(folder: str) -> str:
    """A committed eval folder: the paper's in results/, a study's in studies/<study>/."""
    found = glob.glob(os.path.join(REPO, "results", folder)) + glob.glob(os.path.join(REPO, "studies", "*", folder))
    assert len(found) == 1, (folder, found)
    return found[0]


@pytest.mark.parametrize("config, folder", [("table1", "eval_table1_cpu"), ("table2", "eval_table2_cpu"),
                                            ("study_reuse", "eval_study_reuse")])
def test_configs_that_use_no_added_field_keep_the_hash_of_their_saved_results(config, folder):
    with open(os.path.join(committed(folder), "results.jsonl")) as f:
        saved = json.loads(f.readline())["config_hash"]
    assert experiment.load_experiment(config).digest("mujoco") == saved


@pytest.mark.parametrize("config, folder", [
    ("planning_model", "eval_planning_model"), ("planning_skip", "eval_planning_skip"),
    ("planning_checked", "eval_planning_checked"), ("planning_margin", "eval_planning_margin"),
    ("planning_sleep", "eval_planning_sleep"), ("planning_sleep_substeps", "eval_planning_sleep_substeps"),
    ("planning_rollouts", "eval_planning_rollouts"), ("algorithm1", "eval_algorithm1")])
def test_the_planning_sweeps_give_the_hash_of_their_committed_folders(config, folder):
    """The sweeps share `configs._common.planning_method`; each still makes the cells its folder holds."""
    with open(os.path.join(committed(folder), "experiment.json")) as f:
        saved = json.load(f)["config_hash"]
    assert experiment.load_experiment(config).digest("mujoco") == saved


def test_an_added_field_enters_the_hash_only_when_it_is_set():
    plain = Task("t", SceneDistribution(num_objects=4))
    assert "physics" not in to_jsonable(plain)
    assert "pusher_half_extents" not in to_jsonable(plain.scene)
    physics = Task("t", SceneDistribution(num_objects=4), physics=PhysicsConfig(contact_friction=0.2))
    wide = Task("t", SceneDistribution(num_objects=4, pusher_half_extents=(0.01, 0.05)))
    assert to_jsonable(physics)["physics"]["contact_friction"] == 0.2
    assert to_jsonable(wide.scene)["pusher_half_extents"] == [0.01, 0.05]
    method = (Method("m", episode.PlannerConfig()),)
    digests = {Experiment("x", "", (t,), method).digest("mujoco") for t in (plain, physics, wide)}
    assert len(digests) == 3


def test_a_task_with_its_own_physics_gets_a_world_of_that_physics():
    task = Task("t", SceneDistribution(num_objects=4), physics=PhysicsConfig(hinge_armature_ratio=1.0))
    plain = Task("p", SceneDistribution(num_objects=4))
    exp = Experiment("x", "", (task, plain), (Method("m", episode.PlannerConfig()),),
                     physics=PhysicsConfig(contact_friction=0.2))
    assert exp.task_physics(task) == task.physics and exp.task_physics(plain) == exp.physics
    built = _TaskScenes.build(task, [0, 1], exp.task_physics(task))
    assert built.world.physics == task.physics
    with pytest.raises(ValueError, match="physics"):
        Task("t", SceneDistribution(num_objects=4), physics={"contact_friction": 0.2})


def test_the_pusher_size_changes_the_pusher_and_keeps_the_objects():
    base = SceneDistribution(num_objects=10)
    wide = SceneDistribution(num_objects=10, pusher_half_extents=(0.01, 0.05))
    for seed in range(3):
        a, b = sample_scene(base, seed), sample_scene(wide, seed)
        assert b.pusher.half_extents == (0.01, 0.05)
        np.testing.assert_array_equal(a.object_poses, b.object_poses)
        np.testing.assert_array_equal(a.classes, b.classes)
    for bad in [(0.01,), (0.01, 0.0), (0.01, -1.0), (0.01, float("nan")), (True, 0.02)]:
        with pytest.raises(ValueError, match="pusher_half_extents"):
            SceneDistribution(pusher_half_extents=bad)


def test_a_field_whose_default_is_a_new_behaviour_is_hashed_at_that_default():
    import dataclasses

    from pushsort_jax.fields import added_field

    @dataclasses.dataclass(frozen=True)
    class Config:
        old: int = 1
        same: bool = added_field(False)  # the old behaviour stays the default
        new: bool = added_field(True, before=False)  # a new default: configs that take it are new

    assert to_jsonable(Config()) == {"__type__": "Config", "old": 1, "new": True}
    assert to_jsonable(Config(new=False)) == {"__type__": "Config", "old": 1}, "the old behaviour: the old hash"
    assert to_jsonable(Config(same=True))["same"] is True
