"""`pushsort eval`: configs, resumable results, summaries, sharding over devices and processes.

The slow parts run real evaluations of the ``smoke`` config: one is killed with SIGKILL
mid-run and resumed; the sharded (two fake CPU devices) and the multi-process
(``jax.distributed``, two local processes) runs must reproduce the single-device trials.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
import types

import numpy as np
import pytest

from pushsort_jax import cli, episode, evaluate, experiment

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMOKE = experiment.load_experiment("smoke")
ENV = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1")


def lines(path):
    with open(path) as f:
        return [json.loads(line) for line in f]


def key(row):
    return (row["task"], row["method"], row["seed"])


# -- configs -------------------------------------------------------------------------------


def test_every_shipped_config_loads_with_the_papers_numbers():
    names = experiment.available_configs()
    assert {"smoke", "table1", "table2", "table3_noise", "fig5_ushapes", "fig6_obstacles", "fig7_workspace"} <= set(names)
    table1 = experiment.load_experiment("table1")
    assert len(table1.tasks) == 6 and len(table1.methods) == 7 and len(table1.paper) == 42
    assert table1.paper[("20 objs, 2 classes", "Ours")] == experiment.PaperResult(1.0, 36.1, 1.3)
    assert table1.paper[("30 objs, 4 classes", "ILS-6")].steps_mean == 726.5
    table2 = experiment.load_experiment("table2")
    assert table2.paper[("40 objs, 4 classes", "Ours")] == experiment.PaperResult(0.71, 234.2, 11.0)
    assert table2.methods[0].planner.planner.min_iterations == 500
    noise = experiment.load_experiment("table3_noise")
    assert {t.friction_noise for t in noise.tasks} == {0.0, 0.5, 0.75}
    walls = experiment.load_experiment("study_walls")  # Table I's "Ours" beside the wall variant, paired by seed
    assert walls.methods[0].planner == table1.methods[-1].planner
    assert walls.methods[1].planner.reward_fn == episode.WallReward(400.0)
    table1_scenes = {t.name: t.scene for t in table1.tasks}
    assert all(t.scene == table1_scenes[t.name] for t in walls.tasks)


def test_unknown_and_malformed_configs_are_refused_by_name(tmp_path):
    with pytest.raises(ValueError, match="unknown config 'tabel1'.*table1"):
        experiment.load_experiment("tabel1")
    bad = tmp_path / "bad.py"
    bad.write_text(textwrap.dedent("""
        from pushsort_jax import episode
        from pushsort_jax.experiment import Experiment, Method, Task
        from pushsort_jax.scene import SceneDistribution
        EXPERIMENT = Experiment(name="bad", description="", trials=0,
            tasks=(Task("t", SceneDistribution(num_objects=6, num_classes=2)),),
            methods=(Method("m", episode.PlannerConfig()),))
    """))
    with pytest.raises(ValueError, match="trials must be a positive int, got 0"):
        experiment.load_experiment(str(bad))
    (tmp_path / "none.py").write_text("X = 1\n")
    with pytest.raises(ValueError, match="defines no EXPERIMENT"):
        experiment.load_experiment(str(tmp_path / "none.py"))
    with pytest.raises(ValueError, match="friction_noise"):
        experiment.Task("t", SceneDistribution_(), friction_noise=-1.0)


def SceneDistribution_():
    from pushsort_jax.scene import SceneDistribution

    return SceneDistribution(num_objects=6, num_classes=2)


def test_the_config_hash_ignores_trials_and_batch_size_but_not_the_setting():
    import dataclasses

    base = SMOKE.digest("mujoco")
    assert dataclasses.replace(SMOKE, trials=50, batch_size=7).digest("mujoco") == base
    assert SMOKE.digest("mjx") != base and SMOKE.digest("mujoco+box2d") != base
    other = dataclasses.replace(SMOKE, methods=SMOKE.methods[:1])
    assert other.digest("mujoco") != base


def test_cli_errors_name_the_flag_before_any_work(capsys):
    for argv, message in ((["eval", "nope"], "unknown config 'nope'"), (["eval", "smoke", "--trials", "0"], "--trials"),
                          (["eval", "smoke", "--tasks", "99 objs"], "unknown task '99 objs'"),
                          (["eval", "smoke", "--segment-actions", "0"], "--segment-actions: must be a positive int, got 0"),
                          (["eval", "smoke", "--time-budget", "-5"], "--time-budget: must be non-negative seconds, got -5.0"),
                          (["eval", "smoke", "--engine", "mujoco+bullet"], "the engine that executes, 'bullet'"),
                          (["eval", "smoke", "--adopt", "/nonexistent/x"],
                           "--adopt: /nonexistent/x holds no experiment.json")):
        with pytest.raises(SystemExit) as err:
            cli.main(argv + ["--out", "/nonexistent/never"])
        assert err.value.code == 2
        assert message in capsys.readouterr().err


def test_a_directory_of_another_config_is_refused_before_any_work(tmp_path):
    (tmp_path / "experiment.json").write_text(json.dumps(dict(name="table1", config_hash="0123", engine="mujoco")))
    with pytest.raises(ValueError, match="holds results of config 'table1'"):
        evaluate.run(SMOKE, str(tmp_path), engine="mujoco")
    assert not (tmp_path / "results.jsonl").exists()


def test_lines_of_another_config_are_never_mixed_in(tmp_path):
    digest = SMOKE.digest("mujoco")
    evaluate.prepare_out_dir(str(tmp_path), SMOKE, digest, "mujoco")
    (tmp_path / "results.p1.jsonl").write_text(json.dumps(dict(task="a", method="b", seed=0, config_hash="ffff")) + "\n")
    with pytest.raises(ValueError, match="results.p1.jsonl: holds results of config hash ffff"):
        evaluate.run(SMOKE, str(tmp_path), engine="mujoco")


# -- a real run, killed and resumed ------------------------------------------------------------


@pytest.fixture(scope="module")
def resumed(tmp_path_factory):
    """Kill `pushsort eval smoke` after its first batch, tear its last line, resume in-process."""
    out = str(tmp_path_factory.mktemp("smoke"))
    results = os.path.join(out, "results.jsonl")
    proc = subprocess.Popen([sys.executable, "-m", "pushsort_jax.cli", "eval", "smoke", "--out", out],
                            cwd=REPO, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    # No wall-clock limit (a slow machine is not a failure): wait for the first batch's lines or the run's end.
    while proc.poll() is None:
        if os.path.exists(results) and len(lines(results)) >= SMOKE.batch_size:
            break
        time.sleep(0.2)
    assert proc.poll() is None, "the run ended before it could be killed: " + proc.stderr.read().decode()[-2000:]
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # The killed run held the folder (it named itself in the lock file); the kernel dropped its
    # flock with the process, so the resume below is not refused.
    assert evaluate.lock.read_holder(os.path.join(out, evaluate.LOCK_NAME))["pid"] == proc.pid
    before = lines(results)
    assert 0 < len(before) < 12
    with open(results, "a") as f:
        f.write('{"task": "6 objs, 2 classes", "method": "Ours", "se')  # a write cut off mid-line
    assert cli.main(["eval", "smoke", "--out", out]) == 0
    return out, before


def test_a_killed_run_resumes_without_losing_or_repeating_a_trial(resumed):
    out, before = resumed
    after = lines(os.path.join(out, "results.jsonl"))
    assert after[: len(before)] == before  # nothing rewritten
    keys = [key(r) for r in after]
    assert len(keys) == len(set(keys)) == 12  # 2 tasks x 2 methods x 3 trials, each once
    assert {k for k in keys} == {(t.name, m.name, s) for t, m in SMOKE.cells() for s in range(3)}
    for row in after:
        assert {"task", "method", "seed", "success", "failure_reason", "steps", "planning_seconds_per_action",
                "config_hash", "versions"} <= set(row)
        assert row["config_hash"] == SMOKE.digest("mujoco")
    # A second resume has nothing to do, and says what it checked.
    said = []
    assert evaluate.run(SMOKE, out, progress=False, log=said.append) == []
    assert said == [f"smoke: 2 tasks x 2 methods, 3 trials per cell from seed 0; engine mujoco; 1 device(s) (cpu) "
                    f"in 1 process(es); results in {out}/"]


def test_the_summary_has_the_papers_columns_and_counts(resumed):
    out, before = resumed
    with open(os.path.join(out, "summary.csv")) as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == evaluate.SUMMARY_COLUMNS
    assert len(rows) == 4 and all(r["trials"] == "3" for r in rows)
    results = lines(os.path.join(out, "results.jsonl"))
    assert any(x["success"] for x in results), "no trial sorted: the steps columns below would go unchecked"
    for r in rows:
        cell = [x for x in results if x["task"] == r["task"] and x["method"] == r["method"]]
        assert float(r["success_rate"]) == pytest.approx(np.mean([x["success"] for x in cell]))
        ok = [x["steps"] for x in cell if x["success"]]
        assert (r["steps_mean"] == "") == (not ok)
        if ok:
            assert float(r["steps_mean"]) == pytest.approx(np.mean(ok))
        assert r["paper_success_rate"] == ""  # the smoke config has no paper numbers
    md = open(os.path.join(out, "summary.md")).read()
    assert "only 3 trials" in md
    # Wall time per cell (cells.jsonl, cumulative after every segment): the resumed run recorded
    # every trial it finished; the killed one at most those it wrote before the kill.
    walls = [r for r in rows if r["wall_seconds"]]
    assert len(walls) >= 3 and all(float(r["wall_seconds"]) > 0 for r in walls)
    assert 12 - len(before) <= sum(int(r["wall_trials"]) for r in walls) <= 12
    assert "trials per hour" in md
    assert os.path.getsize(os.path.join(out, "summary.png")) > 1000


def test_the_summary_says_how_many_duplicate_lines_it_ignored(tmp_path, resumed):
    """Two runs on one folder before runs locked it: every trial line twice. The
    first line of each trial counts, and summary.md says how many it left out."""
    out, _ = resumed
    rows = lines(os.path.join(out, "results.jsonl"))
    (tmp_path / "experiment.json").write_text(open(os.path.join(out, "experiment.json")).read())
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows + rows[:5]))
    evaluate.write_summary(SMOKE, str(tmp_path))
    assert "5 duplicate result lines found and ignored" in (tmp_path / "summary.md").read_text()
    assert [r["trials"] for r in evaluate.summarize(SMOKE, str(tmp_path))] == [3] * 4
    assert len(evaluate.load_results(str(tmp_path))) == 12
    assert "duplicate" not in open(os.path.join(out, "summary.md")).read()


def test_summary_puts_the_papers_number_beside_ours(tmp_path, resumed):
    import dataclasses

    out, _ = resumed
    paper = {("8 objs, 2 classes", "Ours"): experiment.PaperResult(0.5, 12.0, 1.5)}
    table = evaluate.summarize(dataclasses.replace(SMOKE, paper=paper), out)
    cell = next(r for r in table if r["task"] == "8 objs, 2 classes" and r["method"] == "Ours")
    assert (cell["paper_success_rate"], cell["paper_steps_mean"]) == (0.5, 12.0)


def test_lanes_refill_and_a_time_budgeted_run_continues_its_trials_exactly(tmp_path, resumed):
    """2 lanes for 3 trials (the third takes a finished trial's lane), segments of 3 actions,
    stopped by the time budget after the first segment and continued from its inflight file: the
    trials equal the uninterrupted 3-lane run's."""
    out, _ = resumed
    kw = dict(tasks=["8 objs, 2 classes"], methods=["Ours"], batch_size=2, segment_actions=3, progress=False)
    first = evaluate.run(SMOKE, str(tmp_path), time_budget=0, **kw)
    saved = evaluate.inflight_path(str(tmp_path), "8 objs, 2 classes", "Ours")
    assert os.path.exists(saved) and len(first) < 2
    # A run of another cell leaves this cell's trials in flight alone (the smoke config's batch
    # size and the default segments: the program the resumed run compiled for that cell).
    evaluate.run(SMOKE, str(tmp_path), tasks=kw["tasks"], methods=["Greedy-one-step"], progress=False)
    assert os.path.exists(saved)
    rest = evaluate.run(SMOKE, str(tmp_path), **kw)
    assert not os.path.exists(saved)
    rest = [r for r in rest if r["method"] == "Ours"]
    rows = [r for r in lines(tmp_path / "results.jsonl") if r["method"] == "Ours"]
    assert rows == first + rest and sorted(r["seed"] for r in rows) == [0, 1, 2]
    assert {r["batch_size"] for r in rows} == {2} and all(r["trial_seconds"] > 0 for r in rows)
    _compare(rows, lines(os.path.join(out, "results.jsonl")))


def test_the_time_budget_stops_before_a_segment_that_would_end_past_it():
    """The deadline is predictive: with 100 s left, a segment like the last one of 50 s runs, one
    of 200 s does not start; a signal stops whatever the clock; between cells only a signal counts."""
    from pushsort_jax.evaluate import lanes

    def reason(left, requested=False, **kw):
        run = types.SimpleNamespace(deadline=time.perf_counter() + left, stop=types.SimpleNamespace(requested=requested))
        return lanes._CellRun.stop_reason(run, **kw)

    assert reason(100.0, next_seconds=50.0) is None
    assert reason(100.0, next_seconds=200.0) == "deadline"
    assert reason(-1.0) == "deadline"  # already past it
    assert reason(100.0, requested=True, next_seconds=0.0) == "signal"
    assert reason(-1.0, deadline=False, next_seconds=200.0) is None


def test_a_signal_stops_the_run_after_its_segment_and_the_same_call_continues_exactly(
        tmp_path, resumed, monkeypatch, capsys):
    """SIGTERM (a scheduler's stop; Ctrl-C's SIGINT alike) during the first segment: the run
    finishes that segment, saves it and returns; the continued trials equal the uninterrupted
    run's, and the caller's SIGTERM handling is back."""
    from pushsort_jax.evaluate import lanes

    out, _ = resumed
    kw = dict(tasks=["8 objs, 2 classes"], methods=["Ours"], batch_size=2, segment_actions=3, progress=False)
    save, sent = lanes._save_inflight, []

    def save_then_signal(*args, **kwargs):  # the signal arrives while the first segment is being saved
        save(*args, **kwargs)
        if not sent:
            sent.append(True)
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(lanes, "_save_inflight", save_then_signal)
    before = signal.signal(signal.SIGTERM, signal.SIG_DFL)  # whatever started pytest (an ignored SIGTERM stays so)
    try:
        first = evaluate.run(SMOKE, str(tmp_path), **kw)
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    finally:
        signal.signal(signal.SIGTERM, before)
    err = capsys.readouterr().err
    assert "SIGTERM: stopping after the segment in flight" in err and "stopped by a signal" in err
    saved = evaluate.inflight_path(str(tmp_path), "8 objs, 2 classes", "Ours")
    assert sent and os.path.exists(saved) and len(first) < 2
    assert evaluate.pending_trials(SMOKE, lines(tmp_path / "results.jsonl"), range(3))[("8 objs, 2 classes", "Ours")]
    monkeypatch.setattr(lanes, "_save_inflight", save)
    rest = evaluate.run(SMOKE, str(tmp_path), **kw)
    assert not os.path.exists(saved)
    rows = lines(tmp_path / "results.jsonl")
    assert rows == first + rest and sorted(r["seed"] for r in rows) == [0, 1, 2]
    _compare(rows, [r for r in lines(os.path.join(out, "results.jsonl")) if r["method"] == "Ours"])


def test_a_second_signal_stops_at_once():
    """The first SIGINT asks for a stop after the segment; the second is Ctrl-C as before. A
    SIGINT the caller ignores (a background job's) is left alone."""
    from pushsort_jax.evaluate import lanes

    before = signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal, whatever started pytest
    try:
        stop = lanes._StopRequest()
        with pytest.raises(KeyboardInterrupt), stop.installed():
            os.kill(os.getpid(), signal.SIGINT)
            assert stop.requested
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1)  # not reached: the handler raises as soon as the signal is delivered
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        with lanes._StopRequest().installed():
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)


