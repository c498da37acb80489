"""Size and precision of an exported learned rollout policy (Sec. V-D: encoder 256 -> 32, ResNet-18, 10 actions).

For the paper-sized `policy.PolicyConfig()` it reports the parameter count, the size of the
one file `policy.export_policy` writes at float32, bfloat16 and float16, and, for each
reduced dtype, how far the logits of the reloaded (float32 again) weights move from the
float32 ones on a batch of rendered states: ``state_logits`` (render I(x) -> encode -> ResNet),
vmapped, as the planner runs it. Figures: max and mean |logit difference|, max |probability
difference| of the softmax, and the argmax agreement.

With ``--policy FILE`` the weights are a trained policy's float32 file (a training run's
``best.msgpack``), the one whose float16 export ships. Without it they are freshly
initialised, with two changes that make them exercise what a trained network would
(rounding is measured, not learning):

* the last batch-norm scale of every residual block, zero at initialisation (every block
  starts as the identity), is set to one, so that the residual branches contribute;
* the running statistics are the batch's own (one training-mode pass, solved for the batch
  statistic), so that activations are normalised as in a trained network instead of passing
  through the initial mean 0 / variance 1 unchanged, layer after layer.

    python studies/policy_export/policy_export.py --json /tmp/policy_export_cpu.json
    python studies/policy_export/policy_export.py --policy runs/pol/best.msgpack --json /tmp/trained.json
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

import pushsort_jax as P
from pushsort_jax import policy as Pl
from pushsort_jax import render as R
from pushsort_jax import scene as S
from pushsort_jax.pytree import stack
from pushsort_jax.training import KEY_IMPL

from pushsort_jax.reports import device_name, write_json


def calibrated_params(config: Pl.PolicyConfig, params: Pl.PolicyParams, latents, poses) -> Pl.PolicyParams:
    """``params`` with every block's residual scale one and batch statistics of (latents, poses)."""
    network = jax.tree_util.tree_map_with_path(  # on the host: which scales are zero is a property of the values
        lambda path, x: jnp.ones_like(x) if "scale" in jax.tree_util.keystr(path) and not np.any(x) else x,
        params.network)
    train_pass = jax.jit(lambda prm, stats, x, q: Pl.ResNetPolicy(config).apply(
        {"params": prm, "batch_stats": stats}, x, q, train=True, mutable=["batch_stats"])[1])
    updated = train_pass(network, params.batch_stats, latents, poses)
    m = Pl.BATCH_NORM_MOMENTUM
    # running' = m * running + (1 - m) * batch, solved for the batch statistic.
    stats = jax.tree.map(lambda new, old: (new - m * old) / (1 - m), updated["batch_stats"], params.batch_stats)
    return params.replace(network=network, batch_stats=stats)


