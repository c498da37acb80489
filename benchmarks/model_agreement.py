"""Does a cheap planning model judge the pushes the way the execution model does?

The planning-model study (studies/planning_model/) judges a planning model (`episode.PlannerConfig.planning_physics`) by the task, and a
whole sweep cell costs an hour of the CPU. This script explains a cell's result in a minute:
it replays the states a real episode visited (``trajectories.npz`` of `studies/_tools/failures.py`,
every recorded step of every kept trial), pushes each state with every one of the 10 actions
through the execution model (``exact``, the reference) and through each ``--models`` model
(`world.PhysicsConfig.parse` text, or a method name of `studies/planning_model/planning_model.py`), on the
MuJoCo C engine, and compares what the planner sees:

* per push, over the pushes the reference simulated: how often the model calls a push invalid
  that the reference finds valid (``false_invalid``: the search discards a good push) and the
  other way round (``missed_invalid``: the search picks a push that jams when executed), contact
  disagreements, how far the objects travel against the reference (``travel_ratio``, summed
  displacements over the pushes valid and touching in both) and the p50/p95 of the largest
  object error (mm);
* per state, the one-step ranking of the 10 actions by g(x) after the push (Eq. 7): how often
  the model's best action is also the reference's (``top1``), the reference reward the model's
  pick gives up (``regret``, relative to |g(x)| as IsTrapped's nu is), how often the model's pick
  is invalid in the reference (``invalid_pick``), and the share of action pairs both order alike
  (``concordance``);
* ms per push of each model and its speed-up over the reference, timed in the same run, the
  rounds interleaved.

    python benchmarks/model_agreement.py studies/trap_test/failures_table1_20x2_cpu \\
        --models "10 substeps" "14 substeps, 8 solver iterations" "14 substeps" \\
        --json benchmarks/results/model_agreement_cpu.json
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from pushsort_jax import engines, episode  # noqa: E402
from pushsort_jax import scene as scene_lib  # noqa: E402
from pushsort_jax import world as world_lib  # noqa: E402

from pushsort_jax.studies._tools import failures  # noqa: E402
from gpu_engines import device_name, write_json  # noqa: E402


def ranking_agreement(g0: np.ndarray, g_ref: np.ndarray, valid_ref: np.ndarray, g: np.ndarray,
                      valid: np.ndarray) -> dict:
    """The one-step ranking figures of a model against the reference.

    Args:
      g0: ``[S]`` g(x) of each state.
      g_ref, valid_ref: ``[S, A]`` g after each action in the reference model, and its validity.
      g, valid: the same in the model.

    A state counts if the reference has a valid action and the model too. The greedy pick of a
    model is its best valid action (lowest index on ties). ``top1``: the model's pick is worth
    as much in the reference as the reference's own pick. ``regret``: mean of
    (max g_ref - g_ref[pick]) / |g0| over the picks valid in the reference. ``invalid_pick``:
    share of picks invalid in the reference. ``concordance``: over the action pairs valid in
    both models whose reference rewards differ, the share the model orders the same way.
    """
    g_ref = np.where(valid_ref, g_ref, -np.inf)
    g = np.where(valid, g, -np.inf)
    rows = np.flatnonzero(valid_ref.any(1) & valid.any(1))
    pick = np.argmax(g[rows], 1)
    best_ref = g_ref[rows].max(1)
    got = g_ref[rows, pick]
    ok = np.isfinite(got)
    regret = (best_ref[ok] - got[ok]) / np.abs(g0[rows][ok])
    same = both = 0
    for r in rows:
        m = valid_ref[r] & valid[r]
        a, b = g_ref[r][m], g[r][m]
        da, db = a[:, None] - a[None, :], b[:, None] - b[None, :]
        upper = np.triu(np.ones_like(da, bool), 1) & (da != 0)
        both += int(upper.sum())
        same += int((upper & (np.sign(da) == np.sign(db))).sum())
    return dict(states=int(rows.size), top1=float(np.mean(got == best_ref)) if rows.size else float("nan"),
                regret=float(np.mean(regret)) if regret.size else float("nan"),
                invalid_pick=float(np.mean(~ok)) if rows.size else float("nan"),
                concordance=same / both if both else float("nan"))


def push_agreement(start: np.ndarray, ref: dict, out: dict) -> dict:
    """The per-push figures of a model against the reference, over the pushes the reference
    simulated (not blocked). ``start``: ``[P, N, 3]`` object poses before each push; ``ref`` and
    ``out``: ``poses [P, N, 3]``, ``valid``, ``contact``, ``blocked`` ``[P]`` (numpy)."""
    sim = ~ref["blocked"]
    both = sim & ref["valid"] & out["valid"] & ref["contact"] & out["contact"]
    moved_ref = np.linalg.norm(ref["poses"][..., :2] - start[..., :2], axis=-1)
    moved = np.linalg.norm(out["poses"][..., :2] - start[..., :2], axis=-1)
    err = np.linalg.norm(out["poses"][..., :2] - ref["poses"][..., :2], axis=-1).max(-1)[both]
    n = max(int(sim.sum()), 1)
    return dict(pushes=int(sim.sum()), contact_pushes=int((sim & ref["contact"]).sum()),
                false_invalid=int((sim & ref["valid"] & ~out["valid"]).sum()) / n,
                missed_invalid=int((sim & ~ref["valid"] & out["valid"]).sum()) / n,
                contact_disagree=int((sim & (ref["contact"] != out["contact"])).sum()) / n,
                travel_ratio=float(moved[both].sum() / moved_ref[both].sum()) if both.any() else float("nan"),
                err_p50_mm=float(np.median(err) * 1e3) if err.size else float("nan"),
                err_p95_mm=float(np.percentile(err, 95) * 1e3) if err.size else float("nan"))


def resolve_model(name: str) -> tuple[str, world_lib.PhysicsConfig | None]:
    """A ``--models`` entry, a method name of studies/planning_model/planning_model.py or `PhysicsConfig.parse`
    text, as ``(its PhysicsConfig.parse text, the physics)``; ``"exact"`` is ``("exact", None)``."""
    from pushsort_jax.studies.planning_model import planning_model

    method = next((m for m in planning_model.EXPERIMENT.methods if m.name == name), None)
    if method is not None:  # the search's model of that method (its rollouts' own, if any, are not pushed here)
        physics = method.planner.planning_physics
        return ("exact", None) if physics is None else (physics.overrides(), physics)
    return name, None if name == "exact" else world_lib.PhysicsConfig.parse(name)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folders", nargs="+", help="output folders of studies/_tools/failures.py (trajectories.npz)")
    p.add_argument("--models", nargs="+", required=True,
                   help="planning models: method names of studies/planning_model/planning_model.py or PhysicsConfig.parse text")
    p.add_argument("--repeats", type=int, default=3, help="timing rounds (interleaved across models)")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    try:
        models = [(name, resolve_model(name)[1]) for name in args.models if name != "exact"]
    except ValueError as err:
        p.error(f"--models: {err}")
    _, push_fn = engines.resolve_engine("mujoco")
    cases = []  # (spec, world, states [T], g0 [T])
    for folder in args.folders:
        data, meta, exp, task, method = failures.load_kept(folder)
        for b, seed in enumerate(meta["seeds"]):
            spec = scene_lib.sample_scene(task.scene, seed=seed)
            steps = int(data["step"][b]) + 1
            states = world_lib.WorldState(object_poses=jnp.asarray(data["object_poses"][b, :steps]),
                                          pusher_pose=jnp.asarray(data["pusher_poses"][b, :steps]))
            world = world_lib.cached_world(world_lib.Layout.of(spec), exp.task_physics(task))
            cases.append((f"{meta['task']} seed {seed}", spec, world, states, method.planner.lam))
    num_actions = world_lib.NUM_ACTIONS
    print(f"device: {device_name()}; MuJoCo C; {sum(len(c[3].pusher_pose) for c in cases)} recorded states x "
          f"{num_actions} actions from {', '.join(c[0] for c in cases)}", flush=True)

    def all_pushes(world, plan_world, arrays, states, num_classes, lam):
        """Every state pushed by every action in ``plan_world`` (the execution world's mask)."""
        def one(state, action):
            new, info = push_fn(plan_world, arrays, state, action)
            g = episode.reward(world, arrays, new, num_classes=num_classes, lam=lam)
            return new.object_poses, info.valid, info.contact, info.path_blocked, g
        return jax.vmap(lambda s: jax.vmap(lambda a: one(s, a))(jnp.arange(num_actions)))(states)

    results = {text: dict(poses=[], valid=[], contact=[], blocked=[], g=[], times=[]) for text, _ in [("exact", None)] + models}
    g0s, starts = [], []
    for name, spec, world, states, lam in cases:
        arrays = world_lib.scene_arrays(spec)
        g0s.append(np.asarray(jax.vmap(lambda s: episode.reward(world, arrays, s, num_classes=spec.num_classes,
                                                                 lam=lam))(states)))
        starts.append(np.repeat(np.asarray(states.object_poses)[:, None], num_actions, 1))
        fns = {}
        for text, physics in [("exact", None)] + models:
            plan_world = episode.planning_world(world, episode.PlannerConfig(planning_physics=physics))
            fns[text] = jax.jit(lambda s, pw=plan_world: all_pushes(world, pw, arrays, s, spec.num_classes, lam))
            out = jax.block_until_ready(fns[text](states))  # compile, and the figures
            for key, value in zip(("poses", "valid", "contact", "blocked", "g"), out):
                results[text][key].append(np.asarray(value))
        for _ in range(args.repeats):  # interleaved rounds: a load on the machine falls on every model alike
            for text, fn in fns.items():
                t0 = time.perf_counter()
                jax.block_until_ready(fn(states))
                results[text]["times"].append((time.perf_counter() - t0) / (len(states.pusher_pose) * num_actions))
    g0 = np.concatenate(g0s)
    start = np.concatenate(starts).reshape(-1, *starts[0].shape[2:])
    merged = {t: {k: np.concatenate(v) if k != "times" else v for k, v in r.items()} for t, r in results.items()}
    ref = merged["exact"]
    flat = lambda r: dict(poses=r["poses"].reshape(-1, *r["poses"].shape[2:]),
                          **{k: r[k].reshape(-1) for k in ("valid", "contact", "blocked")})
    ref_ms = 1e3 * float(np.median(ref["times"]))
    rows = []
    print(f"{'model':44s} {'false inv':>9s} {'missed':>7s} {'contact':>7s} {'travel':>6s} {'p50 mm':>6s} {'p95 mm':>6s} "
          f"{'top1':>5s} {'regret':>6s} {'inv pick':>8s} {'concord':>7s} {'ms/push':>7s} {'speed':>6s}")
    for text, physics in [("exact", None)] + models:
        r = merged[text]
        row = dict(model=text, physics="exact" if physics is None else physics.overrides(),
                   **push_agreement(start, flat(ref), flat(r)),
                   **ranking_agreement(g0, ref["g"], ref["valid"], r["g"], r["valid"]),
                   ms_per_push=1e3 * float(np.median(r["times"])))
        row["speedup_vs_exact"] = ref_ms / row["ms_per_push"]
        rows.append(row)
        print(f"{text:44s} {row['false_invalid']:9.3f} {row['missed_invalid']:7.3f} {row['contact_disagree']:7.3f} "
              f"{row['travel_ratio']:6.3f} {row['err_p50_mm']:6.1f} {row['err_p95_mm']:6.1f} {row['top1']:5.2f} "
              f"{row['regret']:6.3f} {row['invalid_pick']:8.3f} {row['concordance']:7.3f} {row['ms_per_push']:7.3f} "
              f"{row['speedup_vs_exact']:5.2f}x", flush=True)
    if args.json:
        write_json(args.json, dict(device=device_name(), host_cpus=os.cpu_count(), args=vars(args),
                                   cases=[c[0] for c in cases], rows=rows))


if __name__ == "__main__":
    main()
