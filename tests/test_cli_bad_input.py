"""Bad flags a new user might type: each ends in one line naming the flag, exit 2, no traceback.

Table-driven and in process (`cli.main`), so the whole table costs seconds: none of these
inputs may reach the closed loop or a compile (the fixture makes that a failure).
"""

from __future__ import annotations

import re

import pytest

from pushsort_jax import cli

FORBIDDEN = "/proc/forbidden/x"  # a directory nobody can create

# (argv, what the error line must contain: the flag, or the whole message where it is pinned)
BAD = [
    # pushsort solve
    (["solve", "--objects", "0"], "--objects"),
    (["solve", "--objects", "ten"], "--objects"),
    (["solve", "--classes", "1"], "--classes: sorting needs at least 2 classes, got 1"),
    (["solve", "--classes", "11"], "--classes"),
    (["solve", "--objects", "4", "--classes", "5"], "--classes: 5 classes need at least as many objects, got num_objects=4"),
    (["solve", "--obstacles", "-1"], "--obstacles"),
    (["solve", "--obstacles", "4"], "--obstacles"),
    (["solve", "--u-share", "1.5"], "--u-share"),
    (["solve", "--u-share", "nan"], "--u-share"),
    (["solve", "--seed", "x"], "--seed"),
    (["solve", "--iterations", "0"], "--iterations must be >= 1, got 0"),
    (["solve", "--iterations", "abc"], "--iterations"),
    (["solve", "--iterations", "1000000000000", "--leaves", "1"], "--iterations"),
    (["solve", "--leaves", "0"], "--leaves"),
    (["solve", "--leaves", "300"], "--leaves (300) exceeds the iteration budget per block (min_iterations=200)"),
    (["solve", "--trees", "0"], "--trees: must be a positive int, got 0"),
    (["solve", "--trees", "2", "--variant", "ours"], "--variant"),
    (["solve", "--depth", "-1"], "--depth must be >= 0, got -1"),
    (["solve", "--max-steps", "0"], "--max-steps"),
    (["solve", "--lam", "0"], "--lam"),
    (["solve", "--lam", "-1"], "--lam"),
    (["solve", "--variant", "best"], "--variant must be one of ['avg', 'max'] or a callable, got 'best'"),
    (["solve", "--engine", "bullet"], "--engine must be one of"),
    (["solve", "--seed", "-1"], "--seed: must be a non-negative int, got -1"),
    (["solve", "--planning-physics", "push_steps=0"], "--planning-physics: push_steps: must be at least 1, got 0"),
    (["solve", "--planning-physics", "substeps=14"], "--planning-physics: unknown field 'substeps'"),
    (["solve", "--planning-physics", "push_steps=1.5"], "--planning-physics: push_steps='1.5' is not a valid int"),
    (["solve", "--planning-physics", "push_steps"], "--planning-physics: expected FIELD=VALUE"),
    (["solve", "--rollout-physics", "push_steps=0"], "--rollout-physics: push_steps: must be at least 1, got 0"),
    (["solve", "--rollout-physics", "substeps=14"], "--rollout-physics: unknown field 'substeps'"),
    (["show", "--seed", "-2"], "--seed: must be a non-negative int, got -2"),
    (["solve", "--iterations", "8", "--policy", "no/such/checkpoint"], "--policy"),
    (["solve", "--iterations", "8", "--out", FORBIDDEN], "--out"),
    # pushsort eval
    (["eval", "smoke", "--trials", "0"], "--trials"),
    (["eval", "smoke", "--trials", "many"], "--trials"),
    (["eval", "smoke", "--seed-offset", "-1"], "--seed-offset"),
    (["eval", "smoke", "--batch-size", "0"], "--batch-size"),
    (["eval", "smoke", "--batch-size", "1000000000000"], "--batch-size"),
    (["eval", "smoke", "--segment-actions", "0"], "--segment-actions"),
    (["eval", "smoke", "--time-budget", "-1"], "--time-budget"),
    (["eval", "smoke", "--out", FORBIDDEN], "--out"),
    (["eval", "smoke", "--tasks", "99 objs"], "--tasks: unknown task '99 objs'"),
    (["eval", "smoke", "--methods", "Ours", "Best"], "--methods: unknown method"),
    (["eval", "smoke", "--engine", "bullet"], "--engine: expected one of"),
    (["eval", "smoke", "--coordinator", "localhost:1234"], "--coordinator"),
    (["eval", "smoke", "--coordinator", "localhost:1", "--num-processes", "2", "--process-id", "5"], "--process-id"),
    # pushsort show
    (["show", "--pushes", "-1"], "--pushes"),
    (["show", "--objects", "0"], "--objects"),
    (["show", "--objects", "zero"], "--objects must be an integer"),
    (["show", "--classes", "1"], "--classes"),
    (["show", "--u-share", "-0.5"], "--u-share"),
    (["show", "--u-share", "2"], "--u-share: must be in [0, 1], got 2.0"),
    (["show", "--out", FORBIDDEN], "--out"),
    # pushsort train (flag parsing only)
    (["train", "autoencoder"], "--out"),
    (["train", "autoencoder", "--out", "ae", "--epochs", "0"], "--epochs"),
    (["train", "collect", "--out", "data", "--objects", "1"], "--objects"),
    (["train", "policy", "--out", "p", "--data", "d", "--encoder", "e", "--lr", "0"], "--lr"),
]


