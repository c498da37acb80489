"""The closed loop of Algorithm 1 (Sec. V-B): plan with MCTS, execute a*, observe, repeat.

One episode is a `lax.while_loop` over `episode_step`, so a batch of independent trials is
`jax.vmap(run_episode)`: one program, no recompilation between actions or trials of the
same shape. `episode_step` is also what the CLI calls from a host loop to print a line per
action; both paths run the same function.

Termination (Sec. V-B, VI-A), recorded as a `FailureReason`:

* success: Sorted(x) (Eq. 2) holds;
* IsTrapped, no contact: more than ``max_no_contact`` consecutive actions without contact;
* IsTrapped, no improvement: (g_hat - g(x)) / |g(x)| < nu after a search;
* the step cap;
* the executed push was invalid (an object left the workspace or got jammed), or the physics
  diverged; or the search found no valid action at all.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp

from pushsort_jax import engines as engines_lib
from pushsort_jax import mcts as mcts_lib
from pushsort_jax import world as world_lib
from pushsort_jax.failures import FailureReason  # noqa: F401 - re-exported: episode.FailureReason
from pushsort_jax.fields import added_field
from pushsort_jax.pytree import pytree_dataclass
from pushsort_jax.rewards import DEFAULT_LAMBDA, WallReward, reward, sorted_state  # noqa: F401 - WallReward: re-exported
from pushsort_jax.world import PushInfo, SceneArrays, World, WorldState

PushFn = Callable[[World, SceneArrays, WorldState, jax.Array], tuple[WorldState, PushInfo]]

RolloutPolicyFn = Callable[[Any, World, SceneArrays], mcts_lib.RolloutPolicy]
"""``(params, world, arrays) -> RolloutPolicy``: builds pi_roll of one trial.

