"""`pushsort eval --mix-tasks`: the cells of one scene layout share a batch's lanes.

The oracle is the same evaluation without mixing, at the same batch size: a 3-class task's trials
run the same program either way, and a 2-class task's, planned with 3 classes (the empty one left
out of g(x) and Sorted(x)), are the same trials to float rounding. A mixed batch stopped by its
time budget continues from its checkpoint to the uninterrupted run's trials.
"""

from __future__ import annotations

import json
import os
import textwrap

import numpy as np
import pytest

from pushsort_jax import cli, evaluate, experiment
from pushsort_jax.evaluate import lanes, results
from pushsort_jax.evaluate.trials import _TaskScenes
from pushsort_jax.scene import sample_scene

CONFIG = textwrap.dedent('''
    import dataclasses

    from pushsort_jax.configs.smoke import EXPERIMENT as SMOKE
    from pushsort_jax.experiment import Method, Task
    from pushsort_jax.scene import SceneDistribution

    # The smoke config's two planners, 4 actions, trap test off (no trial ends before its step cap by it).
    EXPERIMENT = dataclasses.replace(
        SMOKE, name="mixed",
        description="two tasks of one layout (6 cubes, 2 and 3 classes) and one of another (8 cubes)",
        tasks=(Task("6 objs, 2 classes", SceneDistribution(num_objects=6, num_classes=2)),
               Task("6 objs, 3 classes", SceneDistribution(num_objects=6, num_classes=3)),
               Task("8 objs, 2 classes", SceneDistribution(num_objects=8, num_classes=2))),
        methods=tuple(Method(m.name, dataclasses.replace(m.planner, max_steps=4, use_trap_test=False))
                      for m in SMOKE.methods),
        trials=2, batch_size=4)
''')
SIX = ["6 objs, 2 classes", "6 objs, 3 classes"]
KW = dict(engine="mujoco", batch_size=4, segment_actions=2, tasks=SIX, methods=["Ours"], progress=False)


def lines(path):
    with open(path) as f:
        return [json.loads(line) for line in f]


@pytest.fixture(scope="module")
def config(tmp_path_factory):
    path = tmp_path_factory.mktemp("config") / "mixed.py"
    path.write_text(CONFIG)
    return str(path), experiment.load_experiment(str(path))


def test_a_methods_tasks_of_one_layout_form_one_batch(config):
    _, exp = config
    todo = {(t.name, m.name): [0, 1] for t, m in exp.cells()}
    built = {}

    def scenes(task):  # as `lanes._run_cells` asks, from the task's scenes
        world = built.setdefault(task.name, _TaskScenes.build(task, [0, 1], exp.task_physics(task))).world
        return world.layout, world.physics

    names = lambda batches: [(m.name, [t.name for t in tasks]) for m, tasks in batches]  # noqa: E731
    assert names(lanes._batches(exp, todo, scenes, mix_tasks=True)) == [
        ("Ours", SIX), ("Greedy-one-step", SIX), ("Ours", ["8 objs, 2 classes"]),
        ("Greedy-one-step", ["8 objs, 2 classes"])]
    assert names(lanes._batches(exp, todo, scenes, mix_tasks=False)) == [
        (m.name, [t.name]) for t, m in exp.cells()]
    # A cell without trials left joins no batch; the cells that have some still mix.
    todo[("6 objs, 2 classes", "Ours")] = []
    assert names(lanes._batches(exp, todo, scenes, mix_tasks=True))[:2] == [
        ("Greedy-one-step", SIX), ("Ours", ["6 objs, 3 classes"])]


def test_the_tasks_take_turns_in_a_mixed_queue():
    assert lanes._interleaved({"a": [0, 1, 2], "b": [5]}) == [("a", 0), ("b", 5), ("a", 1), ("a", 2)]


@pytest.fixture(scope="module")
def mixed(config, tmp_path_factory):
    """The CLI's mixed run, and the same cells without mixing (same batch size)."""
    path, exp = config
    out = str(tmp_path_factory.mktemp("mixed"))
    assert cli.main(["eval", path, "--engine", "mujoco", "--batch-size", "4", "--segment-actions", "2", "--tasks",
                     *SIX, "--methods", "Ours", "--mix-tasks", "--out", out]) == 0
    apart = str(tmp_path_factory.mktemp("apart"))
    evaluate.run(exp, apart, **KW)
    return exp, out, lines(os.path.join(out, "results.jsonl")), lines(os.path.join(apart, "results.jsonl"))


