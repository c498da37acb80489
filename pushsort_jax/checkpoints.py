"""Checkpoints of a policy's training run (a run directory of `pushsort train policy`): written
by `Checkpointer`, checked against the architecture on every load.

* Checkpoints (`Checkpointer`): a run directory holds ``config.json`` (what the arrays mean:
  kind, architecture, image size, action count) and ``checkpoints/<epoch>/`` written by
  orbax (atomic: a step directory appears only once complete). Every load checks the config
  and every array's shape against what the expected architecture implies, and fails with a
  `CheckpointError` naming the file and the mismatch.
"""

from __future__ import annotations

import json
import os
from typing import Sequence

import flax.serialization
import flax.traverse_util
import jax.numpy as jnp
import numpy as np

from pushsort_jax import files
from pushsort_jax import world as world_lib
from pushsort_jax.networks import POLICY_PARTS, PolicyConfig, PolicyParams, abstract_policy_params, config_to_dict, policy_config_from_dict

CHECKPOINT_FORMAT = 1
"""Version of the run-directory layout written by `Checkpointer`."""


class CheckpointError(ValueError):
    """A checkpoint is missing, truncated or does not match what the caller expects."""


def _flat(tree) -> dict:
    """``{"a/b/c": leaf}`` of a pytree's flax state dict, empty containers kept as markers."""
    return flax.traverse_util.flatten_dict(flax.serialization.to_state_dict(tree), keep_empty_nodes=True, sep="/")


def _is_empty(leaf) -> bool:
    return leaf is flax.traverse_util.empty_node


def config_mismatches(expected: dict, found: dict, prefix: str = "") -> list[str]:
    """Fields in which two config dicts differ, as ``"name: checkpoint has X, expected Y"``."""
    out = []
    for name in sorted(set(expected) | set(found)):
        e, f = expected.get(name, "<absent>"), found.get(name, "<absent>")
        if isinstance(e, dict) and isinstance(f, dict):
            out += config_mismatches(e, f, f"{prefix}{name}.")
        elif e != f:
            out.append(f"{prefix}{name}: checkpoint has {f!r}, expected {e!r}")
    return out


def _fill(where: str, target, arrays: dict, only: Sequence[str] | None = None):
    """``target`` with its leaves replaced by ``arrays`` (``{"a/b/c": array}``), each cast to
    the leaf's dtype; `CheckpointError` naming ``where`` and the first array that is missing,
    unexpected or of another shape than the architecture of ``target`` needs. ``only``: the
    top-level keys of ``target`` to fill (the others are neither read nor checked)."""
    flat_target = _flat(target)
    selected = lambda name: only is None or name.split("/")[0] in only
    filled = {}
    for name, leaf in flat_target.items():
        if _is_empty(leaf) or not selected(name):
            continue
        if name not in arrays:
            raise CheckpointError(f"{where}: mismatched checkpoint: array {name} is missing "
                                  f"(saved by a different architecture?)")
        value = np.asarray(arrays[name])
        if tuple(value.shape) != tuple(leaf.shape):
            raise CheckpointError(f"{where}: mismatched checkpoint: array {name} has shape {tuple(value.shape)}, "
                                  f"the expected architecture needs {tuple(leaf.shape)}")
        filled[name] = jnp.asarray(value, dtype=leaf.dtype)
    extra = {name for name in arrays if selected(name)} - set(flat_target)
    if extra:
        raise CheckpointError(f"{where}: mismatched checkpoint: unexpected arrays {sorted(extra)[:3]} "
                              f"(saved by a different architecture?)")
    state_dict = flax.traverse_util.unflatten_dict(
        {tuple(k.split("/")): v for k, v in {**flat_target, **filled}.items()})
    return flax.serialization.from_state_dict(target, state_dict)