A learned policy renders I(x), which needs the trial's classes and obstacles (``arrays``);
its weights come in as ``params``, a traced argument of `run_episode`, so that they are not
baked into the compiled program as constants. The function itself is static (it is part of
the hashable `PlannerConfig`).
"""


def uniform_rollout(params, world: World, arrays: SceneArrays) -> mcts_lib.RolloutPolicy:
    """pi_roll^0 of Sec. V-C: uniform over the valid actions (ignores ``params``)."""
    del params, world, arrays
    return mcts_lib.uniform_rollout_policy



@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Everything the closed loop needs besides the scene (frozen, hashable, static).

    Attributes:
      planner: what computes (a*, g_hat) in each step: an `mcts.MCTSConfig` ("Ours",
        "Ours-avg", "MCTS-no-rollout") or a baseline of `baselines` (Sec. VI-B). Anything
        satisfying the protocol `mcts.Planner` (``init_memory`` and ``plan``) works.
      lam: lambda of the reward (Eq. 3-5).
      trap_threshold: nu of IsTrapped (Sec. V-B); default 0.05, the paper's.
      use_trap_test: whether IsTrapped's (g_hat - g(x)) / |g(x)| < nu test ends an episode.
        Off by default, our one departure from Algorithm 1, chosen on evidence (studies/search_budget/,
        studies/search_budget/eval_study_search/): on Table I's 20 cubes of 2 classes (K 8,
        n_max 500) Ours sorted 24 of 24 trials with it off (the paper's 100 %) and 17 of 24 with
        nu = 0.05 on the very same trials; lambda 30 or 400 did no better. The look-ahead
        baselines gain the same way (studies/trap_test/study_trap.py). ``True`` runs Algorithm 1 as
        written; a trap-off run also gives every nu afterwards (`evaluate.with_trap_test`).
        The no-contact rule and the step cap end hopeless episodes either way.
      max_no_contact: consecutive actions without contact allowed (Sec. VI-A: 15).
      max_steps: the step cap of an episode.
      rollout_policy: builds pi_roll for a trial (`RolloutPolicyFn`); uniform by default.
      reward_fn: g(x), ``(world, arrays, state, *, num_classes, lam) -> f32[]``; `reward`
        (Eq. 7) by default. The search maximises it and IsTrapped compares with it; success
        is always Sorted(x) of Eq. (2). Swap it for a research variant (another term mix).
      planning_physics: the physics the search simulates Gamma with (a cheaper model than the
        one that executes: fewer substeps, a longer timestep, fewer solver iterations), or None
        for the execution model itself. The executed action, the no-contact rule, Sorted(x)
        and every reported state come from the execution model (`Problem.world`); the
        planner replans from the state it produced after every action, so the search's
        model only has to rank actions well, not to predict millimetres (`planning_world`).
        A reused subtree (``MCTSConfig.reuse_tree``) is dropped whenever the executed state
        differs from the one the planning model predicted, which it then almost always does.
      check_action: with ``planning_physics``, push every action once in the planner's accurate
        model (`Problem.world`, the planner's own scene arrays and engine: what the search would
        simulate without a planning model) before executing, and replace a chosen action that
        is invalid there by the best-scored one that is valid (`checked_action`). That is 10
        pushes of the accurate model per step, against the search's ~2,000 in the cheap one: a
        multi-fidelity planner whose cheap model ranks, and whose accurate model vets only the
        next push, where a cheap model's error ends a trial (an object carried out of the
        workspace; studies/planning_model/README.md). Ignored without ``planning_physics``
        (the search's own model is then the accurate one).
      rollout_physics: the physics of the truncated rollouts' steps alone, or None for the
        planning model's (``planning_physics``, else the execution model). Expansions, whose
        states the tree keeps and plans on from, stay in the planning model; a rollout's states
        only give its g_max (Eq. 8), so a cheaper model may serve the d_max of every
        1 + d_max pushes an iteration makes (`rollout_world`).
    """

    planner: mcts_lib.Planner = mcts_lib.MCTSConfig()
    lam: float = DEFAULT_LAMBDA
    trap_threshold: float = 0.05
    use_trap_test: bool = False
    max_no_contact: int = 15
    max_steps: int = 300
    rollout_policy: RolloutPolicyFn = uniform_rollout
    reward_fn: Callable[..., jax.Array] = reward
    planning_physics: world_lib.PhysicsConfig | None = added_field(None)
    check_action: bool = added_field(False)
    rollout_physics: world_lib.PhysicsConfig | None = added_field(None)

    @property
    def trap_test(self) -> bool:
        """Whether IsTrapped's improvement test is on (`use_trap_test`)."""
        return self.use_trap_test

    def __post_init__(self):
        if not isinstance(self.use_trap_test, bool):
            raise ValueError(f"use_trap_test: must be True or False, got {self.use_trap_test!r}")
        for name in ("init_memory", "plan"):
            if not callable(getattr(self.planner, name, None)):
                raise ValueError(f"planner: {type(self.planner).__name__} has no {name}() (see mcts.Planner)")
        if not callable(self.reward_fn):
            raise ValueError(f"reward_fn: must be callable, got {self.reward_fn!r}")
        if not callable(self.rollout_policy):
            raise ValueError(f"rollout_policy: must be callable, got {self.rollout_policy!r}")
        if not isinstance(self.check_action, bool):
            raise ValueError(f"check_action: must be True or False, got {self.check_action!r}")
        for name in ("planning_physics", "rollout_physics"):
            physics = getattr(self, name)
            if physics is not None and not isinstance(physics, world_lib.PhysicsConfig):
                raise ValueError(f"{name}: must be a world.PhysicsConfig or None, got {type(physics).__name__}")
        if not self.lam > 0:
            raise ValueError(f"lam: must be positive, got {self.lam}")
        if not self.trap_threshold >= 0:
            raise ValueError(f"trap_threshold: must be non-negative, got {self.trap_threshold}")
        if self.max_no_contact < 1:
            raise ValueError(f"max_no_contact: must be at least 1, got {self.max_no_contact}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps: must be at least 1, got {self.max_steps}")


# ----------------------------------------------------------------------------------------
# The sorting problem as seen by the search


