"""Size and inference time of the learned rollout policy (Sec. V-D, VI-E: 11.69M parameters, 2.58 ms).

For batches of B states of a 20-cube, 1-obstacle scene (the search evaluates pi_roll on the K
lanes of a wave times the trials in parallel, so B = K x trials), it times, in one run on one
device:

* ``uniform``: pi_roll^0 (the baseline: what a rollout step costs without a network);
* ``render``: I(x) alone, 256x256;
* ``encoder``: f(I) alone on given images;
* ``resnet``: the ResNet-18 alone on given codes x~;
* ``learned``: the whole learned policy per state (render -> encode -> ResNet), vmapped, as
  the planner runs it.

Weights are freshly initialised (the time does not depend on their values). Prints the device
and writes ``--json``.

    python benchmarks/policy_speed.py --batch 1 8 64 256 --json benchmarks/results/policy_speed_cpu.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

import pushsort_jax as P
from pushsort_jax import mcts as M
from pushsort_jax import policy as Pl
from pushsort_jax import render as R
from pushsort_jax import scene as S


def _time(fn, *args, repeats: int) -> dict:
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        runs.append(time.perf_counter() - t0)
    return dict(first_call_s=first, median_s=statistics.median(runs), min_s=min(runs), repeats=repeats)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, nargs="+", default=[1, 8, 64, 256])
    p.add_argument("--objects", type=int, default=20)
    p.add_argument("--image-size", type=int, default=R.IMAGE_SIZE)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--json", default=None)
    args = p.parse_args()
    if any(b < 1 for b in args.batch):
        p.error(f"--batch: every size must be at least 1, got {args.batch}")
    device = jax.devices()[0]
    device_name = getattr(device, "device_kind", device.platform)
    stages = (args.image_size // 32).bit_length() - 1  # 256 -> 32: 3 stages of widths 16, 32, 64 (the default)
    try:
        config = Pl.PolicyConfig(autoencoder=Pl.AutoencoderConfig(
            image_size=args.image_size, widths=tuple(16 * 2**k for k in range(max(stages, 0)))))
    except ValueError as err:
        p.error(f"--image-size: {err}")
    key = jax.random.key(0, impl="rbg")
    network, stats = jax.jit(Pl.init_policy_network, static_argnums=0)(config, key)
    autoencoder = jax.jit(Pl.init_autoencoder, static_argnums=0)(config.autoencoder, key)
    params = Pl.PolicyParams(encoder=autoencoder["encoder"], network=network, batch_stats=stats)
    counts = dict(network=Pl.count_parameters(network), batch_norm_statistics=Pl.count_parameters(stats),
                  encoder=Pl.count_parameters(autoencoder["encoder"]), autoencoder=Pl.count_parameters(autoencoder))
    print(f"device: {device_name} ({os.cpu_count()} CPU cores)   jax {jax.__version__}   image {args.image_size}, "
          f"code {config.autoencoder.latent_size}x{config.autoencoder.latent_size}x{config.autoencoder.latent_channels}")
    print(f"parameters: ResNet-18 policy {counts['network']:,} (paper 11.69M = torchvision resnet18 with 1000 classes), "
          f"encoder {counts['encoder']:,}, autoencoder {counts['autoencoder']:,}")

    spec = S.sample_scene(S.SceneDistribution(num_objects=args.objects, num_classes=2, num_obstacles=1), seed=0)
    world = P.make_world(spec)
    arrays = P.scene_arrays(spec)
    rollout = Pl.LearnedRollout(config)
    rows = []
    for b in args.batch:
        rng = np.random.default_rng(b)
        poses = spec.object_poses[None] + rng.normal(0, [0.01, 0.01, 0.3], (b,) + spec.object_poses.shape)
        pusher = np.asarray(spec.pusher.pose)[None] + rng.normal(0, [0.01, 0.01, 0.5], (b, 3))
        states = P.WorldState(object_poses=jnp.asarray(poses, jnp.float32), pusher_pose=jnp.asarray(pusher, jnp.float32))
        keys = jax.random.split(jax.random.key(1), b)
        masks = jnp.ones((b, P.NUM_ACTIONS), bool)
        images = jnp.zeros((b, args.image_size, args.image_size, 3))
        codes = jnp.zeros((b, config.autoencoder.latent_size, config.autoencoder.latent_size, config.autoencoder.latent_channels))
        pose_features = jnp.zeros((b, Pl.POSE_FEATURES))
        subjects = {
            "uniform": (jax.jit(jax.vmap(M.uniform_rollout_policy)), (keys, states, masks)),
            "render": (jax.jit(jax.vmap(lambda s: R.render(world, arrays, s, args.image_size))), (states,)),
            "encoder": (jax.jit(lambda p, x: Pl.encode(config.autoencoder, p, x)), (params.encoder, images)),
            "resnet": (jax.jit(lambda p, c, q: Pl.network_logits(config, p, c, q)), (params, codes, pose_features)),
            "learned": (jax.jit(lambda p, k, s, m: jax.vmap(rollout(p, world, arrays))(k, s, m)), (params, keys, states, masks)),
        }
        row = dict(batch=b)
        for name, (fn, fn_args) in subjects.items():
            row[name] = _time(fn, *fn_args, repeats=args.repeats)
        rows.append(row)
        print(f"batch {b:4d}: " + "  ".join(
            f"{name} {1e3 * row[name]['median_s']:8.2f} ms ({1e3 * row[name]['median_s'] / b:6.3f}/state)"
            for name in subjects), flush=True)
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(dict(device=device_name, platform=device.platform, cpu_cores=os.cpu_count(), jax=jax.__version__,
                           image_size=args.image_size, objects=args.objects, parameters=counts, rows=rows,
                           config=Pl.config_to_dict(config)), f, indent=1)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