def test_a_damaged_or_foreign_inflight_file_restarts_its_trials(tmp_path, resumed, capsys):
    out, _ = resumed
    kw = dict(tasks=["8 objs, 2 classes"], methods=["Ours"], batch_size=2, segment_actions=3, progress=False)
    with open(evaluate.inflight_path(str(tmp_path), "8 objs, 2 classes", "Ours"), "wb") as f:
        f.write(b"not an npz")
    evaluate.run(SMOKE, str(tmp_path), **kw)
    assert "ignoring" in capsys.readouterr().err
    _compare(lines(tmp_path / "results.jsonl"), lines(os.path.join(out, "results.jsonl")))


def test_the_trap_test_applied_afterwards_equals_a_run_with_it_on(tmp_path, resumed):
    import dataclasses

    out, _ = resumed
    ours = next(m for m in SMOKE.methods if m.name == "Ours")
    off = experiment.Method("Ours, trap off", dataclasses.replace(ours.planner, use_trap_test=False))
    exp = dataclasses.replace(SMOKE, name="smoke_trap_off", tasks=SMOKE.tasks[1:], methods=(off,))
    evaluate.run(exp, str(tmp_path), progress=False)
    task = SMOKE.tasks[1].name
    on = {r["seed"]: r for r in lines(os.path.join(out, "results.jsonl")) if (r["task"], r["method"]) == (task, "Ours")}
    assert sum(r["failure_reason"] == "no_improvement" for r in on.values()) >= 1  # the test fires in this sample
    rows = lines(tmp_path / "results.jsonl")
    assert len(rows) == 3 and all(len(r["rewards"]) == r["steps"] + 1 for r in rows)
    for r in rows:
        cut, want = evaluate.with_trap_test(r, ours.planner.trap_threshold), on[r["seed"]]
        assert (cut["success"], cut["steps"], cut["failure_reason"]) == (want["success"], want["steps"],
                                                                        want["failure_reason"])
        assert cut["final_reward"] == pytest.approx(want["final_reward"], rel=1e-5)
        np.testing.assert_allclose(cut["improvements"], want["improvements"], rtol=1e-5, atol=1e-7)
    study = evaluate.trap_study(exp, str(tmp_path), thresholds=(ours.planner.trap_threshold,))
    as_run, at_nu = study
    assert as_run["nu"] is None and at_nu["success_rate"] == pytest.approx(np.mean([r["success"] for r in on.values()]))
    assert at_nu["failures"].get("no_improvement", 0) == sum(r["failure_reason"] == "no_improvement" for r in on.values())
    evaluate.write_summary(exp, str(tmp_path))
    assert "applied afterwards" in (tmp_path / "summary.md").read_text()


