"""Experiments of Sec. VI as frozen configs: tasks x methods x trials, with the paper's numbers.

One `Experiment` per table or figure of the paper lives in the repository's ``configs/<name>.py``
(a module defining ``EXPERIMENT``), installed as ``pushsort_jax.configs.<name>``; a study's configs
live in ``studies/<study>/``, installed as ``pushsort_jax.studies.<study>``. `load_experiment` finds
either by name (`config_groups`), or a user's own config file by path. `evaluate` runs one.

The config hash (`Experiment.digest`) covers everything that changes a trial's result:
tasks, methods, physics, the resolved engine and the bytes of every exported policy file a
method plans with (so a new ``"learned"`` file starts new results); not the trial count, the
batch size or the device count, so a run can be extended with more trials, resumed on another
batch size, or sharded differently, and still append to the same results.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.util
import json
import math
import os
import pkgutil
from typing import Any, Mapping

from pushsort_jax import episode as episode_lib
from pushsort_jax import fields as fields_lib
from pushsort_jax import world as world_lib
from pushsort_jax.scene import SceneDistribution


@dataclasses.dataclass(frozen=True)
class PaperResult:
    """One cell of the paper: success rate in [0, 1] and steps mean +- standard error."""

    success_rate: float
    steps_mean: float | None = None
    steps_sem: float | None = None


@dataclasses.dataclass(frozen=True)
class Task:
    """A row of a table: which scenes, and how the executed world differs from the model.

    Attributes:
      name: e.g. ``"20 objs, 2 classes"``.
      scene: the distribution trial i samples its scene from (``sample_scene(scene, seed)``).
      friction_noise: p of Table III: the executed model multiplies each object's ground
        friction by 1 + p z, z ~ N(0, 1) per object and trial, drawn again while the factor
        is below 0.05 (friction must stay positive); the planner's model stays nominal.
      physics: the world's physics for this task's trials (the model that executes, and that
        the planner simulates unless its `episode.PlannerConfig.planning_physics` says
        otherwise); None: the experiment's ``physics``. A study of physics settings is then
        one task per setting on the same scenes (studies/physics_fidelity/study_fidelity.py).
    """

    name: str
    scene: SceneDistribution
    friction_noise: float = 0.0
    physics: world_lib.PhysicsConfig | None = fields_lib.added_field(None)

    def __post_init__(self):
        if not self.name:
            raise ValueError("task name: must not be empty")
        if not isinstance(self.scene, SceneDistribution):
            raise ValueError(f"task {self.name!r}: scene must be a SceneDistribution, got {type(self.scene).__name__}")
        if not (math.isfinite(self.friction_noise) and self.friction_noise >= 0):
            raise ValueError(f"task {self.name!r}: friction_noise must be >= 0, got {self.friction_noise}")
        if self.physics is not None and not isinstance(self.physics, world_lib.PhysicsConfig):
            raise ValueError(f"task {self.name!r}: physics must be a world.PhysicsConfig or None, "
                             f"got {type(self.physics).__name__}")


@dataclasses.dataclass(frozen=True)
class Method:
    """A column: a planner configuration, and optionally a learned rollout policy.

    Attributes:
      name: e.g. ``"Ours"``.
      planner: the closed loop's configuration, an `episode.PlannerConfig` (its own
        ``planner`` is the search, an `mcts.Planner`; lambda, nu, step cap, ...). The name
        stays: config hashes are computed from the field names (see `mcts.Planner`).
      policy: a learned rollout policy (Sec. V-D) by what `policy.load_policy` takes: the
        shipped name ``"learned"``, an exported file (`policy.export_policy`) or a training
        run directory; None for the uniform rollout policy. The config hash covers this
        string and, where it names a file, the file's bytes (`Experiment.digest`).
    """

    name: str
    planner: episode_lib.PlannerConfig
    policy: str | None = None

    def __post_init__(self):
        if not self.name:
            raise ValueError("method name: must not be empty")
        if not isinstance(self.planner, episode_lib.PlannerConfig):
            raise ValueError(f"method {self.name!r}: planner must be an episode.PlannerConfig")


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A table or figure of Sec. VI.

    Attributes:
      name: the config's name (``configs/<name>.py``).
      description: which part of the paper, and the setting.
      tasks, methods: rows and columns; every method runs on every task.
      trials: trials per cell (the paper: 100); ``pushsort eval --trials`` overrides it.
      paper: the paper's numbers, ``{(task name, method name): PaperResult}``.
      physics: the transition's settings.
      engine: ``"auto"``, ``"mujoco"``, ``"mjx"``, ``"warp"`` or ``"box2d"`` (see `engines`).
      batch_size: trials per compiled program (rounded up to a multiple of the device count).
    """

    name: str
    description: str
    tasks: tuple[Task, ...]
    methods: tuple[Method, ...]
    trials: int = 100
    paper: Mapping[tuple[str, str], PaperResult] = dataclasses.field(default_factory=dict)
    physics: world_lib.PhysicsConfig = world_lib.PhysicsConfig()
    engine: str = "auto"
    batch_size: int = 16

    def __post_init__(self):
        object.__setattr__(self, "tasks", tuple(self.tasks))
        object.__setattr__(self, "methods", tuple(self.methods))
        if not self.tasks:
            raise ValueError(f"{self.name}: tasks must not be empty")
        if not self.methods:
            raise ValueError(f"{self.name}: methods must not be empty")
        for what, items in (("task", self.tasks), ("method", self.methods)):
            names = [x.name for x in items]
            dupes = sorted({n for n in names if names.count(n) > 1})
            if dupes:
                raise ValueError(f"{self.name}: duplicate {what} names {dupes}")
        for field in ("trials", "batch_size"):
            value = getattr(self, field)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{self.name}: {field} must be a positive int, got {value!r}")
        task_names = {t.name for t in self.tasks}
        method_names = {m.name for m in self.methods}
        for task, method in self.paper:
            if task not in task_names or method not in method_names:
                raise ValueError(f"{self.name}: paper cell ({task!r}, {method!r}) names no task x method of the experiment")

    def task_physics(self, task: Task) -> world_lib.PhysicsConfig:
        """The physics that executes ``task``'s trials: its own, else the experiment's."""
        return task.physics or self.physics

    def cells(self):
        """(task, method) pairs in table order."""
        return [(t, m) for t in self.tasks for m in self.methods]

    def digest(self, engine: str) -> str:
        """sha256 (16 hex digits) of what determines the results; see the module docstring."""
        return recorded_digest(to_jsonable(self.tasks), to_jsonable(self.methods), to_jsonable(self.physics),
                               engine, _policy_file_hashes(self.methods))


