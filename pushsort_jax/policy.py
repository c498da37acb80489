"""The learned rollout policy pi_roll of Sec. V-D in the planner, loaded and exported.

Pipeline of one state x (Fig. 3, Fig. 4)::

    I(x) = render(x)                 f32[256, 256, 3]   (`render.py`)
    x~   = f(I(x))                   f32[32, 32, 3] in [0, 1], f = the autoencoder's encoder
    P    = softmax(ResNet-18(x~, x_R))   over the 10 actions

* In the planner (`LearnedRollout`, `learned_rollout`) the policy is a
  `episode.RolloutPolicyFn`: for ONE state it renders, encodes and runs the ResNet in
  inference mode (batch norm with running averages), so the search's vmap over the K
  rollouts of a wave, and the vmap over trials on top, batch the networks with no
  cross-example coupling.
* Exported policies (`export_policy`, ``pushsort train export``): ONE msgpack file of the
  weights a planner needs (`PolicyParams`, no optimiser state) in float16 (the default),
  bfloat16 or float32, with the architecture and a format version; `load_policy` reads it back as
  float32 with the same checks. A shipped policy is such a file in the package
  (`SHIPPED_POLICIES`: ``"learned"`` is ``pushsort_jax/policies/learned.msgpack``), so
  ``load_policy("learned")``, ``pushsort solve --policy learned`` and
  ``Method(..., policy="learned")`` find it in an installed wheel. This version ships one,
  trained on the policy data of results/policy_data (training/README.md says how well it
  does); where a package holds no file, `no_shipped_policy_message` says how to make one.

The networks are `networks` (`Encoder`, `ResNetPolicy`, `PolicyParams`, ...) and the training
run's checkpoints `checkpoints` (`Checkpointer`); their names are re-exported here.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import json
import os

import flax.serialization
import flax.traverse_util
import jax
import jax.numpy as jnp
import numpy as np

from pushsort_jax import files
from pushsort_jax import mcts as mcts_lib
from pushsort_jax import world as world_lib
from pushsort_jax.checkpoints import (  # noqa: F401 - re-exported: users import them from here
    CHECKPOINT_FORMAT, CheckpointError, Checkpointer, _check_config, _fill, _flat, _is_empty, _load_run,
    _parse_config, config_mismatches, policy_checkpoint_target,
)
from pushsort_jax.networks import (  # noqa: F401 - re-exported: users import them from here
    Autoencoder, AutoencoderConfig, BATCH_NORM_MOMENTUM, BasicBlock, Decoder, Encoder, POLICY_PARTS,
    POSE_FEATURES, PolicyConfig, PolicyParams, ResNetPolicy, STEMS, _cifar_stem, _imagenet_stem,
    abstract_policy_params, autoencoder_config_from_dict, config_to_dict, count_parameters, encode,
    init_autoencoder, init_policy_network, network_logits, policy_config_from_dict, pose_features,
    state_logits,
)
from pushsort_jax.policies import SHIPPED_POLICIES
from pushsort_jax.world import SceneArrays, World, WorldState

# ----------------------------------------------------------------------------------------
# The policy in the planner


@dataclasses.dataclass(frozen=True)
class LearnedRollout:
    """The `episode.RolloutPolicyFn` of the learned policy; frozen, so a static config field.

    ``LearnedRollout(config)(params, world, arrays)`` is the `mcts.RolloutPolicy` of one
    trial. Use it as ``PlannerConfig(rollout_policy=LearnedRollout(config))`` and pass the
    `PolicyParams` as ``policy_params``; `load_policy` returns both.
    """

    config: PolicyConfig = PolicyConfig()

    def __call__(self, params: PolicyParams, world: World, arrays: SceneArrays) -> mcts_lib.RolloutPolicy:
        if params is None:
            raise ValueError("policy_params: the learned rollout policy needs its weights (see policy.load_policy)")
        if world.layout.shapes and self.config.num_actions != world_lib.NUM_ACTIONS:
            raise ValueError(f"num_actions: the policy has {self.config.num_actions} outputs, the world "
                             f"{world_lib.NUM_ACTIONS} actions")

        def rollout_policy(key: jax.Array, state: WorldState, valid_mask: jax.Array) -> jax.Array:
            del key, valid_mask  # deterministic network; the search masks invalid actions
            return state_logits(self.config, params, world.layout, arrays, state)

        return rollout_policy


learned_rollout = LearnedRollout()
"""``learned_rollout(params, world, arrays)``: the paper-sized learned pi_roll (256 -> 32, ResNet-18)."""


def best_valid_action(rollout_policy: mcts_lib.RolloutPolicy, key: jax.Array, state, valid_mask: jax.Array) -> jax.Array:
    """``i32[]`` argmax of a rollout policy's logits over the valid actions; -1 if none is valid.

    For ONE state; ties go to the lowest index (the Greedy-policy baseline of Sec. VI-C,
    `baselines.GreedyPolicy`, breaks them at random). Not `mcts.greedy_action`, the search's a*.
    """
    logits = rollout_policy(key, state, valid_mask)
    best = jnp.argmax(jnp.where(valid_mask, logits, -jnp.inf)).astype(jnp.int32)
    return jnp.where(jnp.any(valid_mask), best, -1)


def greedy_policy_action(params: PolicyParams, world: World, arrays: SceneArrays, state: WorldState,
                         config: PolicyConfig = PolicyConfig()) -> jax.Array:
    """``i32[]`` the learned policy's most probable action among the a-priori valid ones."""
    policy = LearnedRollout(config)(params, world, arrays)
    return best_valid_action(policy, jax.random.key(0), state, world_lib.action_mask(world, arrays, state))