# -- one run per folder ---------------------------------------------------------------------

HOLD_LOCK = """
import sys, time
from pushsort_jax import evaluate
lock = evaluate.OutDirLock(sys.argv[1])
lock.acquire()
print("held", flush=True)
time.sleep(600)
"""


def test_a_second_run_on_a_locked_folder_stops_at_once_and_writes_nothing(tmp_path, monkeypatch, capsys):
    """Another process holds the folder (the library's own lock, as a running eval does): the CLI
    names it in one line, exit status 4, before anything compiles or is written. Once the holder
    is SIGKILLed the folder is free at once: no stale lock."""
    from pushsort_jax import errors
    from pushsort_jax.evaluate import lanes

    def reached(*args, **kwargs):
        raise AssertionError("a run on a locked folder reached a compile")

    monkeypatch.setattr(lanes, "_compiled", reached)
    out = str(tmp_path / "D")
    holder = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, out], cwd=REPO, env=ENV, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "held\n", holder.stderr.read()
        record = open(os.path.join(out, evaluate.LOCK_NAME)).read()
        assert cli.main(["eval", "smoke", "--trials", "1", "--out", out]) == 4
        said, err = capsys.readouterr()
        assert said == "" and err == (f"pushsort eval: error: --out: {out} is in use by another run (pid {holder.pid} "
                                      f"on host {socket.gethostname()}, started {json.loads(record)['started']}: -c "
                                      f"{out}); the same command continues once that run ends\n")
        with pytest.raises(errors.OutDirLocked) as refused:
            evaluate.run(SMOKE, out, trials=1, progress=False)
        assert refused.value.holder["pid"] == holder.pid and refused.value.out_dir == out
        assert os.listdir(out) == [evaluate.LOCK_NAME]  # no results, no experiment.json
        assert open(os.path.join(out, evaluate.LOCK_NAME)).read() == record  # the refused runs left it alone
    finally:
        holder.kill()
        holder.wait()
    with evaluate.OutDirLock(out) as lock:  # the kernel dropped the killed holder's lock
        assert lock.acquired
        assert evaluate.lock.read_holder(lock.path)["pid"] == os.getpid()
        # Two locks of one folder are rivals in one process too (flock locks belong to open files).
        with pytest.raises(errors.OutDirLocked, match=f"pid {os.getpid()} on host .*, this process"):
            evaluate.run(SMOKE, out, trials=1, progress=False)
    assert os.listdir(out) == [evaluate.LOCK_NAME]