class Checkpointer:
    """A training run directory: ``config.json`` plus orbax checkpoints, one step per epoch.

    Args:
      directory: the run directory (created on the first `save`).
      kind: what the run trains (``"autoencoder"`` or ``"policy"``), stored and checked.
      config: the run's identity as a JSON-ready dict; an existing directory must hold the
        same (`CheckpointError` otherwise, naming every differing field).
      max_to_keep: checkpoints kept (older ones are deleted after a newer one is complete).
    """

    def __init__(self, directory: str, kind: str, config: dict | None = None, max_to_keep: int = 2):
        self.directory = os.path.abspath(directory)
        self.kind = kind
        self.config = config
        self.max_to_keep = max_to_keep
        self._manager = None

    @property
    def config_path(self) -> str:
        return os.path.join(self.directory, "config.json")

    @property
    def checkpoint_dir(self) -> str:
        return os.path.join(self.directory, "checkpoints")

    def read_config(self) -> dict:
        """The stored ``config.json``; `CheckpointError` if it is missing, unreadable or of another kind."""
        if not os.path.isdir(self.directory):
            raise CheckpointError(f"{self.directory}: no such checkpoint directory")
        if not os.path.exists(self.config_path):
            raise CheckpointError(f"{self.config_path}: missing; {self.directory} is not a pushsort {self.kind} run")
        try:
            with open(self.config_path) as f:
                stored = json.load(f)
        except (OSError, ValueError) as err:
            raise CheckpointError(f"{self.config_path}: unreadable or truncated ({err})") from None
        if not isinstance(stored, dict) or stored.get("kind") != self.kind:
            kind = stored.get("kind") if isinstance(stored, dict) else None
            raise CheckpointError(f"{self.config_path}: holds a {kind!r} run, expected {self.kind!r}")
        if stored.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(f"{self.config_path}: format {stored.get('format')!r}, this code reads {CHECKPOINT_FORMAT}")
        return stored["config"]

    def check_config(self) -> None:
        """Against an existing directory: its config must equal ours (`CheckpointError` otherwise)."""
        stored = self.read_config()
        mismatches = config_mismatches(self.config, stored)
        if mismatches:
            raise CheckpointError(f"{self.config_path}: mismatched checkpoint: " + "; ".join(mismatches))

    def exists(self) -> bool:
        return os.path.exists(self.config_path)

    def manager(self):
        if self._manager is None:
            import orbax.checkpoint as ocp

            self._manager = ocp.CheckpointManager(
                self.checkpoint_dir, options=ocp.CheckpointManagerOptions(max_to_keep=self.max_to_keep, create=True))
        return self._manager

    def latest_epoch(self) -> int | None:
        """The last complete checkpoint's epoch, or None."""
        if not os.path.isdir(self.checkpoint_dir):
            return None
        return self.manager().latest_step()

    def save(self, epoch: int, state, meta: dict) -> None:
        """Write the checkpoint of ``epoch`` (state pytree + JSON meta) and wait until it is complete."""
        import orbax.checkpoint as ocp

        os.makedirs(self.directory, exist_ok=True)
        if not self.exists():
            files.write_json(self.config_path, dict(kind=self.kind, format=CHECKPOINT_FORMAT, config=self.config))
        arrays = {tuple(k.split("/")): np.asarray(v) for k, v in _flat(state).items() if not _is_empty(v)}
        nested = flax.traverse_util.unflatten_dict(arrays)
        self.manager().save(epoch, args=ocp.args.Composite(state=ocp.args.StandardSave(nested),
                                                           meta=ocp.args.JsonSave(meta)))
        self.manager().wait_until_finished()

    def restore(self, target, epoch: int | None = None, only: Sequence[str] | None = None):
        """Restore ``(state, meta)`` of ``epoch`` (default: latest) shaped like ``target``.

        ``target`` is a pytree of arrays or ShapeDtypeStructs; every leaf must be present in
        the checkpoint with the same shape (dtype is cast), else `CheckpointError` names the
        checkpoint's path and the leaf. ``only``: top-level keys of ``target`` to restore
        (the others, e.g. an optimiser state, are not read).
        """
        import orbax.checkpoint as ocp

        if epoch is None:
            epoch = self.latest_epoch()
        if epoch is None:
            raise CheckpointError(f"{self.checkpoint_dir}: holds no complete checkpoint")
        step_dir = os.path.join(self.checkpoint_dir, str(epoch))
        try:
            restored = self.manager().restore(epoch, args=ocp.args.Composite(state=ocp.args.StandardRestore(),
                                                                            meta=ocp.args.JsonRestore()))
            arrays = flax.traverse_util.flatten_dict(dict(restored["state"]), sep="/")
            meta = restored["meta"]
        except Exception as err:  # orbax raises many types for damaged files
            reason = str(err).splitlines()[0][:300] if str(err) else type(err).__name__
            raise CheckpointError(f"{step_dir}: unreadable or truncated checkpoint ({type(err).__name__}: {reason})") from None
        return _fill(step_dir, target, arrays, only), meta

    def close(self):
        if self._manager is not None:
            self._manager.close()
            self._manager = None


def policy_checkpoint_target(config: PolicyConfig, with_optimizer=None) -> dict:
    """The state tree a policy run saves: ``{"encoder", "network", "batch_stats"[, "opt_state"]}``."""
    params = abstract_policy_params(config)
    tree = dict(encoder=params.encoder, network=params.network, batch_stats=params.batch_stats)
    if with_optimizer is not None:
        tree["opt_state"] = with_optimizer
    return tree


def _check_config(where: str, config: PolicyConfig, expect: PolicyConfig | None) -> None:
    """The stored architecture against the world's action count and against ``expect``;
    `CheckpointError` naming ``where`` and every differing field."""
    if config.num_actions != world_lib.NUM_ACTIONS:
        raise CheckpointError(f"{where}: mismatched checkpoint: num_actions is {config.num_actions}, "
                              f"the world has {world_lib.NUM_ACTIONS} actions")
    if expect is not None:
        mismatches = config_mismatches(config_to_dict(expect), config_to_dict(config))
        if mismatches:
            raise CheckpointError(f"{where}: mismatched checkpoint: " + "; ".join(mismatches))


def _parse_config(where: str, data) -> PolicyConfig:
    try:
        return policy_config_from_dict(data)
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"{where}: not a valid policy config ({err})") from None


def _load_run(path: str, expect: PolicyConfig | None) -> tuple[PolicyConfig, PolicyParams, dict]:
    """A training run directory: its config, the last checkpoint's weights, and where they came from."""
    store = Checkpointer(path, "policy")
    stored = store.read_config()
    config = _parse_config(store.config_path, stored.get("model") if isinstance(stored, dict) else None)
    _check_config(store.config_path, config, expect)
    try:
        state, meta = store.restore(policy_checkpoint_target(config), only=POLICY_PARTS)
    finally:
        store.close()
    meta = meta if isinstance(meta, dict) else {}
    # Provenance for an export: which run and epoch, and that epoch's losses (history.json's last row).
    source = dict(run=store.directory, epoch=meta.get("epoch"), last_epoch=(meta.get("history") or [None])[-1])
    return config, PolicyParams(**{part: state[part] for part in POLICY_PARTS}), source