def load_policy(name_or_path: str | os.PathLike,
                expect: PolicyConfig | None = None) -> tuple[LearnedRollout, PolicyParams]:
    """Load a learned rollout policy pi_roll (Sec. V-D) by shipped name, exported file or run directory.

    ``name_or_path`` is one of (`resolve_policy`):

    * a shipped name, ``"learned"``: the package's ``pushsort_jax/policies/learned.msgpack``
      (`SHIPPED_POLICIES`). Where a package holds no such file (a checkout that removed
      it), a `CheckpointError` says so and gives the commands that train and export one;
    * a file written by `export_policy` (``pushsort train export``), whatever its storage
      dtype: the weights come back as float32, the dtype the networks compute in;
    * a training run directory (``pushsort train policy --out PATH``): its last checkpoint.

    Returns ``(rollout_policy, params)``: use them as ``PlannerConfig(rollout_policy=...)``
    and ``run_episode(..., policy_params=params)``. ``expect``, if given, is the architecture
    the caller needs (image size, action count, ...); any difference is a `CheckpointError`
    naming the file and the field. The action count is always checked against the world's
    `world.NUM_ACTIONS`, and every array's shape against the stored architecture.
    """
    config, params, _ = _read_policy(name_or_path, expect)
    return LearnedRollout(config), params


# ----------------------------------------------------------------------------------------
# Exported and shipped policies


EXPORT_FORMAT = 1
"""Version of the file layout written by `export_policy`; `load_policy` reads this one only."""

EXPORT_KIND = "pushsort_jax policy"
"""The ``kind`` field of an exported file, so that another msgpack file is named as such."""

EXPORT_DTYPES = {"float32": np.dtype(np.float32), "bfloat16": np.dtype(jnp.bfloat16), "float16": np.dtype(np.float16)}
SHIPPED_PACKAGE = "pushsort_jax.policies"
"""Where shipped policies live; its `SHIPPED_POLICIES` maps names `load_policy` resolves to its files."""


def shipped_policy_dir() -> str:
    """The directory of the installed `SHIPPED_PACKAGE`, where shipped policies live."""
    return os.fspath(importlib.resources.files(SHIPPED_PACKAGE))