# -- sharding over devices and processes -------------------------------------------------------

SHARD_RUN = """
import sys
from pushsort_jax import evaluate, experiment
exp = experiment.load_experiment("smoke")
evaluate.run(exp, sys.argv[1], tasks=["6 objs, 2 classes"], methods=["Ours"], batch_size=3,
             progress=False)
"""


def _compare(rows, reference):
    ref = {key(r): r for r in reference}
    assert rows and len({key(r) for r in rows}) == len(rows)
    for r in rows:
        want = ref[key(r)]
        assert (r["success"], r["steps"], r["failure_reason"]) == (want["success"], want["steps"], want["failure_reason"])
        assert r["final_reward"] == pytest.approx(want["final_reward"], rel=1e-5)


def test_trials_sharded_over_two_devices_match_one_device(tmp_path, resumed):
    out, _ = resumed
    env = dict(ENV, XLA_FLAGS=(ENV.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip())
    subprocess.run([sys.executable, "-c", SHARD_RUN, str(tmp_path)], cwd=REPO, env=env, check=True)
    rows = lines(tmp_path / "results.jsonl")
    assert len(rows) == 3 and {r["num_devices"] for r in rows} == {2}
    assert {r["batch_size"] for r in rows} == {4}  # 3 rounded up to a multiple of the device count
    _compare(rows, lines(os.path.join(out, "results.jsonl")))


def test_two_processes_with_jax_distributed_write_their_own_lines_and_merge(tmp_path, resumed):
    out, _ = resumed
    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]

    # The README's multi-host command, with both "hosts" on this machine.
    procs = [subprocess.Popen([sys.executable, "-m", "pushsort_jax.cli", "eval", "smoke", "--tasks", "6 objs, 2 classes",
                               "--methods", "Ours", "--batch-size", "3", "--out", str(tmp_path),
                               "--coordinator", f"localhost:{port}", "--num-processes", "2", "--process-id", str(i)],
                              cwd=REPO, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE) for i in range(2)]
    for proc in procs:
        assert proc.wait() == 0, proc.stderr.read().decode()[-3000:]
    own = [lines(tmp_path / f"results.p{i}.jsonl") for i in range(2)]
    assert all(own) and {r["process"] for r in own[1]} == {1}
    # One run, one lock: process 0 held the folder for both (process 1 is no rival).
    holder = evaluate.lock.read_holder(str(tmp_path / evaluate.LOCK_NAME))
    assert (holder["pid"], holder["processes"]) == (procs[0].pid, 2)
    assert not [name for name in os.listdir(tmp_path) if name.endswith(".lock") and name != evaluate.LOCK_NAME]
    merged = evaluate.load_results(str(tmp_path))
    assert len(merged) == 3 == len(own[0]) + len(own[1])
    _compare(merged, lines(os.path.join(out, "results.jsonl")))
    table = evaluate.summarize(SMOKE, str(tmp_path))
    assert [r["trials"] for r in table if r["task"] == "6 objs, 2 classes"] == [3, 0]