def search_model(world: World, arrays: SceneArrays, push_fn: PushFn, *, num_classes: int, lam: float,
                 reward_fn=reward, mask_world: World | None = None,
                 rollout_world: World | None = None) -> mcts_lib.SearchModel:
    """The MCTS environment of one trial: Gamma = ``push_fn`` in ``world``, g = ``reward_fn`` (Eq. 7).

    ``mask_world`` (default ``world``) judges which actions' pusher paths are clear: the
    execution model's world when ``world`` is a planning model (`planning_world`), so that the
    search never picks an action that the executed push would find blocked. ``rollout_world``
    (default ``world``) is the world the truncated rollouts' steps simulate in (`rollout_world`).
    """
    g = functools.partial(reward_fn, world, arrays, num_classes=num_classes, lam=lam)

    def transition(in_world):
        def step(state, action):
            nxt, info = push_fn(in_world, arrays, state, action)
            return mcts_lib.Transition(state=nxt, reward=g(nxt), contact=info.contact, valid=info.valid)
        return step

    return mcts_lib.SearchModel(
        num_actions=world_lib.NUM_ACTIONS,
        step=transition(world),
        reward=g,
        action_mask=functools.partial(world_lib.action_mask, world if mask_world is None else mask_world, arrays),
        rollout_step=None if rollout_world is None or rollout_world is world else transition(rollout_world),
    )


def planning_world(world: World, config: "PlannerConfig") -> World:
    """The world the search simulates in: ``world`` itself, or its layout compiled once with
    ``config.planning_physics`` (`world.cached_world`: one World per model and process, so
    every engine builds its own models for it once)."""
    physics = config.planning_physics
    if physics is None or physics == world.physics:
        return world
    return world_lib.cached_world(world.layout, physics)


def rollout_world(world: World, config: "PlannerConfig") -> World:
    """The world the truncated rollouts simulate in: ``config.rollout_physics`` compiled once for
    ``world``'s layout, or the planning world (`planning_world`) when it is None."""
    physics = config.rollout_physics
    if physics is None:
        return planning_world(world, config)
    return world if physics == world.physics else world_lib.cached_world(world.layout, physics)


def planner_search_model(world: World, arrays: SceneArrays, push_fn: PushFn, config: "PlannerConfig", *,
                         num_classes: int) -> mcts_lib.SearchModel:
    """The model ``config``'s search of MCTS(x) (Alg. 1) gets when ``world`` executes: its planning
    and rollout worlds, its reward and lambda, and actions masked as ``world`` would block them. The
    closed loop's, and what a tool that searches a recorded state again must use to match it."""
    return search_model(planning_world(world, config), arrays, push_fn, num_classes=num_classes, lam=config.lam,
                        reward_fn=config.reward_fn, mask_world=world, rollout_world=rollout_world(world, config))


# ----------------------------------------------------------------------------------------
# The loop


@pytree_dataclass
class EpisodeState:
    """The carry of the closed loop for one trial.

    Attributes:
      state: the current world state x.
      key: the PRNG key for the remaining episode.
      step: ``[]`` i32, actions executed so far.
      no_contact: ``[]`` i32, consecutive actions without contact.
      done, success: ``[]`` bool.
      failure: ``[]`` i32 `FailureReason`.
      object_poses: ``[T + 1, N, 3]`` the trajectory (T = max_steps), row t after t actions.
      pusher_poses: ``[T + 1, 3]``.
      rewards: ``[T + 1]`` g(x) after t actions.
      best_rewards: ``[T]`` g_hat of the search before action t.
      improvements: ``[T]`` (g_hat - g(x)) / |g(x)| of that search, the quantity IsTrapped
        compares with nu (Sec. V-B); kept also when the test is off, so that its effect can be
        read off a trap-off run afterwards (`evaluate.with_trap_test`).
      actions: ``[T]`` i32 executed actions (-1 = none).
      contacts: ``[T]`` bool.
      iterations: ``[T]`` i32 MCTS iterations spent on action t.
      q_values: ``[T, A]`` root exploitation terms Q(A) before action t (training data).
      memory: what the planner carries from one step to the next (ILS's trajectory; empty
        for MCTS).
    """

    state: WorldState
    key: jax.Array
    step: jax.Array
    no_contact: jax.Array
    done: jax.Array
    success: jax.Array
    failure: jax.Array
    object_poses: jax.Array
    pusher_poses: jax.Array
    rewards: jax.Array
    best_rewards: jax.Array
    improvements: jax.Array
    actions: jax.Array
    contacts: jax.Array
    iterations: jax.Array
    q_values: jax.Array
    memory: Any = ()