def test_mixed_trials_are_the_trials_of_each_cell_run_alone(mixed):
    _, _, together, alone = mixed
    by_key = {(r["task"], r["seed"]): r for r in alone}
    assert sorted(by_key) == sorted((r["task"], r["seed"]) for r in together) == [(t, s) for t in SIX for s in (0, 1)]
    for r in together:
        a = by_key[(r["task"], r["seed"])]
        assert r["batch_tasks"] == SIX and "batch_tasks" not in a
        assert (r["steps"], r["success"], r["failure_reason"]) == (a["steps"], a["success"], a["failure_reason"])
        np.testing.assert_allclose(r["rewards"], a["rewards"], rtol=1e-5)
        if r["task"] == "6 objs, 3 classes":  # the same program, lane for lane
            assert r["rewards"] == a["rewards"]
    # The two tasks' scenes differ (classes), so a lane that ran the wrong task's scene shows.
    assert {r["rewards"][0] for r in together if r["seed"] == 0} == {
        by_key[(t, 0)]["rewards"][0] for t in SIX} and len({by_key[(t, 0)]["rewards"][0] for t in SIX}) == 2


def test_a_shared_batch_counts_its_wall_time_once(mixed):
    exp, out, _, _ = mixed
    runs = results.load_cell_runs(out, exp.digest("mujoco"))
    one = [results.cell_wall_time(runs, task, "Ours") for task in SIX]
    total = results.total_wall_time(runs, [(task, "Ours") for task in SIX])
    assert one[0][0] == one[1][0] == total[0]  # one batch, one run: the same seconds, not twice
    assert total[1] == one[0][1] + one[1][1] == 4
    md = open(os.path.join(out, "summary.md")).read()
    assert "for 4 trials" in md and "counted once" in md


def test_a_stopped_mixed_batch_continues_to_the_same_trials(mixed, tmp_path):
    exp, _, together, _ = mixed
    first = evaluate.run(exp, str(tmp_path), time_budget=0, mix_tasks=True, **KW)
    saved = evaluate.inflight_path(str(tmp_path), " + ".join(SIX), "Ours")
    assert os.path.exists(saved) and first == []  # 2 of 4 actions: no trial has ended
    meta, _ = evaluate.inflight.read_inflight(saved)
    assert meta["lane_tasks"] == [SIX[0], SIX[1], SIX[0], SIX[1]] and meta["lanes"] == [0, 0, 1, 1]
    rest = evaluate.run(exp, str(tmp_path), mix_tasks=True, **KW)
    assert not os.path.exists(saved)
    drop = ("time", "planning_seconds_per_action", "trial_seconds", "compile_seconds")
    strip = lambda rows: sorted((tuple(sorted((k, json.dumps(v)) for k, v in r.items() if k not in drop))  # noqa: E731
                                 for r in rows))
    assert strip(rest) == strip(together)


def _stopped_with_a_marked_checkpoint(exp, out, kw):
    """Run ``kw``'s cell (6 x 2, Ours) for one segment; mark seed 0's g(x_0) in its checkpoint as 123."""
    assert evaluate.run(exp, out, time_budget=0, **kw) == []
    cell = evaluate.inflight_path(out, SIX[0], "Ours")
    meta, named = evaluate.inflight.read_inflight(cell)
    assert meta["lanes"] == [0, 1, None, None]
    with np.load(cell) as z:
        files = dict(z)
    leaf = f"leaf{list(named).index('rewards')}"
    files[leaf] = files[leaf].copy()
    files[leaf][0, 0] = 123.0  # seed 0's g(x_0), as the checkpoint holds it
    np.savez_compressed(cell, **files)
    return cell


def test_a_cells_own_trials_in_flight_continue_in_a_mixed_batch(mixed, tmp_path, capsys):
    """A run without --mix-tasks stopped with 6 x 2's trials in flight; the mixed run takes them over
    from that cell's checkpoint (a reward marked in the file shows up in the line), not from scratch."""
    exp, _, together, alone = mixed
    kw = dict(KW, tasks=SIX[:1])
    cell = _stopped_with_a_marked_checkpoint(exp, str(tmp_path), kw)
    rows = evaluate.run(exp, str(tmp_path), mix_tasks=True, **KW)
    assert "its trials in flight continue in the batch of 6 objs, 2 classes + 6 objs, 3 classes" in capsys.readouterr().err
    assert not os.path.exists(cell) and len(rows) == 4
    by_key = {(r["task"], r["seed"]): r for r in rows}
    assert by_key[(SIX[0], 0)]["rewards"][0] == 123.0
    reference = {(r["task"], r["seed"]): r for r in alone}
    for key, r in by_key.items():
        assert r["steps"] == reference[key]["steps"]
        np.testing.assert_allclose(r["rewards"][1:], reference[key]["rewards"][1:], rtol=1e-5)