def rendered_batch(objects: int, scenes: int, states_per_scene: int):
    """``(layout, arrays [B], states [B])``: ``scenes`` random scenes of one layout, displaced copies of each."""
    dist = S.SceneDistribution(num_objects=objects, num_classes=2, num_obstacles=1)
    specs = [S.sample_scene(dist, seed=s) for s in range(scenes)]
    layout = P.world.Layout.of(specs[0])
    assert all(P.world.Layout.of(s) == layout for s in specs), "one layout: cubes only"
    rng = np.random.default_rng(0)
    arrays, states = [], []
    for spec in specs:
        for _ in range(states_per_scene):
            poses = spec.object_poses + rng.normal(0, [0.01, 0.01, 0.3], spec.object_poses.shape)
            pusher = np.asarray(spec.pusher.pose) + rng.normal(0, [0.02, 0.02, 1.0], 3)
            arrays.append(P.scene_arrays(spec))
            states.append(P.WorldState(object_poses=jnp.asarray(poses, jnp.float32),
                                       pusher_pose=jnp.asarray(pusher, jnp.float32)))
    return layout, stack(arrays), stack(states)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", type=int, default=20, help="cubes per scene (default 20, Table I)")
    p.add_argument("--scenes", type=int, default=8, help="random scenes (default 8)")
    p.add_argument("--states", type=int, default=8, help="displaced states per scene (default 8)")
    p.add_argument("--seed", type=int, default=0, help="weight initialisation seed (default 0)")
    p.add_argument("--policy", default=None, help="a trained policy's float32 file (default: fresh weights)")
    p.add_argument("--json", default=None, help="also write the figures here")
    args = p.parse_args()
    for flag in ("objects", "scenes", "states"):
        if getattr(args, flag) < 1:
            p.error(f"--{flag} must be at least 1, got {getattr(args, flag)}")
    if args.scenes * args.states < 16:  # 2 states gave |dlogit| ~1e3 at every reduced dtype
        p.error(f"--scenes x --states must be at least 16 (the batch-norm statistics are this batch's), "
                f"got {args.scenes * args.states}")
    device = device_name()
    config = Pl.PolicyConfig()
    layout, arrays, states = rendered_batch(args.objects, args.scenes, args.states)
    batch = args.scenes * args.states
    if args.policy:
        _, params = Pl.load_policy(args.policy, expect=config)
        weights = f"trained: {args.policy}"
    else:
        key = jax.random.key(args.seed, impl=KEY_IMPL)  # as training initialises (XLA:CPU compiles threefry slowly)
        network, stats = jax.jit(Pl.init_policy_network, static_argnums=0)(config, key)
        encoder = jax.jit(Pl.init_autoencoder, static_argnums=0)(config.autoencoder, key)["encoder"]
        params = Pl.PolicyParams(encoder=encoder, network=network, batch_stats=stats)
        images = jax.jit(jax.vmap(lambda a, s: R.render_layout(layout, a, s, config.image_size)))(arrays, states)
        latents = jax.jit(lambda e, x: Pl.encode(config.autoencoder, e, x))(params.encoder, images)
        poses = Pl.pose_features(states.pusher_pose, layout.workspace)
        params = calibrated_params(config, params, latents, poses)
        weights = "fresh initialisation, residual scales one, batch-norm statistics of the batch"
    # One program for every dtype: the loaded weights are float32 whatever the file stores.
    logits_fn = jax.jit(jax.vmap(lambda prm, a, s: Pl.state_logits(config, prm, layout, a, s), in_axes=(None, 0, 0)))

    counts = dict(total=Pl.count_parameters(params), network=Pl.count_parameters(params.network),
                  encoder=Pl.count_parameters(params.encoder), batch_norm_statistics=Pl.count_parameters(params.batch_stats))
    print(f"device: {device}   jax {jax.__version__}   paper-sized PolicyConfig(): image {config.image_size}, "
          f"code {config.autoencoder.latent_size}x{config.autoencoder.latent_size}x{config.autoencoder.latent_channels}, "
          f"ResNet stages {config.stage_sizes} width {config.width}, {config.num_actions} actions")
    print(f"parameters: {counts['total']:,} in the file (ResNet {counts['network']:,}, encoder {counts['encoder']:,}, "
          f"batch-norm statistics {counts['batch_norm_statistics']:,}); no optimiser state")
    reference = np.asarray(logits_fn(params, arrays, states))
    top2 = np.sort(reference, axis=-1)[:, -2:]
    print(f"batch: {batch} rendered states ({args.scenes} scenes of {args.objects} cubes and 1 obstacle, "
          f"{args.states} displaced states each); float32 logits: std {reference.std():.3f}, max |logit| "
          f"{np.abs(reference).max():.3f}, smallest top-1/top-2 gap {np.min(top2[:, 1] - top2[:, 0]):.2e}")
    probs = jax.nn.softmax(reference, axis=-1)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for dtype in Pl.EXPORT_DTYPES:
            path = os.path.join(tmp, f"learned_{dtype}.msgpack")
            t0 = time.perf_counter()
            info = Pl.export_policy((Pl.LearnedRollout(config), params), path, dtype=dtype)
            t1 = time.perf_counter()
            rollout, loaded = Pl.load_policy(path, expect=config)
            t2 = time.perf_counter()
            logits = np.asarray(logits_fn(loaded, arrays, states))
            diff = np.abs(logits - reference)
            row = dict(dtype=dtype, file_bytes=info["bytes"], parameter_bytes=counts["total"] * Pl.EXPORT_DTYPES[dtype].itemsize,
                       max_abs_logit_diff=float(diff.max()), mean_abs_logit_diff=float(diff.mean()),
                       max_abs_prob_diff=float(np.abs(jax.nn.softmax(logits, axis=-1) - probs).max()),
                       argmax_agreement=float(np.mean(logits.argmax(-1) == reference.argmax(-1))),
                       export_s=round(t1 - t0, 3), load_s=round(t2 - t1, 3))
            rows.append(row)
            print(f"{dtype:>9}: file {row['file_bytes'] / 1e6:7.2f} MB ({row['file_bytes']:,} bytes; arrays "
                  f"{row['parameter_bytes']:,})   max |dlogit| {row['max_abs_logit_diff']:.2e}   mean |dlogit| "
                  f"{row['mean_abs_logit_diff']:.2e}   max |dp| {row['max_abs_prob_diff']:.2e}   argmax agreement "
                  f"{row['argmax_agreement']:.4f} ({round(row['argmax_agreement'] * batch)}/{batch})   "
                  f"export {row['export_s']:.2f} s, load {row['load_s']:.2f} s", flush=True)
    if args.json:
        write_json(args.json, dict(
            device=device, platform=jax.devices()[0].platform, cpu_cores=os.cpu_count(), jax=jax.__version__,
            config=Pl.config_to_dict(config), parameters=counts, batch=batch, objects=args.objects,
            scenes=args.scenes, states_per_scene=args.states, seed=args.seed,
            weights=weights,
            reference_logits=dict(std=float(reference.std()), max_abs=float(np.abs(reference).max()),
                                  min_top2_gap=float(np.min(top2[:, 1] - top2[:, 0]))),
            rows=rows))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