@dataclasses.dataclass(frozen=True)
class Problem:
    """A layout's static description for the loop: world, classes count, eps, engines.

    Attributes:
      world: the compiled layout.
      num_classes: ``|C|``.
      eps: epsilon of Eq. (2).
      plan_push: the transition the planner simulates; None (the default) is the engine of
        ``engines.resolve_engine("auto")``, resolved when the problem is made.
      execute_push: the transition that plays the real world; by default the same. An engine
        pair (`engines.resolve_pair`, ``"warp+mujoco"``) searches in one engine and executes in
        this one. The noise experiment (Table III) executes with perturbed friction via
        ``execute_arrays``.
    """

    world: World
    num_classes: int
    eps: float
    plan_push: PushFn | None = None
    execute_push: PushFn | None = None

    def __post_init__(self):
        if self.plan_push is None:
            # Frozen: the resolved engine is a field like any other (hashed, compared).
            object.__setattr__(self, "plan_push", engines_lib.default_push())


def init_episode(problem: Problem, config: PlannerConfig, arrays: SceneArrays, state: WorldState, key: jax.Array) -> EpisodeState:
    """The loop's carry at the initial state (for one trial)."""
    t = config.max_steps
    n = problem.world.num_objects
    g0 = config.reward_fn(problem.world, arrays, state, num_classes=problem.num_classes, lam=config.lam)
    done = sorted_state(problem.world, arrays, state, num_classes=problem.num_classes, eps=problem.eps)
    return EpisodeState(
        state=state,
        key=key,
        step=jnp.asarray(0, jnp.int32),
        no_contact=jnp.asarray(0, jnp.int32),
        done=done,
        success=done,
        failure=jnp.asarray(FailureReason.NONE, jnp.int32),
        object_poses=jnp.zeros((t + 1, n, 3), jnp.float32).at[0].set(state.object_poses),
        pusher_poses=jnp.zeros((t + 1, 3), jnp.float32).at[0].set(state.pusher_pose),
        rewards=jnp.zeros(t + 1, jnp.float32).at[0].set(g0),
        best_rewards=jnp.zeros(t, jnp.float32),
        improvements=jnp.zeros(t, jnp.float32),
        actions=jnp.full(t, -1, jnp.int32),
        contacts=jnp.zeros(t, bool),
        iterations=jnp.zeros(t, jnp.int32),
        q_values=jnp.zeros((t, world_lib.NUM_ACTIONS), jnp.float32),
        memory=config.planner.init_memory(state, world_lib.NUM_ACTIONS),
    )


