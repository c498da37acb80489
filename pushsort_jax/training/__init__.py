"""Training the learned rollout policy (Sec. V-D): autoencoder, planning data, ResNet-18.

Three stages, each a library function behind ``pushsort train ...`` (`train_cli.py`):

1. `train_autoencoder`: the convolutional autoencoder f of Fig. 3 with mean-squared
   reconstruction loss, on unlabelled images of random cube scenes (paper: 120k images of
   20-30 cubes). The scenes come from `sample_image_scene`, a JAX rejection sampler of the
   same kind of scene as `scene.sample_scene` (non-overlapping cubes of 2-4 classes in a
   central square, 0-3 obstacles of at most two cube areas, the pusher beside the clump),
   drawn on the device for each batch from a fixed key per image index: no image is stored.
   With RBG keys (`KEY_IMPL`) under vmap an image also depends on its place in the batch, so
   the same batch of indices gives the same images (every validation batch in every epoch,
   and a resumed epoch, whose permutation is seeded by the epoch), while a training index
   that the shuffle puts elsewhere gives another image of the distribution. The packing
   density is drawn from ``packing`` per image, so that spread-out (partly sorted) states
   are covered too.
2. `collect`: Algorithm 1 with the uniform rollout policy pi_roll^0 on 16, 20 and 24 cubes
   with one random obstacle, ``batch_trials`` trials per vmapped `episode.run_episode`. For
   every executed transition of every solved episode it records the state before the action
   (object poses, pusher pose x_R), the trial's classes and obstacles, the root's Q(A) of
   Eq. (10) and the a-priori valid actions. It stores poses, not images: I(x) is rendered at
   training time (`render.py` is cheap next to the networks, and a 256x256x3 image is ~200x
   the bytes of a 24-cube state). Each batch becomes one shard ``n{N}_s{first}-{last}.npz``,
   written atomically (temporary file, then `os.replace`); a rerun skips the seeds that
   shards already hold, so a larger ``trials`` extends a data set.
3. `train_policy`: ResNet-18 (`policy.ResNetPolicy`) on (x_R, f(I(x))) with the encoder
   frozen, cross-entropy towards P(a_i) = Q(a_i) / sum_a Q(a). The encoder codes x~ of all
   transitions are computed once per run. The softmax runs over the a-priori valid actions
   only, as in the search, which masks the others to -inf.

Every training run writes to ``--out``: ``config.json`` (architecture and hyperparameters),
orbax checkpoints after every epoch (`policy.Checkpointer`), ``history.json`` and a plot
``loss.png`` of the loss curves. A rerun of the same command resumes after the last complete
checkpoint; a larger ``epochs`` continues training; any other difference is an error naming
the field. Presets: `PRESETS` (``tiny`` runs on a CPU in seconds and is what CI runs;
``full`` is the paper's scale, for a GPU; see training/README.md).

Modules (the runnable recipes are the repository's top-level ``training/``, not these):

* `presets`      - the stage configs and `PRESETS`
* `images`       - `sample_image_scene` and the autoencoder's images
* `loop`         - the epoch loop both trainers share (resume, checkpoint, log)
* `plots`        - the loss curves (``loss.png``)
* `autoencoder`  - stage 1, `train_autoencoder`, `load_encoder`, `autoencoder_images`
* `data`         - stage 2, `collect`, `load_transitions`
* `policy_stage` - stage 3, `train_policy`
"""

from pushsort_jax.training.autoencoder import autoencoder_images, load_encoder, train_autoencoder
from pushsort_jax.training.data import TransitionData, collect, load_transitions, shard_seeds
from pushsort_jax.training.images import image_layout, sample_image_scene, sample_images
from pushsort_jax.training.plots import plot_history
from pushsort_jax.training.policy_stage import encode_transitions, masked_cross_entropy, split_episodes, train_policy
from pushsort_jax.training.presets import (
    KEY_IMPL,
    PRESETS,
    SEED_OFFSET,
    AutoencoderTrainConfig,
    CollectConfig,
    ImageDistribution,
    PolicyTrainConfig,
    Preset,
)

__all__ = [
    "KEY_IMPL",
    "PRESETS",
    "SEED_OFFSET",
    "AutoencoderTrainConfig",
    "CollectConfig",
    "ImageDistribution",
    "PolicyTrainConfig",
    "Preset",
    "TransitionData",
    "autoencoder_images",
    "collect",
    "encode_transitions",
    "image_layout",
    "load_encoder",
    "load_transitions",
    "masked_cross_entropy",
    "plot_history",
    "sample_image_scene",
    "sample_images",
    "shard_seeds",
    "split_episodes",
    "train_autoencoder",
    "train_policy",
]