def recorded_digest(tasks: list, methods: list, physics: dict, engine: str, weights: dict[str, str]) -> str:
    """`Experiment.digest` of a config as `to_jsonable` writes it (e.g. recorded in a results
    folder's experiment.json), with ``weights`` its methods' policy file hashes."""
    payload = dict(tasks=tasks, methods=methods, physics=physics, engine=engine)
    if weights:  # only then: configs without such a policy keep their hash
        payload["policy_weights"] = weights
    return short_hash(payload)


def short_hash(payload) -> str:
    """sha256 (16 hex digits) of ``payload`` as canonical JSON."""
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _policy_file_hashes(methods) -> dict[str, str]:
    """``{method: sha256 of its policy file}`` for the methods whose policy is an exported or
    shipped file (a name like ``"learned"`` says nothing of the weights behind it)."""
    named = [m for m in methods if m.policy is not None]
    if not named:
        return {}
    from pushsort_jax import policy as policy_lib  # flax: only for configs with a learned policy

    hashes = {}
    for m in named:
        try:
            kind, path = policy_lib.resolve_policy(m.policy)
        except policy_lib.CheckpointError:
            # Not there (yet): such a method cannot run (`evaluate.run` says so), the others can,
            # and they keep this hash until the file appears.
            hashes[m.name] = "missing"
            continue
        if kind == "file":
            with open(path, "rb") as f:
                hashes[m.name] = hashlib.sha256(f.read()).hexdigest()
    return hashes


def to_jsonable(obj: Any):
    """Dataclasses, tuples and callables as plain JSON (callables by qualified name, stable
    across processes, unlike their repr).

    A field declared with `fields.added_field` is left out while it holds its default, so a
    config option added later leaves the hash of every earlier config (and its results) as it was.
    """
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {"__type__": type(obj).__name__}
        out.update({f.name: to_jsonable(getattr(obj, f.name)) for f in fields_lib.hashed_fields(obj)})
        return out
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if callable(obj):
        name = f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"
        return HASHED_AS.get(name, name)
    if isinstance(obj, (int, float, str, bool, type(None))):
        return obj
    return repr(obj)


#: Callables that moved to a module of their own since results were committed, by the name those
#: results were hashed under: the move changes no trial, so it must not change a config's hash.
HASHED_AS = {"pushsort_jax.rewards.reward": "pushsort_jax.episode.reward"}


# ----------------------------------------------------------------------------------------
# Finding configs

CONFIG_PACKAGE = "pushsort_jax.configs"  # the repository's top-level configs/: the paper's experiments
STUDY_PACKAGE = "pushsort_jax.studies"  # the repository's studies/: one subpackage per study, its CONFIGS