def test_a_mixed_batch_goes_on_in_the_batch_of_its_cells_left(mixed, tmp_path, capsys):
    """A mixed batch is named by the tasks it runs: once one of its cells is done, the same command forms a
    batch of the others under another name. That batch takes over the earlier one's trials in flight (a
    reward marked in the file shows up in the line), not from scratch; while the file still holds trials
    of a task outside the batch (here: a run narrowed to 6 x 3), it is left as it is."""
    import shutil

    exp, _, together, _ = mixed
    out = str(tmp_path / "out")
    assert evaluate.run(exp, out, time_budget=0, mix_tasks=True, **KW) == []
    saved = evaluate.inflight_path(out, " + ".join(SIX), "Ours")
    narrowed = str(tmp_path / "narrowed")
    shutil.copytree(out, narrowed)
    assert evaluate.run(exp, narrowed, time_budget=0, mix_tasks=True, **dict(KW, tasks=SIX[1:])) == []
    assert "left as it is: the batch of 6 objs, 2 classes + 6 objs, 3 classes also has trials of 6 objs, 2 classes" \
        in capsys.readouterr().err
    assert os.path.exists(os.path.join(narrowed, os.path.basename(saved)))
    # As the checkpoint is once 6 x 2's trials are written: their lanes idle; seed 0 of 6 x 3 marked.
    meta, named = evaluate.inflight.read_inflight(saved)
    with np.load(saved) as z:
        files = dict(z)
    meta["lanes"] = [None if task == SIX[0] else seed for task, seed in zip(meta["lane_tasks"], meta["lanes"])]
    files["meta"] = np.asarray(json.dumps(meta))
    leaf = f"leaf{list(named).index('rewards')}"
    files[leaf] = files[leaf].copy()
    files[leaf][meta["lane_tasks"].index(SIX[1]), 0] = 123.0  # the first 6 x 3 lane holds seed 0
    np.savez_compressed(saved, **files)
    rows = evaluate.run(exp, out, mix_tasks=True, **dict(KW, tasks=SIX[1:]))
    err = capsys.readouterr().err
    assert ("the trials in flight of the batch of 6 objs, 2 classes + 6 objs, 3 classes continue in the batch of "
            "6 objs, 3 classes") in err and "6 objs, 3 classes | Ours: 2 trials in flight go on after 2-2 actions" in err
    assert not os.path.exists(saved) and sorted(r["seed"] for r in rows) == [0, 1]
    reference = {r["seed"]: r for r in together if r["task"] == SIX[1]}
    for r in rows:
        assert r["task"] == SIX[1] and r["steps"] == reference[r["seed"]]["steps"]
        assert r["rewards"][0] == (123.0 if r["seed"] == 0 else reference[r["seed"]]["rewards"][0])
        np.testing.assert_allclose(r["rewards"][1:], reference[r["seed"]]["rewards"][1:], rtol=1e-5)


