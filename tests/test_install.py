"""The wheel: built from this checkout, installed into a fresh venv, run from another directory.

The configs ship inside the wheel as ``pushsort_jax.configs`` (pyproject.toml's ``package-dir``),
so an installed ``pushsort eval NAME`` finds them without a source checkout. The fresh venv gets
the wheel alone (``--no-deps --no-index``: no network); its dependencies come from the packages
of the interpreter running the tests, added after the venv's own site-packages, so the venv's
``pushsort_jax`` is the one imported. ``pushsort eval table1 --summary-only`` loads a config that
imports the shared ``_common`` module and writes the run directory and the summary with the
paper's numbers, without compiling a planner (a trial of ``smoke`` takes minutes on 2 cores).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SOURCES = ("pyproject.toml", "README.md", "pushsort_jax", "configs", "studies")
# No PYTHONPATH: a source checkout on it would be the pushsort_jax that pip and the venv see.
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"JAX_PLATFORMS": "cpu"}


def run(args, **kwargs):
    proc = subprocess.run(args, capture_output=True, text=True, env=ENV, **kwargs)
    assert proc.returncode == 0, f"{args} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


def build_wheel(tmp_path) -> str:
    """The wheel of a copy of the checkout (the build leaves its egg-info and build/ there)."""
    src = tmp_path / "src"
    src.mkdir()
    for name in SOURCES:
        if os.path.isdir(os.path.join(REPO, name)):
            # The studies' results folders do not ship (only their .py files do): no need to copy them.
            ignore = shutil.ignore_patterns("__pycache__", "eval_*", "failures_*", "*.json", "*.jsonl", "*.png", "*.npz")
            shutil.copytree(os.path.join(REPO, name), src / name, ignore=ignore)
        else:
            shutil.copy(os.path.join(REPO, name), src / name)
    script = "import sys; from setuptools import build_meta; print(build_meta.build_wheel(sys.argv[1]))"
    name = run([sys.executable, "-c", script, str(tmp_path / "dist")], cwd=src).strip().splitlines()[-1]
    return str(tmp_path / "dist" / name)


def fresh_venv(tmp_path, wheel) -> str:
    venv = tmp_path / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", "--system-site-packages", str(venv)])
    python = str(venv / "bin" / "python")
    run([sys.executable, "-m", "pip", "--python", python, "install", "-q", "--no-deps", "--no-index", wheel])
    # Written after the install, so that pip never sees the test environment's pushsort_jax.
    venv_site = run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).strip()
    ours = [p for p in sys.path if os.path.basename(p) in ("site-packages", "dist-packages")]
    with open(os.path.join(venv_site, "test_environment.pth"), "w") as f:
        f.write("\n".join(ours) + "\n")
    return str(venv)


def test_installed_wheel_finds_its_configs_from_another_directory(tmp_path):
    wheel = build_wheel(tmp_path)
    files = zipfile.ZipFile(wheel).namelist()
    assert {"pushsort_jax/configs/__init__.py", "pushsort_jax/configs/_common.py",
            "pushsort_jax/configs/table1.py", "pushsort_jax/configs/smoke.py"} <= set(files)
    assert not [f for f in files if f.startswith("configs/")], "configs must ship inside pushsort_jax"
    assert {"pushsort_jax/studies/__init__.py", "pushsort_jax/studies/trap_test/study_trap.py",
            "pushsort_jax/studies/_tools/paired.py"} <= set(files)
    assert not [f for f in files if f.startswith("studies/")], "studies must ship inside pushsort_jax"

    venv = fresh_venv(tmp_path, wheel)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = run([os.path.join(venv, "bin", "python"), "-c",
                 "import importlib.util; print(importlib.util.find_spec('pushsort_jax').origin)"], cwd=elsewhere)
    assert where.startswith(venv), where
    # The trained policy ships in the wheel and loads by name from it, at the paper's architecture.
    assert "pushsort_jax/policies/learned.msgpack" in files
    shipped = run([os.path.join(venv, "bin", "python"), "-c",
                   "from pushsort_jax import policy; policy.load_policy('learned', expect=policy.PolicyConfig()); "
                   "print(policy.resolve_policy('learned')[1])"], cwd=elsewhere)
    assert shipped.strip().startswith(venv), shipped
    out = elsewhere / "runs" / "table1"
    printed = run([os.path.join(venv, "bin", "pushsort"), "eval", "table1", "--summary-only", "--out", str(out)],
                  cwd=elsewhere)
    assert json.loads((out / "experiment.json").read_text())["name"] == "table1"
    summary = (out / "summary.md").read_text()
    assert "36.1" in summary and "726.5" in summary, summary  # the paper's steps for Ours and ILS-6
    assert "summary.md" in printed
    # A study's config loads by name from the wheel too, and --list names it apart from the paper's.
    out = elsewhere / "runs" / "study_trap"
    run([os.path.join(venv, "bin", "pushsort"), "eval", "study_trap", "--summary-only", "--out", str(out)], cwd=elsewhere)
    assert json.loads((out / "experiment.json").read_text())["name"] == "study_trap"
    listed = run([os.path.join(venv, "bin", "pushsort"), "eval", "--list"], cwd=elsewhere)
    paper, studies = listed.split("Studies")
    assert "table1" in paper and "study_trap" not in paper and "study_trap" in studies and "table1" not in studies


def test_a_users_config_file_by_path_uses_the_shipped_helpers(tmp_path, monkeypatch):
    from pushsort_jax import experiment

    (tmp_path / "my_variant.py").write_text(
        "from pushsort_jax.configs._common import cube_tasks, methods\n"
        "from pushsort_jax.experiment import Experiment\n"
        "EXPERIMENT = Experiment(name='my_variant', description='', tasks=cube_tasks((6,), (2,)),\n"
        "                        methods=methods(('Greedy-one-step',)))\n")
    monkeypatch.chdir(tmp_path)
    exp = experiment.load_experiment("my_variant.py")
    assert [t.name for t in exp.tasks] == ["6 objs, 2 classes"] and exp.methods[0].name == "Greedy-one-step"
    assert "my_variant" not in experiment.available_configs()  # the registry holds the shipped configs only
