"""How much of the policy's target transfers between episodes of a data set (Sec. V-D).

The policy learns P(a) = Q(a) / sum Q (Eq. 10's root exploitation terms) from (x_R, f(I(x))).
Its cross-entropy on held-out states lies between two yardsticks: the uniform policy over the
valid actions (ln |V|, what a policy that learned nothing scores) and the targets' own entropy
(the least any policy scores). This study fits the simplest policy there is, logits linear in
the frozen encoder's features and x_R's (standardised), on all episodes but a few and scores the
held-out episodes, whole, as `training.policy_stage.split_episodes` holds them out. If even the
training states are fitted to the floor while the held-out ones stay at or above the uniform
policy's, what the targets share across episodes is too little for the data set's size to show,
and a larger network (ResNet-18) has no more to go on.

Per L2 weight (``--l2``): the mean over ``--folds`` random folds of the training and held-out
cross-entropy, and of the held-out uniform and floor figures, and the held-out agreement (the
probe's favourite is one of Q's best) against a random valid action's.

    python studies/policy_data/linear_probe.py --data results/policy_data --encoder runs/ae --json studies/policy_data/linear_probe_cpu.json
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np
import optax

from pushsort_jax import policy as policy_lib
from pushsort_jax.reports import device_name, write_json
from pushsort_jax.training import PRESETS
from pushsort_jax.training.autoencoder import load_encoder
from pushsort_jax.training.data import load_transitions
from pushsort_jax.training.policy_stage import encode_transitions, masked_cross_entropy


def features(data, encoder_dir: str, preset: str = "full") -> np.ndarray:
    """``[T, F]``: each state's f(I(x)) flattened, then x_R's pose features, standardised per column."""
    config = PRESETS[preset].policy.model
    _, encoder = load_encoder(encoder_dir, expect=config.autoencoder)
    latents = encode_transitions(config, encoder, data)
    poses = np.asarray(policy_lib.pose_features(jnp.asarray(data.pusher_pose), data.workspace))
    x = np.concatenate([latents.reshape(len(latents), -1), poses], axis=1).astype(np.float32)
    return (x - x.mean(0)) / (x.std(0) + 1e-6)


def entropy(targets: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``[T]`` entropy of each target distribution (the least cross-entropy any policy reaches)."""
    safe = np.where(targets > 0, targets, 1.0)
    return -np.sum(np.where(valid & (targets > 0), targets * np.log(safe), 0.0), axis=-1)


def fit_linear(x: np.ndarray, targets: np.ndarray, valid: np.ndarray, l2: float, steps: int, lr: float):
    """Full-batch Adam on the masked cross-entropy plus ``l2 * |W|^2``: ``(W [F, A], b [A])``."""
    x, targets, valid = jnp.asarray(x), jnp.asarray(targets), jnp.asarray(valid)

    def loss(p):
        return masked_cross_entropy(x @ p[0] + p[1], targets, valid).mean() + l2 * jnp.sum(p[0] ** 2)

    tx = optax.adam(lr)
    params = (jnp.zeros((x.shape[1], targets.shape[1])), jnp.zeros(targets.shape[1]))

    @jax.jit
    def step(p, s):
        updates, s = tx.update(jax.grad(loss)(p), s, p)
        return optax.apply_updates(p, updates), s

    state = tx.init(params)
    for _ in range(steps):
        params, state = step(params, state)
    return params


def score(params, x, targets, valid) -> dict:
    logits = jnp.asarray(x) @ params[0] + params[1]
    ce = np.asarray(masked_cross_entropy(logits, jnp.asarray(targets), jnp.asarray(valid)))
    masked = np.where(valid, np.asarray(logits), -np.inf)
    chosen = np.take_along_axis(targets, np.argmax(masked, -1)[:, None], -1)[:, 0]
    best = valid & (targets >= targets.max(-1, keepdims=True) - 1e-6)
    return dict(ce=float(ce.mean()), uniform=float(np.log(valid.sum(-1)).mean()), floor=float(entropy(targets, valid).mean()),
                agreement=float((chosen >= targets.max(-1) - 1e-6).mean()), chance=float((best.sum(-1) / valid.sum(-1)).mean()))


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="a directory written by `pushsort train collect`")
    p.add_argument("--encoder", required=True, help="a directory written by `pushsort train autoencoder`")
    p.add_argument("--preset", default="full", choices=("tiny", "full"), help="the encoder's architecture")
    p.add_argument("--folds", type=int, default=5)
    p.add_argument("--holdout", type=int, default=4, help="episodes held out per fold")
    p.add_argument("--l2", type=float, nargs="+", default=[1e-4, 1e-3, 1e-2])
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    data = load_transitions(args.data)
    episodes = np.unique(data.episode)
    if not 1 <= args.holdout < len(episodes):
        p.error(f"--holdout: must be at least 1 and below the data set's {len(episodes)} episodes, got {args.holdout}")
    x, targets, valid = features(data, args.encoder, args.preset), data.targets(), data.valid_mask
    print(f"{len(data)} transitions of {len(episodes)} episodes, {x.shape[1]} features; device {device_name()}")
    rng = np.random.default_rng(args.seed)
    folds = [set(rng.choice(episodes, args.holdout, replace=False).tolist()) for _ in range(args.folds)]
    rows = []
    for l2 in args.l2:
        train, held = [], []
        for held_out in folds:
            is_val = np.isin(data.episode, list(held_out))
            params = fit_linear(x[~is_val], targets[~is_val], valid[~is_val], l2, args.steps, args.lr)
            train.append(score(params, x[~is_val], targets[~is_val], valid[~is_val]))
            held.append(score(params, x[is_val], targets[is_val], valid[is_val]))
        mean = lambda rows, k: float(np.mean([r[k] for r in rows]))  # noqa: E731
        row = dict(l2=l2, train_ce=mean(train, "ce"), train_uniform=mean(train, "uniform"), train_floor=mean(train, "floor"),
                   val_ce=mean(held, "ce"), val_uniform=mean(held, "uniform"), val_floor=mean(held, "floor"),
                   val_agreement=mean(held, "agreement"), val_chance=mean(held, "chance"))
        rows.append(row)
        print(f"l2 {l2:g}: train CE {row['train_ce']:.4f} (uniform {row['train_uniform']:.4f}, floor {row['train_floor']:.4f})  "
              f"held-out CE {row['val_ce']:.4f} (uniform {row['val_uniform']:.4f}, floor {row['val_floor']:.4f})  "
              f"agreement {row['val_agreement']:.3f} (chance {row['val_chance']:.3f})")
    out = dict(device=device_name(), transitions=len(data), episodes=int(len(episodes)), features=int(x.shape[1]),
               args=vars(args), rows=rows)
    if args.json:
        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