def test_adopted_trials_are_the_trials_that_the_same_cell_runs(tmp_path, resumed):
    """`evaluate.adopt`: a sweep that renames the smoke config's "Ours" and adds another method
    takes the smoke folder's trials of the renamed cell (seeds 1-2, as asked), marked, and none of
    the new method's; running that cell's seed 0 here gives the smoke folder's seed 0 exactly; a
    second adoption writes nothing; a source whose recorded config no longer gives its hash is
    refused by name."""
    import dataclasses

    from pushsort_jax.experiment import Method

    out, _ = resumed
    ours = next(m for m in SMOKE.methods if m.name == "Ours")
    deeper = dataclasses.replace(ours.planner, planner=dataclasses.replace(ours.planner.planner, rollout_depth=3))
    sweep = dataclasses.replace(SMOKE, name="smoke_sweep", methods=(Method("ours, renamed", ours.planner),
                                                                    Method("ours, deeper", deeper)))
    here = str(tmp_path / "sweep")
    adopted = evaluate.adopt(sweep, here, [out], trials=2, seed_offset=1, engine="mujoco")
    source = {key(r): r for r in lines(os.path.join(out, "results.jsonl"))}
    assert sorted((r["task"], r["seed"]) for r in adopted) == sorted((t.name, s) for t in SMOKE.tasks for s in (1, 2))
    for r in adopted:
        want = source[(r["task"], "Ours", r["seed"])]
        assert r["adopted_from"] == dict(out=out, config="smoke", config_hash=SMOKE.digest("mujoco"),
                                         task=r["task"], method="Ours")
        assert {k: v for k, v in r.items() if k != "adopted_from"} == dict(
            want, method="ours, renamed", config_hash=sweep.digest("mujoco"))
    assert lines(os.path.join(here, "results.jsonl")) == adopted
    assert evaluate.adopt(sweep, here, [out], trials=3, engine="mujoco") != []  # seed 0 of both tasks
    assert evaluate.adopt(sweep, here, [out], trials=3, engine="mujoco") == []  # nothing left to adopt
    # The same cell run here (seed 0 of a fresh folder; the smoke program, compiled once) is the adopted trial.
    fresh = str(tmp_path / "fresh")
    ran = evaluate.run(sweep, fresh, trials=1, tasks=["8 objs, 2 classes"], methods=["ours, renamed"],
                       engine="mujoco", progress=False)
    _compare([dict(r, method="Ours") for r in ran], source.values())
    evaluate.write_summary(sweep, here)
    md = (tmp_path / "sweep" / "summary.md").read_text()
    assert f"- 8 objs, 2 classes | ours, renamed: 3 trials of {out} (smoke: Ours)" in md
    # A recorded config that no longer gives its hash (edited, or written by other code) is refused.
    tampered = tmp_path / "tampered"
    tampered.mkdir()
    meta = json.loads(open(os.path.join(out, "experiment.json")).read())
    meta["config"]["methods"][0]["planner"]["max_steps"] = 11
    (tampered / "experiment.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=f"adopt: {tampered}'s recorded config 'smoke' no longer gives its hash"):
        evaluate.adopt(sweep, str(tmp_path / "other"), [str(tampered)], engine="mujoco")
    assert not (tmp_path / "other").exists()


def test_a_summary_of_many_methods_has_a_row_per_cell_with_its_seconds(tmp_path, resumed):
    """More than `summary.WIDE_METHODS` methods (a sweep): summary.md has one row per cell (success,
    steps, s per action, trials) instead of a column per method; summary.csv has the seconds too."""
    import dataclasses

    from pushsort_jax.evaluate import summary as summary_lib
    from pushsort_jax.experiment import Method

    out, _ = resumed
    ours = next(m for m in SMOKE.methods if m.name == "Ours")
    many = tuple(Method("Ours" if i == 0 else f"Ours {i}", dataclasses.replace(ours.planner, max_steps=10 + i))
                 for i in range(summary_lib.WIDE_METHODS + 1))
    sweep = dataclasses.replace(SMOKE, name="smoke_many", methods=many)
    rows = [dict(r, config_hash=sweep.digest("mujoco")) for r in lines(os.path.join(out, "results.jsonl"))
            if r["method"] == "Ours"]
    evaluate.prepare_out_dir(str(tmp_path), sweep, sweep.digest("mujoco"), "mujoco")
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    evaluate.write_summary(sweep, str(tmp_path))
    md = (tmp_path / "summary.md").read_text()
    assert "| task | method | success | steps | s per action of a batch | trials |" in md
    cell = [r for r in rows if r["task"] == "8 objs, 2 classes"]
    seconds = np.mean([r["planning_seconds_per_action"] for r in cell])
    # [a]: one tree where the paper's MCTS ran 8 threads (`summary.paper_marks`)
    assert f"| 8 objs, 2 classes | Ours | **{100 * np.mean([r['success'] for r in cell]):.0f}%** [a] |" in md
    assert f"| {seconds:.2f} | 3 |" in md
    assert f"| 8 objs, 2 classes | Ours {summary_lib.WIDE_METHODS} | not run | | | 0 |" in md
    with open(tmp_path / "summary.csv") as f:
        table = {(r["task"], r["method"]): r for r in csv.DictReader(f)}
    assert float(table[("8 objs, 2 classes", "Ours")]["planning_seconds_per_action"]) == pytest.approx(seconds)


def test_run_batch_reproduces_the_evaluation_and_reuses_its_program(resumed):
    out, _ = resumed
    task = SMOKE.tasks[0]
    method = next(m for m in SMOKE.methods if m.name == "Ours")
    from pushsort_jax.scene import sample_scene

    specs = [sample_scene(task.scene, seed=s) for s in range(3)]
    first = evaluate.run_batch(specs, method.planner, engine="mujoco")
    hits = evaluate._program.cache_info().hits
    again = evaluate.run_batch(specs, method.planner, engine="mujoco")
    assert evaluate._program.cache_info().hits == hits + 1  # same compiled program
    np.testing.assert_array_equal(first.step, again.step)
    rows = [dict(task=task.name, method="Ours", seed=s, success=bool(first.success[s]), steps=int(first.step[s]),
                 failure_reason=episode.FailureReason(int(first.failure[s])).label,
                 final_reward=float(first.rewards[s, first.step[s]])) for s in range(3)]
    _compare(rows, lines(os.path.join(out, "results.jsonl")))
    stats = evaluate.batch_stats(first)
    assert stats["trials"] == 3 and stats["success_rate"] == pytest.approx(np.mean(first.success))


def test_an_engine_pair_runs_its_own_trials_under_its_own_label(tmp_path, resumed):
    """``engine="mujoco+box2d"`` (plan with C, execute with Box2D): its lines say so, its config
    hash is the pair's, and its trials are not the C engine's, so neither folder passes for the other."""
    out, _ = resumed
    kw = dict(trials=1, tasks=["6 objs, 2 classes"], methods=["Greedy-one-step"], batch_size=1, progress=False)
    (row,) = evaluate.run(SMOKE, str(tmp_path), engine="mujoco+box2d", **kw)
    assert (row["engine"], row["config_hash"]) == ("mujoco+box2d", SMOKE.digest("mujoco+box2d"))
    (c_row,) = [r for r in lines(os.path.join(out, "results.jsonl")) if key(r) == key(row)]
    assert c_row["engine"] == "mujoco"
    # The same seed and deterministic greedy search: only the executing engine differs.
    assert row["rewards"][0] == c_row["rewards"][0] and row["rewards"] != c_row["rewards"]
    with pytest.raises(ValueError, match="config hash|engine"):
        evaluate.run(SMOKE, str(tmp_path), engine="mujoco", **kw)


def test_eval_exits_3_while_a_time_budget_leaves_trials(tmp_path, resumed, capsys):
    """A script can tell a stopped run from a finished one (the smoke program is compiled already)."""
    argv = ["eval", "smoke", "--tasks", "8 objs, 2 classes", "--methods", "Ours", "--time-budget", "0"]
    assert cli.main(argv + ["--out", str(tmp_path)]) == 3
    assert "trials of this command still to run" in capsys.readouterr().err
    out, _ = resumed  # every trial done: the same command has nothing left
    assert cli.main(argv + ["--out", out]) == 0