def no_shipped_policy_message(name: str, path: str) -> str:
    """Why ``name`` cannot be loaded, and the commands that would make it loadable."""
    import pushsort_jax

    source_path = f"pushsort_jax/policies/{SHIPPED_POLICIES[name]}"
    return (f"{name!r}: no trained policy ships with pushsort_jax {pushsort_jax.__version__} (there is no {path}). "
            f"Train one (the paper's scale: hours on a GPU host, see training/README.md) with "
            f"`pushsort train all --preset full --out runs/full`, then plan with the run directory "
            f"(--policy runs/full/policy) or export it into the package, from the repository root: "
            f"`pushsort train export --run runs/full/policy --out {source_path}`")


def resolve_policy(name_or_path: str | os.PathLike) -> tuple[str, str]:
    """``(kind, path)`` of what `load_policy` would read: kind ``"file"`` (an exported or
    shipped file) or ``"run"`` (a training run directory). Reads nothing but the file system's
    entries, so callers check a policy before they compile a planner.

    A shipped name wins over a directory of the same name in the working directory, so that
    ``"learned"`` in a config means the same weights wherever it runs (say ``./learned`` for
    the directory). Raises `CheckpointError` if nothing of the name exists.
    """
    name = os.fspath(name_or_path)
    if name in SHIPPED_POLICIES:
        path = os.path.join(shipped_policy_dir(), SHIPPED_POLICIES[name])
        if not os.path.isfile(path):
            raise CheckpointError(no_shipped_policy_message(name, path))
        return "file", path
    if os.path.isdir(name):
        return "run", name
    if os.path.isfile(name):
        return "file", name
    raise CheckpointError(f"{name}: no such checkpoint directory, exported policy file or shipped policy "
                          f"name ({', '.join(sorted(SHIPPED_POLICIES))})")


def _read_policy(name_or_path, expect: PolicyConfig | None) -> tuple[PolicyConfig, PolicyParams, dict]:
    kind, path = resolve_policy(name_or_path)
    return _POLICY_READERS[kind](path, expect)


def _load_file(path: str, expect: PolicyConfig | None) -> tuple[PolicyConfig, PolicyParams, dict]:
    """An exported file: its config, its weights as float32, and the ``source`` it records."""
    try:
        with open(path, "rb") as f:
            stored = flax.serialization.msgpack_restore(f.read())
    except Exception as err:  # msgpack raises several types for damaged bytes
        raise CheckpointError(f"{path}: unreadable or truncated policy file ({type(err).__name__})") from None
    if not isinstance(stored, dict) or stored.get("kind") != EXPORT_KIND:
        raise CheckpointError(f"{path}: not a policy file (policy.export_policy, `pushsort train export`)")
    if stored.get("format") != EXPORT_FORMAT:
        raise CheckpointError(f"{path}: format {stored.get('format')!r}, this code reads {EXPORT_FORMAT}")
    dtype = stored.get("dtype")
    if dtype not in EXPORT_DTYPES:
        raise CheckpointError(f"{path}: dtype {dtype!r}, expected one of {sorted(EXPORT_DTYPES)}")
    config = _parse_config(path, stored.get("config"))
    _check_config(path, config, expect)
    params = stored.get("params")
    if not isinstance(params, dict):
        raise CheckpointError(f"{path}: holds no params")
    arrays = flax.traverse_util.flatten_dict(params, sep="/")
    for name, value in arrays.items():
        if not isinstance(value, np.ndarray) or value.dtype != EXPORT_DTYPES[dtype]:
            found = value.dtype if isinstance(value, np.ndarray) else type(value).__name__
            raise CheckpointError(f"{path}: array {name} is {found}, the file says {dtype}")
    # The target is float32: every stored dtype widens to it exactly.
    state = _fill(path, policy_checkpoint_target(config), arrays, only=POLICY_PARTS)
    extra = sorted(set(params) - set(POLICY_PARTS))
    if extra:
        raise CheckpointError(f"{path}: unexpected parts {extra}, a policy file holds {list(POLICY_PARTS)}")
    return config, PolicyParams(**{part: state[part] for part in POLICY_PARTS}), stored.get("source") or {}


_POLICY_READERS = {"run": _load_run, "file": _load_file}