def episode_step(problem: Problem, config: PlannerConfig, arrays: SceneArrays, execute_arrays: SceneArrays,
                 carry: EpisodeState, policy_params=None) -> EpisodeState:
    """One pass of Algorithm 1's loop body: MCTS(x), IsTrapped, Execute(a*), observe.

    Does nothing once ``carry.done``, and then asks its engines for blocked pushes only (`PARKED_PUSHER`).
    Pure; jit and vmap it from outside. ``policy_params`` are the rollout policy's weights (see
    `RolloutPolicyFn`).
    """
    world = problem.world
    plan_world = planning_world(world, config)
    model = planner_search_model(world, arrays, problem.plan_push, config, num_classes=problem.num_classes)
    policy = config.rollout_policy(policy_params, plan_world, arrays)
    key, search_key = jax.random.split(carry.key)
    # Under vmap every lane runs this pass, an ended trial's too (its result is discarded at the
    # end). Such a lane searches and executes from its state with the pusher parked outside its
    # region, where every push is blocked. MuJoCo C, Box2D and Warp's compaction simulate no
    # blocked push, so there a lane whose trial has ended costs no physics while the other lanes
    # go on (MJX steps every world of its batch whatever it holds).
    state = jax.tree.map(lambda parked, x: jnp.where(carry.done, parked, x), _parked(carry.state), carry.state)
    out, memory = config.planner.plan(model, search_key, state, carry.memory, policy)
    g = out.root_reward
    trapped = config.trap_test & (out.improvement < config.trap_threshold)
    no_action = out.no_valid_action
    action = jnp.maximum(out.action, 0)
    if config.check_action and plan_world is not world:  # static: the accurate model vets a*
        action = checked_action(problem.plan_push, world, arrays, state, action, out.q_values)
    execute = problem.execute_push or problem.plan_push
    nxt, info = execute(world, execute_arrays, state, action)
    go = ~trapped & ~no_action
    no_contact = jnp.where(info.contact, 0, carry.no_contact + 1)
    g_next = config.reward_fn(world, arrays, nxt, num_classes=problem.num_classes, lam=config.lam)
    is_sorted_next = sorted_state(world, arrays, nxt, num_classes=problem.num_classes, eps=problem.eps)
    step = carry.step + 1
    failure = jnp.select(
        [no_action, trapped, info.diverged, ~info.valid, is_sorted_next, no_contact > config.max_no_contact, step >= config.max_steps],
        [FailureReason.NO_VALID_ACTION, FailureReason.NO_IMPROVEMENT, FailureReason.DIVERGED,
         FailureReason.of_invalid_push(world, info),
         FailureReason.NONE, FailureReason.NO_CONTACT, FailureReason.STEP_CAP],
        FailureReason.NONE,
    ).astype(jnp.int32)
    success = go & info.valid & is_sorted_next
    ended = ~go | ~info.valid | success | (failure != FailureReason.NONE)
    i = carry.step
    executed = go & info.valid
    updated = EpisodeState(
        state=jax.tree.map(lambda a, b: jnp.where(executed, a, b), nxt, carry.state),
        key=key,
        step=jnp.where(go, step, carry.step),
        no_contact=no_contact,
        done=ended,
        success=success,
        failure=failure,
        object_poses=carry.object_poses.at[i + 1].set(jnp.where(go, nxt.object_poses, carry.state.object_poses)),
        pusher_poses=carry.pusher_poses.at[i + 1].set(jnp.where(go, nxt.pusher_pose, carry.state.pusher_pose)),
        rewards=carry.rewards.at[i + 1].set(jnp.where(go, g_next, g)),
        best_rewards=carry.best_rewards.at[i].set(out.best_reward),
        improvements=carry.improvements.at[i].set(out.improvement),
        actions=carry.actions.at[i].set(jnp.where(go, action, -1)),
        contacts=carry.contacts.at[i].set(go & info.contact),
        iterations=carry.iterations.at[i].set(out.num_iterations),
        q_values=carry.q_values.at[i].set(out.q_values),
        memory=memory,
    )
    return jax.tree.map(lambda new, old: jnp.where(carry.done, old, new), updated, carry)


PARKED_PUSHER = (1.0e3, 1.0e3, 0.0)
"""Where an ended trial's pusher waits (m, m, rad): far outside every pusher region, so that
each of its pushes is blocked (`validity.path_blocked`), which MuJoCo C, Box2D and Warp's
compaction do not simulate."""


def _parked(state: WorldState) -> WorldState:
    return state.replace(pusher_pose=jnp.asarray(PARKED_PUSHER, state.pusher_pose.dtype))


def checked_action(push_fn: PushFn, world: World, arrays: SceneArrays, state: WorldState, action: jax.Array,
                   q_values: jax.Array) -> jax.Array:
    """``action`` if it is valid in ``world`` (every action pushed once there, vmapped), else
    the valid action of the highest ``q_values`` (lowest index on ties); ``action`` itself if
    none is valid (the loop then fails as it would have). `PlannerConfig.check_action`."""
    actions = jnp.arange(world_lib.NUM_ACTIONS)
    _, info = jax.vmap(lambda a: push_fn(world, arrays, state, a))(actions)
    fallback = jnp.argmax(jnp.where(info.valid, q_values, -jnp.inf))
    return jnp.where(info.valid[action] | ~jnp.any(info.valid), action, fallback).astype(action.dtype)


def run_episode(problem: Problem, config: PlannerConfig, arrays: SceneArrays, state: WorldState, key: jax.Array,
                execute_arrays: SceneArrays | None = None, policy_params=None) -> EpisodeState:
    """A whole episode of Algorithm 1 for one trial, as one `lax.while_loop`.

    Vmap it over trials (``arrays``, ``state``, ``key`` batched; ``policy_params`` not) for a
    batch evaluation; `evaluate.run_batch` does that and shards the trials over devices.
    """
    execute_arrays = arrays if execute_arrays is None else execute_arrays
    carry = init_episode(problem, config, arrays, state, key)
    # Every pass either executes an action or ends the episode, and the step cap ends it after
    # max_steps actions: max_steps passes run any episode to its end.
    return continue_episode(problem, config, arrays, execute_arrays, carry, config.max_steps, policy_params)


