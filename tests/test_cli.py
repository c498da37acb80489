"""The `pushsort` command line: a picture and a tiny real solve (bad flags: test_cli_bad_input.py)."""

import importlib.metadata
import json
import subprocess
import sys

from pushsort_jax import cli


def test_show_writes_a_picture(tmp_path):
    assert cli.main(["show", "--objects", "6", "--pushes", "0", "--out", str(tmp_path)]) == 0
    import numpy as np
    from PIL import Image

    from pushsort_jax import show

    pixels = np.asarray(Image.open(tmp_path / "scene.png").convert("RGB")).reshape(-1, 3).astype(int)
    for color in show.CLASS_COLORS[:2]:  # both classes' cubes are drawn, filled in their colours
        rgb = np.array([int(color[k:k + 2], 16) for k in (1, 3, 5)])
        assert (np.abs(pixels - rgb).max(-1) <= 2).sum() > 100, color


def test_solve_writes_result_and_gif(tmp_path):
    argv = ["solve", "--objects", "4", "--iterations", "16", "--leaves", "4", "--depth", "2",
            "--max-steps", "3", "--engine", "mujoco", "--out", str(tmp_path)]
    code = cli.main(argv)
    result = json.loads((tmp_path / "result.json").read_text())
    assert code == (0 if result["success"] else 1)
    for key in ("success", "failure_reason", "steps", "planning_seconds_per_action", "final_reward", "config", "versions"):
        assert key in result
    assert result["engine"] == "mujoco" and result["versions"]["mujoco"] == importlib.metadata.version("mujoco")
    assert 0 <= result["steps"] <= 3 and (result["failure_reason"] == "none") == result["success"]
    assert result["final_reward"] < 0 and result["final_reward"] == result["final_reward"]  # g(x) < 0, not NaN
    from PIL import Image

    with Image.open(tmp_path / "episode.gif") as gif:  # the initial state and one frame per executed action
        assert gif.n_frames == result["steps"] + 1
    # On the C engine it plans by default in the execution model with its shortcuts (cli.HOST_PLANNING_PHYSICS).
    planning = result["config"]["planning_physics"]
    assert planning["sleep_resting"] is True and planning["skip_contact_free"] is True
    assert planning["push_steps"] == 24 and planning["timestep"] == 0.005  # otherwise the execution model
    # ... and its rollouts in the same model (14-substep rollouts sorted 20 x 4 worse: cli.py).
    assert result["config"].get("rollout_physics") is None


def test_solve_with_root_parallel_trees(tmp_path, capsys):
    argv = ["solve", "--objects", "4", "--iterations", "8", "--leaves", "4", "--depth", "1", "--trees", "2",
            "--max-steps", "2", "--engine", "mujoco", "--planning-physics", "exact", "--out", str(tmp_path)]
    code = cli.main(argv)
    result = json.loads((tmp_path / "result.json").read_text())
    assert code == (0 if result["success"] else 1)
    assert result["config"]["planner"]["num_trees"] == 2
    assert result["config"].get("planning_physics") is None  # --planning-physics exact: the execution model itself
    assert result["config"].get("rollout_physics") is None  # and its rollouts too
    assert result["config"]["planner"]["search"]["max_iterations"] == 8
    assert "2 root-parallel trees of n_max 8" in capsys.readouterr().out
