"""Resting objects asleep in MuJoCo C (`world.PhysicsConfig.sleep_resting`, one of the planning
models' shortcuts): the trees that rest alone at a push's first substep start asleep, and MuJoCo
wakes them when an awake tree touches them (`start_asleep`); `engines.mujoco_c` calls it.
"""

from __future__ import annotations

import ctypes
import functools
import glob
import os

import mujoco
import numpy as np


def sleeps(model: mujoco.MjModel) -> bool:
    """Whether ``model`` lets resting trees sleep (`PhysicsConfig.sleep_resting`)."""
    return bool(model.opt.enableflags & mujoco.mjtEnableBit.mjENBL_SLEEP)


# MuJoCo's ``tree_asleep`` of a tree that is awake and must rest 10 substeps before it may sleep
# (``kAwake`` in engine_sleep.c).
_AWAKE = -(1 + mujoco.mjMINAWAKE)


@functools.cache
def _mj_update_sleep():
    """MuJoCo's ``mj_updateSleep`` (exported by libmujoco, declared in its engine_sleep.h only):
    recomputes every derived sleep array (awake trees, bodies, dofs and their counts) from
    ``tree_asleep``, as MuJoCo does after putting trees to sleep itself. Called through ctypes on
    the bindings' ``_address`` pointers; tests/test_sleep_resting.py checks its effect, so a MuJoCo
    release that changes either fails there."""
    here = os.path.dirname(mujoco.__file__)
    found = [f for pattern in ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll")
             for f in sorted(glob.glob(os.path.join(here, pattern)))]
    if not found:
        raise RuntimeError(f"sleep_resting: no MuJoCo shared library in {here}, so mj_updateSleep cannot be called")
    fn = ctypes.CDLL(found[0]).mj_updateSleep
    fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    fn.restype = None
    return fn


def start_asleep(model: mujoco.MjModel, data: mujoco.MjData, awake_tree: int) -> int:
    """Put to sleep every tree that rests alone at a push's first substep; returns how many.

    ``data`` holds the push's start: its poses, zero velocities and the first mocap target. One
    ``mj_forward`` gives every tree's acceleration and the constraint islands. A tree with zero
    acceleration that shares no constraint with another tree would not move in the plain
    simulation until something that moves touches it: it goes to sleep now, as a sleep cycle of
    its own (the state ``mj_sleep`` gives it), and MuJoCo wakes it when an awake tree touches it.
    Trees that accelerate, trees in an island of several (objects pressed against each other, whose
    soft contacts never leave them exactly at rest: none of 484 such islands in one search's
    pushes was) and ``awake_tree`` (the pusher's) stay awake, with MuJoCo's full countdown.
    MuJoCo's own sleeping sends a tree to sleep only after 10 substeps at zero velocity; this
    sleeps it from the first substep, where that changes nothing.
    """
    mujoco.mj_forward(model, data)
    ntree = model.ntree
    rests = np.ones(ntree, bool)
    rests[model.dof_treeid[data.qacc != 0]] = False  # velocities are zero at a push's start
    rests[awake_tree] = False
    if data.nisland:  # a tree in an island of several stays awake (`tree_island`: -1 where in none)
        island = data.tree_island
        rests &= (island < 0) | (data.island_ntree[np.maximum(island, 0)] <= 1)
    data.tree_asleep[:] = np.where(rests, _tree_ids(ntree), _AWAKE)  # a cycle of one: the tree itself
    _mj_update_sleep()(model._address, data._address)
    return int(np.count_nonzero(rests))


@functools.cache
def _tree_ids(ntree: int) -> np.ndarray:
    return np.arange(ntree)
