"""The host engines' callback on any device, and the in-flight checkpoint's size.

`engines.common.host_simulate` reads XLA's buffers directly on the CPU (``buffer_callback``) and
copies them through ``jax.pure_callback`` on any other platform: on a GPU host, JAX's default
device is the GPU, and a buffer callback there would get device memory
(``Buffer.__array__ is only supported on CPU``). Both paths must give the C engine's answers
bit for bit, and the program compiled for the CPU must take the buffer path. CI has no GPU:
the copying path is run here on the CPU, where it is exercised exactly as on a GPU.

An eval saves its lanes after every segment (`evaluate.inflight`); a preemptible GPU's run goes
on elsewhere from that file, so a 64-lane checkpoint must stay small (16 MB or less).
"""

import functools
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pushsort_jax as P
from pushsort_jax import episode as E
from pushsort_jax import world as W
from pushsort_jax.engines import common, mujoco_c
from pushsort_jax.evaluate import inflight


def _pushes(world, spec, transfer):
    sim = mujoco_c.push.simulator(world)
    arrays, state = P.scene_arrays(spec), P.initial_state(spec)

    def one(action):
        end = W.target_pose(world, state.pusher_pose, action)
        return common.host_simulate(sim.host_push, world, arrays, state, end, jnp.bool_(False), transfer=transfer)

    return jax.jit(jax.vmap(one))


@pytest.fixture(scope="module")
def answers(world, scenes):
    actions = jnp.arange(P.NUM_ACTIONS, dtype=jnp.int32)
    fns = {t: _pushes(world, scenes[0], t) for t in (None, "buffer", "pure")}
    return {t: jax.device_get(fn(actions)) for t, fn in fns.items()}, fns, actions


def test_both_transfers_give_the_c_engines_answers(answers):
    out, _, _ = answers
    for transfer in ("buffer", "pure"):
        for a, b in zip(out[None], out[transfer]):
            np.testing.assert_array_equal(a, b)
    poses, touched, _, _ = out[None]
    assert np.any(touched) and not np.all(touched)  # real pushes: some touch the clump, some do not


def test_the_platform_picks_the_callback(answers):
    _, fns, actions = answers
    targets = lambda fn: set(re.findall(r"stablehlo\.custom_call @(\w+)", fn.lower(actions).as_text()))
    assert targets(fns[None]) == targets(fns["buffer"]) == {"xla_buffer_python_cpu_callback"}
    assert targets(fns["pure"]) == {"xla_ffi_python_cpu_callback"}


def test_an_unknown_transfer_is_one_clear_error(world, scenes):
    with pytest.raises(ValueError, match="transfer: expected None, 'buffer' or 'pure', got 'gpu'"):
        _pushes(world, scenes[0], "gpu")(jnp.zeros(1, jnp.int32))


def test_a_64_lane_checkpoint_of_20_cubes_is_at_most_16_mb(tmp_path):
    """Lanes of 20 cubes at the step cap of 1,000 (configs/algorithm1.py), each filled for 60 to
    120 actions as an eval's lanes are: 20 MB of arrays, written compressed."""
    lanes, steps, objects, actions = 64, 1000, 20, P.NUM_ACTIONS
    rng = np.random.default_rng(0)
    filled = rng.integers(60, 120, lanes)
    rows = (np.arange(steps + 1)[None] <= filled[:, None])  # [lanes, T + 1]

    def used(shape, dtype=np.float32):  # random values in the rows an episode reached, zeros after
        x = rng.standard_normal((lanes,) + shape).astype(dtype)
        mask = rows[:, :shape[0]].reshape((lanes, shape[0]) + (1,) * (len(shape) - 1))
        return np.where(mask, x, 0).astype(dtype)

    host = E.EpisodeState(
        state=W.WorldState(object_poses=used((objects, 3)), pusher_pose=used((3,))),
        key=np.zeros((lanes, 2), np.uint32), step=filled.astype(np.int32), no_contact=np.zeros(lanes, np.int32),
        done=np.zeros(lanes, bool), success=np.zeros(lanes, bool), failure=np.zeros(lanes, np.int32),
        object_poses=used((steps + 1, objects, 3)), pusher_poses=used((steps + 1, 3)), rewards=used((steps + 1,)),
        best_rewards=used((steps,)), improvements=used((steps,)), actions=used((steps,), np.int32),
        contacts=used((steps,)).astype(bool), iterations=used((steps,), np.int32), q_values=used((steps, actions)))
    raw = sum(np.asarray(x).nbytes for x in jax.tree.leaves(host))
    path = str(tmp_path / "inflight.npz")
    inflight._save_inflight(path, dict(lanes=list(range(lanes))), np.arange(lanes), host)
    size = (tmp_path / "inflight.npz").stat().st_size
    assert raw > 16e6 and size <= 16e6, (raw, size)
    meta, arrays = inflight.read_inflight(path)  # and it reads back, every field whole
    assert meta["lanes"] == list(range(lanes))
    np.testing.assert_array_equal(arrays["object_poses"], host.object_poses)
    np.testing.assert_array_equal(arrays["q_values"], host.q_values)