def test_adopted_cells_bring_their_trials_in_flight(mixed, tmp_path):
    """`evaluate.adopt` into a folder of another config (the same cell renamed, a method added) copies the
    cell's checkpoint under the new names and hash: the run there continues the trials, it does not restart."""
    import dataclasses

    from pushsort_jax.experiment import Method

    exp, _, _, alone = mixed
    source = str(tmp_path / "source")
    _stopped_with_a_marked_checkpoint(exp, source, dict(KW, tasks=SIX[:1]))
    ours = next(m for m in exp.methods if m.name == "Ours")
    sweep = dataclasses.replace(exp, name="sweep", methods=(Method("Ours, renamed", ours.planner),
                                                            next(m for m in exp.methods if m.name != "Ours")))
    here = str(tmp_path / "here")
    assert evaluate.adopt(sweep, here, [source], engine="mujoco") == []  # no trial had ended
    meta, _ = evaluate.inflight.read_inflight(evaluate.inflight_path(here, SIX[0], "Ours, renamed"))
    assert (meta["task"], meta["method"], meta["config_hash"]) == (SIX[0], "Ours, renamed", sweep.digest("mujoco"))
    # The source's wall-time record of the cell comes along, once however often the cell is adopted.
    before = results.cell_wall_time(results.load_cell_runs(source, exp.digest("mujoco")), SIX[0], "Ours")
    assert evaluate.adopt(sweep, here, [source], engine="mujoco") == []
    runs = results.load_cell_runs(here, sweep.digest("mujoco"))
    assert results.cell_wall_time(runs, SIX[0], "Ours, renamed") == before and before[0] > 0
    assert all(r["adopted_from"]["out"] == source for r in runs)
    rows = evaluate.run(sweep, here, **dict(KW, tasks=SIX[:1], methods=["Ours, renamed"]))
    runs = results.load_cell_runs(here, sweep.digest("mujoco"))
    assert results.cell_wall_time(runs, SIX[0], "Ours, renamed")[0] > before[0]  # this run's time added
    assert [r["rewards"][0] for r in rows if r["seed"] == 0] == [123.0]
    reference = {r["seed"]: r for r in alone if r["task"] == SIX[0]}
    assert sorted(r["seed"] for r in rows) == [0, 1]
    for r in rows:
        assert r["steps"] == reference[r["seed"]]["steps"] and r["rewards"][1:] == reference[r["seed"]]["rewards"][1:]


def test_a_results_folder_draws_each_scene_once(config, tmp_path, monkeypatch, capsys):
    """`_TaskScenes.build` with a cache folder: the scenes drawn are kept (exactly), a later build reads
    them and draws only the seeds it lacks; an unreadable file is said and drawn again."""
    from pushsort_jax.evaluate import trials

    _, exp = config
    task = exp.tasks[1]
    first = _TaskScenes.build(task, [0, 1], exp.task_physics(task), cache_dir=str(tmp_path))
    path = trials.scene_cache_path(str(tmp_path), task.scene)
    drawn = []
    real = trials.sample_scenes
    monkeypatch.setattr(trials, "sample_scenes",
                        lambda dist, seeds, workers: drawn.extend(seeds) or real(dist, seeds, workers))
    again = _TaskScenes.build(task, [0, 1, 2], exp.task_physics(task), cache_dir=str(tmp_path))
    assert drawn == [2] and again.specs[0] == first.specs[0] and again.specs[1] == first.specs[1]
    assert sorted(json.load(open(path))["scenes"]) == ["0", "1", "2"]
    assert again.specs[2] == sample_scene(task.scene, seed=2)
    open(path, "w").write("{not json")
    assert _TaskScenes.build(task, [0], exp.task_physics(task), cache_dir=str(tmp_path)).specs[0] == first.specs[0]
    assert "its scenes are drawn again" in capsys.readouterr().err and drawn == [2, 0]


def test_a_trial_replays_from_its_line(mixed, config, tmp_path, capsys):
    """studies/_tools/replay.py: a mixed batch's trials replayed from their lines' actions on the C engine
    give the lines' g(x) after every action and their end states (the exact check passes), a picture and
    `failures.py`'s trajectories.npz; a line whose action was changed parts from its replay, and says
    where; a line without actions is refused by name."""
    from pushsort_jax.studies._tools import failures, replay

    path, _ = config
    _, out, together, _ = mixed
    task = SIX[1]
    args = [out, "--config", path, "--task", task, "--method", "Ours", "--seeds", "0", "1"]
    before = sorted(os.listdir(out))
    assert replay.main(args + ["--out", str(tmp_path / "a")]) == 0
    assert sorted(os.listdir(out)) == before  # it only reads the results folder
    assert "replay = the eval trial" in capsys.readouterr().out
    data, meta, _, kept_task, _ = failures.load_kept(str(tmp_path / "a"))
    assert kept_task.name == task and meta["seeds"] == [0, 1] and os.path.exists(tmp_path / "a" / "final_seed1.png")
    line = next(r for r in together if r["task"] == task and r["seed"] == 1)
    assert int(data["step"][1]) == line["steps"] == len(line["actions"])
    np.testing.assert_allclose(data["rewards"][1][:line["steps"] + 1], line["rewards"], rtol=1e-5)
    np.testing.assert_allclose(data["object_poses"][1][line["steps"]], line["final_object_poses"], atol=2e-6)

    changed = tmp_path / "changed"
    changed.mkdir()
    for name in os.listdir(out):
        if name.endswith(".json"):
            (changed / name).write_text(open(os.path.join(out, name)).read())
    edited = [dict(r, actions=[(a + 5) % 10 for a in r["actions"]]) if r["task"] == task and r["seed"] == 1 else r
              for r in together]
    (changed / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in edited))
    args[0] = str(changed)
    assert replay.main(args + ["--out", str(tmp_path / "b")]) == 1
    assert "parts from the eval trial" in capsys.readouterr().out

    (changed / "results.jsonl").write_text("".join(
        json.dumps({k: v for k, v in r.items() if k != "actions"}) + "\n" for r in together))
    with pytest.raises(SystemExit):
        replay.main(args + ["--out", str(tmp_path / "c")])
    assert "predate the recorded actions" in capsys.readouterr().err