def _rounded(name: str, value, dtype: np.dtype) -> np.ndarray:
    """``value`` in the storage ``dtype``; ValueError naming the array where that is not finite."""
    value = np.asarray(value, np.float32)
    if not np.isfinite(value).all():
        raise ValueError(f"policy: array {name} holds NaN or inf (a diverged run?); nothing exported")
    with np.errstate(over="ignore"):  # detected next, with the array's name
        stored = value.astype(dtype)
    if not np.isfinite(stored.astype(np.float32)).all():  # float16 stops at 65504
        raise ValueError(f"dtype: array {name} reaches {np.abs(value).max():.4g}, beyond {dtype.name}; "
                         "export as bfloat16 or float32")
    return stored


def export_policy(policy, path: str, dtype: str = "float16", source: dict | None = None) -> dict:
    """Write a learned rollout policy's weights to ONE file, the form in which a policy ships (Sec. V-D).

    The file (flax msgpack: arrays and plain values, no pickle) holds the encoder f, the
    ResNet's params and its batch-norm statistics (`PolicyParams`), all in ``dtype``, and
    beside them the architecture (`PolicyConfig`: image size, action count, widths, blocks,
    stem), the `EXPORT_FORMAT` and where the weights came from. A run's optimiser state is
    not read: it is needed to resume training only (twice the weights for Adam).

    Args:
      policy: what `load_policy` takes (a run directory, an exported file, a shipped name),
        or the ``(LearnedRollout, PolicyParams)`` pair it returns.
      path: the file to write (atomically); ``.msgpack`` by convention, and
        ``pushsort_jax/policies/learned.msgpack`` of a source checkout to ship it as ``"learned"``.
      dtype: ``"float16"`` (half of float32's bytes; at most 65504: a larger weight is a
        ValueError naming the array), ``"bfloat16"`` (the same bytes with float32's range,
        3 fewer mantissa bits) or ``"float32"`` (lossless). float16 is the default: on the
        paper-sized network its logits moved 10x less than bfloat16's (max 0.018 against
        0.18; argmax 64 of 64 states against 63; studies/policy_export/policy_export.py).
      source: where the weights came from, for a ``(LearnedRollout, PolicyParams)`` pair (a run
        or a file records its own), stored in the file and returned by `load_policy`'s readers.

    Returns ``dict(path, dtype, bytes, parameters, config, source)``.
    """
    if dtype not in EXPORT_DTYPES:
        raise ValueError(f"dtype: expected one of {', '.join(EXPORT_DTYPES)}, got {dtype!r}")
    if isinstance(policy, tuple):
        rollout, params = policy
        if not isinstance(rollout, LearnedRollout) or not isinstance(params, PolicyParams):
            raise ValueError("policy: expected load_policy's (LearnedRollout, PolicyParams) pair, a path or a name")
        config, source = rollout.config, dict(source or {})
    else:
        if source is not None:
            raise ValueError("source: only for a (LearnedRollout, PolicyParams) pair; a run or a file records its own")
        config, params, source = _read_policy(policy, None)
    weights = _flat({part: getattr(params, part) for part in POLICY_PARTS})
    if isinstance(policy, tuple):  # the same checks a load makes, so that a file never disagrees with its config
        _fill("policy", policy_checkpoint_target(config), weights)
    storage = EXPORT_DTYPES[dtype]
    arrays = {name: _rounded(name, value, storage) for name, value in weights.items() if not _is_empty(value)}
    import pushsort_jax

    payload = dict(kind=EXPORT_KIND, format=EXPORT_FORMAT, dtype=dtype, config=config_to_dict(config),
                   version=pushsort_jax.__version__, source=json.loads(json.dumps(source)),
                   params=flax.traverse_util.unflatten_dict(arrays, sep="/"))
    directory = os.path.dirname(os.path.abspath(path))
    files.make_dir(directory, field="path")
    with files.atomic_open(path, "wb") as f:
        f.write(flax.serialization.msgpack_serialize(payload))
    return dict(path=path, dtype=dtype, bytes=os.path.getsize(path), parameters=count_parameters(list(arrays.values())),
                config=payload["config"], source=payload["source"])