def config_groups() -> dict[str, dict[str, str]]:
    """The shipped configs by group, each name mapped to its module: ``{"paper": {"table1":
    "pushsort_jax.configs.table1", ...}, "study trap_test": {"study_trap": ...}, ...}``.

    The paper's experiments are the modules of `CONFIG_PACKAGE` not starting with ``_``; a study's
    configs are the names in its subpackage's ``CONFIGS`` (its other modules are scripts).
    """
    package = importlib.import_module(CONFIG_PACKAGE)
    paper = sorted(m.name for m in pkgutil.iter_modules(package.__path__) if not m.name.startswith("_"))
    groups = {"paper": {name: f"{CONFIG_PACKAGE}.{name}" for name in paper}}
    studies = importlib.import_module(STUDY_PACKAGE)
    for study in sorted(m.name for m in pkgutil.iter_modules(studies.__path__) if m.ispkg and not m.name.startswith("_")):
        names = getattr(importlib.import_module(f"{STUDY_PACKAGE}.{study}"), "CONFIGS", ())
        if names:
            groups[f"study {study}"] = {name: f"{STUDY_PACKAGE}.{study}.{name}" for name in names}
    return groups


def _config_modules() -> dict[str, str]:
    return {name: module for group in config_groups().values() for name, module in group.items()}


def available_configs() -> list[str]:
    """Names of the shipped configs: the paper's experiments and the studies' (`config_groups`)."""
    return sorted(_config_modules())


def load_experiment(name_or_path: str) -> Experiment:
    """The ``EXPERIMENT`` of a shipped config by name (``"table1"``, ``"study_trap"``; see `config_groups`),
    or of a .py file given by path (a user's own; it imports what it needs, for example
    ``from pushsort_jax.configs._common import cube_tasks``).

    Raises ValueError naming the config if it does not exist, does not import, or defines no
    valid Experiment. A config that does not import (a syntax error, or any exception while it
    runs: a bad field of a `Task`, a missing module) is one line, `_import_error`:
    ``config my.py:12: SyntaxError: '(' was never closed``; the exception it came from is the
    ValueError's ``__cause__`` (``pushsort eval --debug`` shows its traceback).
    """
    by_path = name_or_path.endswith(".py")
    if by_path and not os.path.isfile(name_or_path):
        raise ValueError(f"config file {name_or_path!r} does not exist")
    modules = {} if by_path else _config_modules()
    if not by_path and name_or_path not in modules:
        raise ValueError(f"unknown config {name_or_path!r}; available: {', '.join(sorted(modules))}")
    module_name = None if by_path else modules[name_or_path]
    try:
        module = _import_file(name_or_path) if by_path else importlib.import_module(module_name)
    except Exception as err:  # not KeyboardInterrupt or SystemExit: those are no config's fault
        raise ValueError(_import_error(name_or_path, name_or_path if by_path else _origin(module_name), err)) from err
    exp = getattr(module, "EXPERIMENT", None)
    if not isinstance(exp, Experiment):
        raise ValueError(f"config {name_or_path}: defines no EXPERIMENT = experiment.Experiment(...)")
    return exp


def _origin(module_name: str) -> str | None:
    """The file of a shipped config module, None if it cannot be told."""
    try:
        spec = importlib.util.find_spec(module_name)
    except Exception:  # noqa: BLE001 - only for the message
        return None
    return spec.origin if spec is not None else None


def _import_error(config: str, path: str | None, err: Exception) -> str:
    """One line for a config whose import raised ``err``: the file and line, then Python's message.

    The line is a SyntaxError's own (its file may be a module the config imports), else the
    innermost line of the config file ``path`` in the traceback (the config's statement that
    raised, wherever the raise itself sits), else the innermost line of all.
    """
    if isinstance(err, SyntaxError):  # IndentationError, TabError too
        where, line, message = err.filename, err.lineno, err.msg
    else:
        frames = []
        tb = err.__traceback__
        while tb is not None:
            frames.append((tb.tb_frame.f_code.co_filename, tb.tb_lineno))
            tb = tb.tb_next
        own = [f for f in frames if path is not None and _same_file(f[0], path)]
        where, line = (own or frames or [(None, None)])[-1]
        message = str(err)
    message = " ".join(f"{type(err).__name__}: {message}".split("\n")) if message else type(err).__name__
    if where is None:
        return f"config {config}: {message}"
    own = path is not None and _same_file(where, path)
    where = path if own else where  # the config file as the caller spelled it
    location = f"{where}:{line}" if line else where
    if own and config == path:  # by path: "config my.py:12: ..."
        return f"config {location}: {message}"
    return f"config {config}: {location}: {message}"  # by name, or another file: "config table1: /.../table1.py:12: ..."


def _same_file(a: str, b: str) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


def _import_file(path: str):
    """A config file outside the package, run as a module of its own."""
    name = f"pushsort_config_{os.path.splitext(os.path.basename(path))[0]}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