def test_one_table_from_folders_of_several_engines(mixed, config, tmp_path, capsys):
    """`pushsort eval --combine`: each cell from the folder with the most trials of it (the first on a tie),
    tagged with that folder's number, the others that ran it noted, cells no folder ran 'not run'; the csv
    names each row's folder and engine; a folder of another config is refused by name."""
    path, exp = config
    _, out, together, _ = mixed
    other = tmp_path / "box2d"  # the same cells as if run on another engine: the table must keep them apart
    other.mkdir()
    meta = json.load(open(os.path.join(out, "experiment.json")))
    digest = exp.digest("box2d")
    json.dump(dict(meta, engine="box2d", config_hash=digest), open(other / "experiment.json", "w"))
    kept = [dict(r, engine="box2d", config_hash=digest, success=False, failure_reason="no_contact")
            for r in together if r["task"] == SIX[0]]
    (other / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in kept[:1]))
    table_path = str(tmp_path / "table.md")
    assert cli.main(["eval", path, "--combine", out, str(other), "--out", table_path]) == 0
    text = open(table_path).read()
    assert f"(1) `{out}`: engine mujoco" in text and f"(2) `{other}`: engine box2d" in text
    assert f"- {SIX[0]} | Ours: also 1 trials (0% sorted) in (2)" in text
    row = next(line for line in text.splitlines() if line.startswith(f"| {SIX[0]} |"))
    assert row.count("not run") == 1 and "(1)" in row and "(2)" not in row  # Greedy-one-step ran nowhere
    eight = next(line for line in text.splitlines() if line.startswith("| 8 objs, 2 classes |"))
    assert eight.count("not run") == 2 and "(1)" not in eight  # a task no folder ran
    rows = {(r["task"], r["method"]): r for r in csv_rows(str(tmp_path / "table.csv"))}
    assert rows[(SIX[1], "Ours")]["source"] == out and rows[(SIX[1], "Ours")]["engine"] == "mujoco"
    assert rows[(SIX[1], "Ours")]["trials"] == "2" and rows[(SIX[0], "Greedy-one-step")]["source"] == ""
    # Listed first, the other engine's folder wins the tie of trials no more: it has 1 trial to 2.
    assert cli.main(["eval", path, "--combine", str(other), out, "--out", table_path]) == 0
    assert f"- {SIX[0]} | Ours: also 1 trials (0% sorted) in (1)" in open(table_path).read()
    with pytest.raises(SystemExit):
        cli.main(["eval", path, "--combine", out, "--summary-only", "--out", table_path])
    assert "--combine writes one table of existing folders to --out: it takes no --adopt" in capsys.readouterr().err
    json.dump(dict(meta, name="another"), open(other / "experiment.json", "w"))
    with pytest.raises(SystemExit):
        cli.main(["eval", path, "--combine", out, str(other), "--out", table_path])
    assert f"--combine {other}: holds results of config 'another'" in capsys.readouterr().err


def csv_rows(path):
    import csv

    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("workers", [-2, 1.5, True])
def test_a_bad_scene_worker_count_is_refused_before_anything_is_written(config, tmp_path, workers):
    _, exp = config
    with pytest.raises(ValueError, match="^scene_workers: must be None, -1, 0 or a number of processes"):
        evaluate.run(exp, str(tmp_path), scene_workers=workers, **KW)
    assert os.listdir(tmp_path) == []
