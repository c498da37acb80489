"""Stage 1: the autoencoder f of Fig. 3, trained with MSE reconstruction loss."""

from __future__ import annotations

import dataclasses
import functools
import sys
import types

import jax
import jax.numpy as jnp
import numpy as np
import optax

from pushsort_jax import policy as policy_lib
from pushsort_jax import render as render_lib
from pushsort_jax.policy import AutoencoderConfig, CheckpointError, Checkpointer
from pushsort_jax.pytree import check_positive, pad_batch
from pushsort_jax.training.images import sample_images
from pushsort_jax.training.loop import _epoch_loop, _log, _progress
from pushsort_jax.training.presets import _RESUMABLE, KEY_IMPL, AutoencoderTrainConfig, _identity


@functools.lru_cache(maxsize=4)
def _autoencoder_program(config: AutoencoderTrainConfig):
    """The jitted functions of an autoencoder run (cached: a resumed run in the same process,
    e.g. a test, reuses the compiled programs). ``config.epochs`` is not used."""
    model = policy_lib.Autoencoder(config.model)
    tx = optax.adam(config.learning_rate)
    root = jax.random.key(config.seed, impl=KEY_IMPL)
    init_key, data_key = jax.random.fold_in(root, 0), jax.random.fold_in(root, 1)

    def loss_fn(params, images):
        recon, _ = model.apply({"params": params}, images)
        return jnp.mean((recon - images) ** 2)

    def train_step(state, images):
        loss, grads = jax.value_and_grad(loss_fn)(state["params"], images)
        updates, opt_state = tx.update(grads, state["opt_state"], state["params"])
        return dict(params=optax.apply_updates(state["params"], updates), opt_state=opt_state), loss

    floor = jnp.asarray(render_lib.FLOOR_COLOR)

    def val_step(params, images):
        return loss_fn(params, images), jnp.mean((images - floor) ** 2)

    init = jax.jit(lambda: policy_lib.init_autoencoder(config.model, init_key))
    # One compiled image generator serves training and validation batches.
    image_batch = jax.jit(functools.partial(sample_images, config, data_key))
    return types.SimpleNamespace(tx=tx, init=init, image_batch=image_batch, train_step=jax.jit(train_step),
                                 val_step=jax.jit(val_step))


def autoencoder_images(config: AutoencoderTrainConfig, indices) -> jax.Array:
    """Images ``[len(indices), S, S, 3]`` of the autoencoder's data set for ``indices``, drawn
    by the run's own compiled generator (`train_autoencoder`'s, cached per config): in the
    process of a run, this compiles nothing new. Drawn in batches of ``config.batch_size``,
    the last one padded. (With RBG keys an image depends on its place in the batch too, so
    these are images of the distribution, not necessarily the run's image ``i``.)"""
    program = _autoencoder_program(dataclasses.replace(config, epochs=1))
    indices = np.asarray(indices)
    size = config.batch_size
    batches = [pad_batch(indices[s:s + size], size) for s in range(0, len(indices), size)]
    return jnp.concatenate([program.image_batch(jnp.asarray(b)) for b in batches])[: len(indices)]


def train_autoencoder(config: AutoencoderTrainConfig, out: str, time_budget: float | None = None) -> dict:
    """Train f (Fig. 3) with MSE reconstruction loss; resumable. Returns `_epoch_loop`'s summary.

    Each epoch runs ``num_images // batch_size`` Adam steps over a fresh permutation of the
    image indices, then the validation MSE over ``val_images`` held-out images. The first
    line also reports the validation MSE of a blank-floor image (the trivial baseline).
    """
    check_positive(config, "num_images", "val_images", "batch_size", "epochs", integer=True)
    check_positive(config, "learning_rate")
    if config.num_images < config.batch_size:
        raise ValueError(f"num_images: must be at least batch_size ({config.batch_size}), got {config.num_images}")
    store = Checkpointer(out, "autoencoder", dict(model=policy_lib.config_to_dict(config.model),
                                                  train=_identity(config, _RESUMABLE + ("model",))))
    if store.exists():
        store.check_config()  # before compiling anything
    program = _autoencoder_program(dataclasses.replace(config, epochs=1))
    params = program.init()
    state = dict(params=params, opt_state=program.tx.init(params))
    image_batch, train_step, val_step = program.image_batch, program.train_step, program.val_step

    steps = config.num_images // config.batch_size
    val_batches = [np.arange(config.num_images + s, config.num_images + min(s + config.batch_size, config.val_images))
                   for s in range(0, config.val_images, config.batch_size)]
    # Equal-sized validation batches: the last one wraps around (weights keep the mean exact).
    val_weights = [len(b) for b in val_batches]
    val_batches = [np.resize(b, config.batch_size) for b in val_batches]

    def run_epoch(epoch, state):
        order = np.random.default_rng([config.seed, epoch]).permutation(config.num_images)
        losses = []
        for s in range(steps):
            state, loss = train_step(state, image_batch(jnp.asarray(order[s * config.batch_size:(s + 1) * config.batch_size])))
            losses.append(loss)
            if sys.stdout.isatty():
                _progress(epoch, config.epochs, s + 1, steps, float(loss))
        val, blank = 0.0, 0.0
        for batch, weight in zip(val_batches, val_weights):
            v, b = val_step(state["params"], image_batch(jnp.asarray(batch)))
            val, blank = val + float(v) * weight, blank + float(b) * weight
        return state, dict(train_loss=float(jnp.mean(jnp.stack(losses))), val_loss=val / config.val_images,
                           baseline_val_loss=blank / config.val_images)

    _log(f"autoencoder: {config.num_images} images of {config.images.objects[0]}-{config.images.objects[1]} cubes, "
         f"{config.model.image_size}x{config.model.image_size} -> {config.model.latent_size}x{config.model.latent_size}"
         f"x{config.model.latent_channels}, {policy_lib.count_parameters(params)} parameters, "
         f"device {jax.devices()[0].platform}")
    return _epoch_loop(store, state, config.epochs, run_epoch, "autoencoder: reconstruction MSE", time_budget)


def load_encoder(path: str, expect: AutoencoderConfig | None = None) -> tuple[AutoencoderConfig, dict]:
    """``(config, encoder params)`` of an autoencoder run directory; `CheckpointError` naming
    ``config.json`` and the field if ``expect`` differs (e.g. the image size)."""
    store = Checkpointer(path, "autoencoder")
    stored = store.read_config()
    try:
        config = policy_lib.autoencoder_config_from_dict(stored["model"])
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"{store.config_path}: not a valid autoencoder config ({err})") from None
    if expect is not None:
        mismatches = policy_lib.config_mismatches(policy_lib.config_to_dict(expect), policy_lib.config_to_dict(config))
        if mismatches:
            raise CheckpointError(f"{store.config_path}: mismatched checkpoint: " + "; ".join(mismatches))
    target = dict(params=jax.eval_shape(functools.partial(policy_lib.init_autoencoder, config), jax.random.key(0)))
    try:
        state, _ = store.restore(target, only=("params",))
    finally:
        store.close()
    return config, state["params"]["encoder"]
