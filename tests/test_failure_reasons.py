"""Why an executed push is invalid: `episode.FailureReason.of_invalid_push` and the labels results carry.

An episode that ends on an invalid executed push records its cause (left the workspace,
penetration, buffer overflow, blocked path; divergence is its own reason) instead of a bare
``invalid_state``. Checked against hand-made `world.PushInfo` values (the oracle is the order in
which `engines.common.finish_push` judges a push), on real pushes of the C engine that are
invalid for each cause, and in the closed loop, whose failure label is what results.jsonl records.
Layout: the 8-cube transition scenes of conftest; the C engine.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pushsort_jax as P
from pushsort_jax import episode as E
from pushsort_jax import mcts as M
from pushsort_jax import world as W
from pushsort_jax.engines import mujoco_c

R = E.FailureReason


def _info(**flags):
    base = dict(contact=False, valid=False, path_blocked=False, diverged=False, penetration=0.0, overflow=False,
                solver_limit=False)
    base.update(flags)
    return W.PushInfo(**{k: jnp.asarray(v) for k, v in base.items()})


@pytest.mark.parametrize("flags, expected", [
    (dict(path_blocked=True), R.PATH_BLOCKED),
    (dict(path_blocked=True, overflow=True, penetration=1.0), R.PATH_BLOCKED),  # blocked pushes are not simulated
    (dict(overflow=True), R.BUFFER_OVERFLOW),
    (dict(overflow=True, penetration=1.0), R.BUFFER_OVERFLOW),  # dropped contacts make the rest meaningless
    (dict(diverged=True), R.DIVERGED),
    (dict(diverged=True, penetration=1.0), R.DIVERGED),
    (dict(penetration=0.0021), R.PENETRATION),  # deeper than the default 2 mm tolerance
    (dict(penetration=0.002), R.LEFT_WORKSPACE),  # at the tolerance: allowed, so the workspace was left
    (dict(), R.LEFT_WORKSPACE),
])
def test_each_cause_of_an_invalid_push(world, flags, expected):
    assert world.physics.penetration_tolerance == 0.002
    assert R(int(R.of_invalid_push(world, _info(**flags)))) is expected


def test_labels_name_the_cause_and_keep_the_old_ones():
    assert R.PENETRATION.label == "invalid_state: penetration"
    assert R.LEFT_WORKSPACE.label == "invalid_state: left_workspace"
    assert R.BUFFER_OVERFLOW.label == "invalid_state: buffer_overflow"
    assert R.PATH_BLOCKED.label == "invalid_state: path_blocked"
    assert R.INVALID_STATE.label == "invalid_state" and R.DIVERGED.label == "diverged"
    assert R.NO_CONTACT.label == "no_contact" and R.NONE.label == "none"
    invalid = {r for r in R if r.invalid_state}
    assert invalid == {R.INVALID_STATE, R.PENETRATION, R.LEFT_WORKSPACE, R.BUFFER_OVERFLOW, R.PATH_BLOCKED}
    assert len({r.label for r in R}) == len(R)
    assert all(R.from_label(r.label) is r for r in R)  # what a results line says reads back
    with pytest.raises(ValueError, match="^failure_reason: unknown 'invalid_state: gone'"):
        R.from_label("invalid_state: gone")


@pytest.fixture(scope="module")
def strict_worlds(world):
    """The scenes' world judged strictly: any penetration is too deep; any approach to an edge is out."""
    return (W.cached_world(world.layout, dataclasses.replace(world.physics, penetration_tolerance=1e-9)),
            W.cached_world(world.layout, dataclasses.replace(world.physics, edge_margin=1.0)))


def test_real_pushes_invalid_for_each_cause(world, scenes, strict_worlds):
    """The C engine's own pushes: a blocked path, a penetration past a tolerance of 1 nm, an object
    carried towards the edge of a model whose edge margin covers the whole workspace."""
    spec = scenes[0]
    arrays, state = P.scene_arrays(spec), P.initial_state(spec)
    blocked = next(a for a in range(P.NUM_ACTIONS) if W.path_blocked(world, arrays, state.pusher_pose, a))
    deep, edge = strict_worlds
    cases = [(world, blocked, R.PATH_BLOCKED), (deep, 0, R.PENETRATION), (edge, 0, R.LEFT_WORKSPACE)]
    for w, action, expected in cases:
        _, info = jax.jit(functools.partial(mujoco_c.push, w))(arrays, state, jnp.int32(action))
        assert not bool(info.valid), expected
        assert R(int(R.of_invalid_push(w, info))) is expected


@dataclasses.dataclass(frozen=True)
class _AimedPush:
    """A planner (`mcts.Planner` protocol) that always executes action 0, the push the
    transition scenes aim at their clump: the loop's bookkeeping is what is under test here."""

    def init_memory(self, state, num_actions: int):
        return ()

    def plan(self, model, key, state, memory, rollout_policy):
        g = jnp.asarray(model.reward(state), jnp.float32)
        plan = M.Plan(action=jnp.int32(0), best_reward=g + 1.0, root_reward=g, improvement=jnp.float32(1.0),
                      q_values=jnp.zeros(model.num_actions), num_iterations=jnp.int32(1),
                      no_valid_action=jnp.bool_(False))
        return plan, memory


def test_the_closed_loop_records_the_cause(scenes, world, strict_worlds):
    """An episode that executes the aimed push in a world whose penetration tolerance is 1 nm
    ends on ``invalid_state: penetration`` at its first action, the label results.jsonl records,
    and keeps the state it had."""
    deep, _ = strict_worlds
    spec = scenes[0]
    config = E.PlannerConfig(planner=_AimedPush(), max_steps=3)
    problem = E.Problem(world=deep, num_classes=spec.num_classes, eps=spec.eps, plan_push=mujoco_c.push)
    state = P.initial_state(spec)
    carry = jax.device_get(jax.jit(functools.partial(E.run_episode, problem, config))(
        P.scene_arrays(spec), state, jax.random.key(0)))
    reason = R(int(carry.failure))
    assert reason is R.PENETRATION, reason.label
    assert reason.label == "invalid_state: penetration" and int(carry.step) == 1 and not bool(carry.success)
    np.testing.assert_array_equal(carry.state.object_poses, state.object_poses)  # the invalid state is not taken
