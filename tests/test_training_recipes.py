"""The recipes of the repository's training/: one script per stage over `training.PRESETS`."""

from __future__ import annotations

import importlib.util
import os

import pytest

from pushsort_jax import train_cli, training

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STAGES = ("autoencoder", "collect", "policy")


def recipe(stage):
    spec = importlib.util.spec_from_file_location(f"recipe_{stage}", os.path.join(REPO, "training", f"{stage}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("stage", STAGES)
def test_each_recipe_runs_the_librarys_preset_of_its_stage(stage, capsys):
    module = recipe(stage)
    for name, preset in training.PRESETS.items():
        assert module.config(name) == getattr(preset, stage)
    with pytest.raises(SystemExit) as exit_:
        train_cli.run_recipe(stage, module.config, module.__doc__, argv=["--help"])
    assert exit_.value.code == 0 and "--preset" in capsys.readouterr().out


def test_a_recipe_reports_a_bad_data_set_in_one_line(tmp_path, capsys):
    missing = str(tmp_path / "none")
    code = train_cli.run_recipe("policy", recipe("policy").config, argv=[
        "--preset", "tiny", "--data", missing, "--encoder", missing, "--out", str(tmp_path / "policy")])
    err = capsys.readouterr().err
    assert code == 2 and missing in err and len(err.strip().splitlines()) == 1, err