def continue_episode(problem: Problem, config: PlannerConfig, arrays: SceneArrays, execute_arrays: SceneArrays,
                     carry: EpisodeState, max_actions: int, policy_params=None) -> EpisodeState:
    """At most ``max_actions`` more passes of Algorithm 1's loop from ``carry`` (fewer if it ends).

    Cutting an episode into such segments changes nothing: `episode_step` is a pure function of
    the carry (which holds the PRNG key), so ``continue_episode`` repeated until ``done`` gives
    exactly `run_episode`'s result. `evaluate.run` uses it to checkpoint trials in flight and to
    refill the lanes of finished trials with new ones.
    """
    body = functools.partial(episode_step, problem, config, arrays, execute_arrays, policy_params=policy_params)

    def cond(c):
        return ~c[0].done & (c[1] < max_actions)

    return jax.lax.while_loop(cond, lambda c: (body(c[0]), c[1] + 1), (carry, jnp.asarray(0, jnp.int32)))[0]


# ----------------------------------------------------------------------------------------
# One episode from the host, a line per action (the CLI's `solve`)


def versions() -> dict:
    """Package versions that a result depends on."""
    import importlib.metadata as md

    out = {}
    for name in ("pushsort_jax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "warp-lang", "Box2D", "numpy"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


@functools.lru_cache(maxsize=8)
def _solve_programs(problem: Problem, config: PlannerConfig):
    """`solve`'s jitted init and loop body, the scene's arrays and the policy's weights as
    arguments: another scene of the layout, or other weights, compile nothing new."""
    return jax.jit(functools.partial(init_episode, problem, config)), jax.jit(functools.partial(episode_step, problem, config))


def solve(spec, config: PlannerConfig, key: jax.Array, push_fn: PushFn | None = None,
          physics: world_lib.PhysicsConfig = world_lib.PhysicsConfig(), on_step=None,
          policy_params=None, execute_push: PushFn | None = None) -> tuple[dict, EpisodeState]:
    """Sort one scene with Algorithm 1, stepping the jitted loop body from the host.

    Returns a result dict (success, failure_reason, steps, planning_seconds_per_action,
    final_reward, ...) and the final `EpisodeState` (the trajectory for pictures).
    ``push_fn`` is the engine (default: ``engines.resolve_engine("auto")``'s) and ``execute_push``
    the one that executes the chosen push (default: the same, `Problem`); ``on_step`` is called with
    a dict per executed action.
    """
    import time

    import numpy as np

    world = world_lib.cached_world(world_lib.Layout.of(spec), physics)
    problem = Problem(world=world, num_classes=spec.num_classes, eps=spec.eps, plan_push=push_fn,
                      execute_push=execute_push)
    arrays = world_lib.scene_arrays(spec)
    state = world_lib.initial_state(spec)
    init_fn, step_fn = _solve_programs(problem, config)
    carry = init_fn(arrays, state, key)
    seconds = []
    while not bool(carry.done):
        t0 = time.perf_counter()
        carry = jax.block_until_ready(step_fn(arrays, arrays, carry, policy_params))
        seconds.append(time.perf_counter() - t0)
        i = int(carry.step)
        if on_step is not None and i > 0:
            on_step(dict(step=i, reward=float(carry.rewards[i]), best_reward=float(carry.best_rewards[i - 1]),
                         contact=bool(carry.contacts[i - 1]), action=int(carry.actions[i - 1]),
                         iterations=int(carry.iterations[i - 1]), seconds=seconds[-1]))
    steps = int(carry.step)
    # The first call compiles; report it apart from the planning time.
    planning = seconds[1:] if len(seconds) > 1 else seconds
    result = dict(
        success=bool(carry.success),
        failure_reason=FailureReason(int(carry.failure)).label,
        steps=steps,
        planning_seconds_per_action=float(np.mean(planning)) if planning else 0.0,
        first_call_seconds=seconds[0] if seconds else 0.0,
        final_reward=float(carry.rewards[steps]),
        initial_reward=float(carry.rewards[0]),
    )
    return result, carry