@pytest.fixture
def no_compile(monkeypatch, tmp_path):
    """Run in an empty directory; reaching the closed loop or an eval program fails the test."""
    from pushsort_jax import episode
    from pushsort_jax.evaluate import lanes

    def reached(*args, **kwargs):
        raise AssertionError("a bad input reached the closed loop (a compile)")

    monkeypatch.setattr(episode, "solve", reached)
    monkeypatch.setattr(lanes, "_compiled", reached)
    monkeypatch.chdir(tmp_path)


@pytest.mark.parametrize("argv, expected", BAD, ids=[" ".join(argv) for argv, _ in BAD])
def test_bad_input_is_one_line_naming_the_flag(argv, expected, no_compile, capsys):
    try:
        code = cli.main(argv)
    except SystemExit as stop:
        code = stop.code
    out, err = capsys.readouterr()
    assert code == 2, (code, out, err)
    assert "Traceback" not in out + err
    assert out == "", out  # refused before anything is announced (no eval header for a run that never starts)
    error_lines = [line for line in err.splitlines() if ": error: " in line]
    assert len(error_lines) == 1, err
    assert expected.startswith("--") and expected in error_lines[0], err


def test_the_table_is_long_enough():
    assert len(BAD) >= 30 and len({tuple(argv) for argv, _ in BAD}) == len(BAD)
    assert {argv[0] for argv, _ in BAD} == {"solve", "eval", "show", "train"}


def test_a_value_error_from_inside_the_run_is_not_a_usage_error(monkeypatch, tmp_path):
    # Only what solve_and_save checks before it runs is the user's input; a ValueError from
    # inside the closed loop is a defect and must keep its traceback, not become exit status 2.
    from pushsort_jax import episode

    def inside(*args, **kwargs):
        raise ValueError("max_steps: raised from inside the loop")

    monkeypatch.setattr(episode, "solve", inside)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match="from inside the loop"):
        cli.main(["solve", "--objects", "4", "--out", "run"])


def test_a_value_error_from_inside_an_eval_is_not_a_usage_error(monkeypatch, tmp_path):
    # evaluate.run raises errors.InputError for what it checks first; a ValueError once the
    # cells run is a defect and keeps its traceback.
    from pushsort_jax.evaluate import lanes

    def inside(*args, **kwargs):
        raise ValueError("trials: raised from inside the cell loop")

    monkeypatch.setattr(lanes._CellRun, "cell", inside)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match="from inside the cell loop"):
        cli.main(["eval", "smoke", "--trials", "1", "--out", "run"])


def test_a_task_whose_scenes_cannot_be_drawn_is_one_line(monkeypatch, tmp_path, capsys):
    # The scenes are drawn per task, after the run has begun; a distribution that cannot draw
    # one is still the config's fault, so it ends in one line naming the task and seed.
    from pushsort_jax import scene
    from pushsort_jax.evaluate import lanes

    def cannot(dist, seed):
        raise ValueError("packing: the cubes do not fit")

    def reached(*args, **kwargs):
        raise AssertionError("a task without scenes reached a compile")

    monkeypatch.setattr(scene, "sample_scene", cannot)  # what `scene.sample_scenes` draws each scene with
    monkeypatch.setattr(lanes, "_compiled", reached)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as stop:
        cli.main(["eval", "smoke", "--trials", "1", "--out", "run"])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "Traceback" not in err
    assert "task '6 objs, 2 classes', seed 0: packing: the cubes do not fit" in err


# A config file given by path that does not import: one line with the file, the line and
# Python's message, exit 2; --debug raises it, with the original exception as its cause.
BROKEN_CONFIGS = [
    ("syntax.py", "from pushsort_jax.experiment import Experiment\nEXPERIMENT = Experiment(\n    name='x',\n",
     "config syntax.py:2: SyntaxError: '(' was never closed", SyntaxError),
    ("raises.py", "import math\n\nSCALE = 1 / (math.pi - math.pi)\n",
     "config raises.py:3: ZeroDivisionError: float division by zero", ZeroDivisionError),
    ("imports.py", "\nimport pushsort_jax.no_such_module\n",
     "config imports.py:2: ModuleNotFoundError: No module named 'pushsort_jax.no_such_module'", ModuleNotFoundError),
]


@pytest.mark.parametrize("name, text, expected, cause", BROKEN_CONFIGS, ids=[c[0] for c in BROKEN_CONFIGS])
def test_a_config_file_that_does_not_import_is_one_line(name, text, expected, cause, no_compile, tmp_path, capsys):
    (tmp_path / name).write_text(text)
    with pytest.raises(SystemExit) as stop:
        cli.main(["eval", name, "--trials", "1"])
    out, err = capsys.readouterr()
    assert stop.value.code == 2 and out == "" and "Traceback" not in err
    assert [line for line in err.splitlines() if ": error: " in line] == [f"pushsort eval: error: {expected}"]
    assert not (tmp_path / "runs").exists()
    with pytest.raises(ValueError, match=f"^{re.escape(expected)}$") as debug:
        cli.main(["eval", name, "--trials", "1", "--debug"])
    assert isinstance(debug.value.__cause__, cause)
