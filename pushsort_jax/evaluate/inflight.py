"""In-flight checkpoints: the lanes of a cell saved after every segment, restored on resume."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import sys

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from pushsort_jax import episode as episode_lib
from pushsort_jax import files
from pushsort_jax.evaluate.programs import TRIAL_AXIS, _from_local
from pushsort_jax.world import WorldState


def inflight_path(out_dir: str, task: str, method: str) -> str:
    """Where the trials in flight of one (task, method) cell are saved (this process's lanes)."""
    cell = hashlib.sha1(f"{task}\0{method}".encode()).hexdigest()[:12]
    process = "" if jax.process_count() == 1 else f".p{jax.process_index()}"
    return os.path.join(out_dir, f"inflight-{cell}{process}.npz")


def batches_in_flight(out_dir: str, method: str) -> list[tuple[str, dict]]:
    """``(path, meta)`` of each checkpoint in ``out_dir`` of a batch of several tasks (its meta names each
    lane's task, ``lane_tasks``) of ``method``, written by a run of one process (a run of several names its
    files ``.p<k>``; they are left out). A batch is named by the tasks it runs, so once one of its cells
    is done the same command forms a batch of fewer tasks, which takes over these files' trials
    (`lanes._CellRun._others_in_flight`)."""
    found = []
    for name in sorted(os.listdir(out_dir)) if os.path.isdir(out_dir) else []:
        if not re.fullmatch(r"inflight-[0-9a-f]{12}\.npz", name):
            continue
        path = os.path.join(out_dir, name)
        try:
            with np.load(path) as z:
                meta = json.loads(str(z["meta"]))
        except (OSError, ValueError, KeyError):
            continue  # unreadable: `read_lanes` says so when its own batch asks for it
        if meta.get("method") == method and "lane_tasks" in meta:
            found.append((path, meta))
    return found


def _save_inflight(path: str, meta: dict, index: np.ndarray, host: episode_lib.EpisodeState) -> None:
    """This process's lanes (`_local_lanes`) and the lanes' bookkeeping, written atomically.

    Compressed: a lane's trajectory arrays hold ``max_steps`` rows of which an episode fills tens,
    so a 64-lane checkpoint of 20 cubes at 1,000 steps is 20 MB raw and about 1 MB compressed,
    small enough to copy to another machine after every segment (a preemptible GPU's run goes on
    there from its out folder)."""
    arrays = {f"leaf{i}": x for i, x in enumerate(jax.tree.leaves(host))}
    files.write_npz(path, compress=True, meta=np.asarray(json.dumps(meta)), index=index, **arrays)


def read_inflight(path: str) -> tuple[dict, dict[str, np.ndarray]]:
    """``(meta, arrays)`` of a checkpoint written by `_save_inflight`, for reading a run's lanes
    outside the eval (``studies/_tools/failures.py --checkpoint``): ``arrays`` maps each field of an
    MCTS planner's `episode.EpisodeState` (``"state.object_poses"``, ``"step"``, ``"rewards"``, ...)
    to its ``[lanes, ...]`` array. Raises ValueError if the file holds another state layout.
    """
    with np.load(path) as z:
        meta = json.loads(str(z["meta"]))
        leaves = [z[f"leaf{i}"] for i in range(sum(k.startswith("leaf") for k in z.files))]
    # The leaves are saved in flattening order: name them by flattening a state whose leaves are
    # their own field names (an MCTS planner carries no memory).
    fields = {f.name: f.name for f in dataclasses.fields(episode_lib.EpisodeState) if f.name not in ("state", "memory")}
    names = jax.tree.leaves(episode_lib.EpisodeState(
        state=WorldState(object_poses="state.object_poses", pusher_pose="state.pusher_pose"), **fields))
    if len(names) != len(leaves):
        raise ValueError(f"{path}: {len(leaves)} arrays, where an MCTS planner's episode state has {len(names)}")
    return meta, dict(zip(names, leaves))


def read_lanes(path: str, meta: dict, template) -> tuple[dict, np.ndarray, list[np.ndarray]] | None:
    """``(saved meta, index, leaves)`` of a file written by `_save_inflight` whose meta agrees with
    ``meta`` on its keys and whose leaves have ``template``'s layout (`jax.ShapeDtypeStruct` or
    array leaves; the lanes axis may differ), else None, saying on stderr why it is ignored.
    The lanes' reader of the eval and of collection (`training.data`)."""
    if not os.path.exists(path):
        return None
    try:
        with np.load(path) as z:
            saved = json.loads(str(z["meta"]))
            index = z["index"]
            data = [z[f"leaf{i}"] for i in range(len(jax.tree.leaves(template)))]
    except (OSError, ValueError, KeyError) as err:
        print(f"ignoring {path}: unreadable ({err}); its trials start again", file=sys.stderr)
        return None
    differ = {k: (saved.get(k), v) for k, v in meta.items() if saved.get(k) != v}
    if differ:
        print(f"ignoring {path}: saved with " + ", ".join(f"{k} {a!r}, not {b!r}" for k, (a, b) in differ.items())
              + "; its trials start again", file=sys.stderr)
        return None
    for x, leaf in zip(data, jax.tree.leaves(template)):
        if x.shape[1:] != leaf.shape[1:] or x.dtype != leaf.dtype:
            print(f"ignoring {path}: saved with another state layout; its trials start again", file=sys.stderr)
            return None
    return saved, index, data


def _load_inflight(path: str, meta: dict, template: episode_lib.EpisodeState, mesh: Mesh):
    """``(carry, saved meta)`` saved by `_save_inflight` for the same cell and lanes, else None.

    ``meta`` holds the keys that must match (cell, config hash, lanes, devices, processes);
    ``template`` is the carry's structure (`jax.ShapeDtypeStruct` leaves).
    """
    read = read_lanes(path, meta, template)
    if read is None:
        return None
    saved, index, data = read
    leaves, treedef = jax.tree.flatten(template)
    sharding = NamedSharding(mesh, PartitionSpec(TRIAL_AXIS))
    batch = leaves[0].shape[0]
    return jax.tree.unflatten(treedef, [_from_local(index, x, batch, sharding) for x in data]), saved
