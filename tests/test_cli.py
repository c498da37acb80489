"""The `pushsort` command line: clear one-line errors, and a tiny real solve."""

import importlib.metadata
import json
import subprocess
import sys

import pytest

from pushsort_jax import cli


@pytest.mark.parametrize(
    "argv, message",
    [
        (["solve", "--classes", "1"], "--classes: sorting needs at least 2 classes, got 1"),
        (["solve", "--objects", "4", "--classes", "5"], "--classes: 5 classes need at least as many objects, got num_objects=4"),
        (["solve", "--iterations", "0"], "--iterations must be >= 1, got 0"),
        (["solve", "--leaves", "300"], "--leaves (300) exceeds the iteration budget per block (min_iterations=200)"),
        (["solve", "--variant", "best"], "--variant must be one of ['avg', 'max'] or a callable, got 'best'"),
        (["solve", "--engine", "box2d"], "--engine must be one of"),
        (["solve", "--depth", "-1"], "--depth must be >= 0, got -1"),
        (["show", "--u-share", "2"], "--u-share: must be in [0, 1], got 2.0"),
        (["show", "--objects", "zero"], "--objects must be an integer"),
    ],
)
def test_bad_flags_fail_with_one_line_naming_the_flag(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert message in err[-1]
    assert not any("Traceback" in line for line in err)


def test_show_writes_a_picture(tmp_path):
    assert cli.main(["show", "--objects", "6", "--pushes", "0", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "scene.png").stat().st_size > 1000


def test_solve_writes_result_and_gif(tmp_path):
    argv = ["solve", "--objects", "4", "--iterations", "16", "--leaves", "4", "--depth", "2",
            "--max-steps", "3", "--engine", "mujoco", "--out", str(tmp_path)]
    code = cli.main(argv)
    result = json.loads((tmp_path / "result.json").read_text())
    assert code == (0 if result["success"] else 1)
    for key in ("success", "failure_reason", "steps", "planning_seconds_per_action", "final_reward", "config", "versions"):
        assert key in result
    assert result["engine"] == "mujoco" and result["versions"]["mujoco"] == importlib.metadata.version("mujoco")
    assert (tmp_path / "episode.gif").stat().st_size > 1000
