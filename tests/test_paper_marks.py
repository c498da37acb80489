"""What a summary's table shows: cells not run as the paper ran them are marked, with
their figure at the paper's nu; left-out lines and adopted trials of another batch shape are said.

Hand-made trial lines only: nothing is planned or compiled."""

import dataclasses
import json

from pushsort_jax import baselines as B, episode as E, evaluate, mcts as M
from pushsort_jax.evaluate import summary, trap
from pushsort_jax.experiment import Experiment, Method, PaperResult, Task
from pushsort_jax.scene import SceneDistribution

TASK = "6 objs, 2 classes"
ONE_TREE = E.PlannerConfig(planner=M.MCTSConfig(max_iterations=16, num_leaves=8, rollout_depth=2), max_steps=10)
EXP = Experiment(
    name="marks", description="trap-off one tree beside Algorithm 1 as written",
    tasks=(Task(TASK, SceneDistribution(num_objects=6, num_classes=2)),),
    methods=(Method("Ours", ONE_TREE),
             Method("Alg1", dataclasses.replace(ONE_TREE, use_trap_test=True,
                                                planner=M.RootParallelMCTS(ONE_TREE.planner, num_trees=8)))),
    paper={(TASK, "Ours"): PaperResult(1.0, 3.0, 0.5)}, trials=2, batch_size=2)


def trial(seed, method="Ours", improvements=(0.5, 0.03, 0.2), success=True, **extra):
    """A trap-off trial of three actions; the search before the second found 3 % (under nu 0.05)."""
    steps = len(improvements)
    return dict(task=TASK, method=method, seed=seed, success=success, failure_reason="none" if success else "step_cap",
                steps=steps, rewards=[-10.0 + t for t in range(steps + 1)], improvements=list(improvements),
                final_reward=-10.0 + steps, planning_seconds_per_action=1.0, device="cpu", num_devices=1,
                **{"batch_size": 2, "config_hash": EXP.digest("mujoco"), **extra})


def test_a_trap_off_trial_with_the_test_on_at_nu_stops_at_the_first_search_under_it():
    cut = evaluate.with_trap_test(trial(0), 0.05)
    assert (cut["success"], cut["steps"], cut["failure_reason"]) == (False, 1, "no_improvement")
    assert cut["final_reward"] == -9.0 and cut["improvements"] == [0.5, 0.03]
    assert evaluate.with_trap_test(trial(0), 0.02) == trial(0)  # no search under 2 %: as run
    stats = trap.trap_on_stats([trial(0), trial(1, improvements=(0.5, 0.4))], 0.05)
    assert (stats["trials"], stats["success_rate"], stats["steps_mean"]) == (2, 0.5, 2.0)
    assert trap.trap_on_stats([{k: v for k, v in trial(0).items() if k != "improvements"}]) is None


def test_departures_name_the_trap_test_and_the_trees():
    ours, alg1 = EXP.methods
    assert len(trap.departures(ours)) == 2
    assert "test off" in trap.departures(ours)[0] and "one tree of n_max 16" in trap.departures(ours)[1]
    assert trap.departures(alg1) == ()
    four = dataclasses.replace(alg1.planner, planner=M.RootParallelMCTS(ONE_TREE.planner, num_trees=4),
                               trap_threshold=0.02)
    assert [d.split(" (")[0] for d in trap.departures(Method("x", four))] == ["IsTrapped's nu 0.02",
                                                                             "4 root-parallel trees"]


def test_a_method_without_look_ahead_gets_no_trap_test_afterwards(tmp_path):
    """Greedy-policy's g_hat is g(x) itself: IsTrapped would fire at its first step for any nu > 0,
    so its trap-off cell is neither marked as a departure nor cut at nu afterwards."""
    greedy = Method("Greedy-policy", E.PlannerConfig(planner=B.GreedyPolicy(), max_steps=10))
    assert not trap.trap_test_applies(greedy) and trap.trap_test_applies(EXP.methods[0])
    assert trap.departures(greedy) == ()
    exp = dataclasses.replace(EXP, methods=(*EXP.methods, greedy), paper={})
    write(tmp_path, [dict(trial(0), config_hash=exp.digest("mujoco")),
                     dict(trial(0, method="Greedy-policy", improvements=(0.0, 0.0, 0.0), success=False),
                          config_hash=exp.digest("mujoco"))], exp)
    assert {r["method"] for r in evaluate.trap_study(exp, str(tmp_path))} == {"Ours"}
    row = next(r for r in evaluate.summarize(exp, str(tmp_path)) if r["method"] == "Greedy-policy")
    assert row["trials"] == 1 and row["trap_on_success_rate"] is None


def write(folder, lines, exp=EXP):
    (folder / "experiment.json").write_text(json.dumps(dict(name=exp.name, config_hash=exp.digest("mujoco"),
                                                            engine="mujoco")))
    (folder / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))


def test_the_summary_marks_a_trap_off_one_tree_cell_and_gives_its_figure_at_the_papers_nu(tmp_path):
    other = dict(trial(5), config_hash="0123456789abcdef")
    write(tmp_path, [trial(0), trial(1, improvements=(0.5, 0.4)), trial(0, method="Alg1"), other])
    table = evaluate.summarize(EXP, str(tmp_path))
    ours = next(r for r in table if r["method"] == "Ours")
    assert (ours["success_rate"], ours["trap_on_success_rate"], ours["trap_on_steps_mean"]) == (1.0, 0.5, 2.0)
    marks, notes = summary.paper_marks(table)
    assert marks == {(TASK, "Ours"): "[a; with nu 0.05: **50%** 2.0]"}  # Alg1 ran as the paper did: no mark
    assert notes[0].startswith("[a] Not run as the paper ran it: IsTrapped's improvement test off")
    evaluate.write_summary(EXP, str(tmp_path))
    md = (tmp_path / "summary.md").read_text()
    assert "**100%** 2.5 ± 0.5 [a; with nu 0.05: **50%** 2.0] (paper **100%** 3.0 ± 0.5)" in md
    assert notes[0] in md
    assert "1 result line of other config hashes than" in md
    csv_text = (tmp_path / "summary.csv").read_text()
    assert "IsTrapped's improvement test off" in csv_text and ",0.5,2.0," in csv_text


def test_the_summary_says_when_adopted_trials_ran_at_another_batch_shape(tmp_path):
    source = dict(out="elsewhere", config="other", config_hash="f" * 16, task=TASK, method="Ours")
    old = {k: v for k, v in trial(2, adopted_from=source).items() if k != "batch_size"}
    write(tmp_path, [trial(0), trial(1, adopted_from=source, batch_size=16), old])
    assert evaluate.adopted_sources(evaluate.load_results(str(tmp_path))) == {
        (TASK, "Ours"): {("elsewhere", "other", "Ours", 16): 1, ("elsewhere", "other", "Ours", None): 1}}
    evaluate.write_summary(EXP, str(tmp_path))
    md = (tmp_path / "summary.md").read_text()
    assert "this folder's own trials ran at batch 2:" in md
    assert "1 trials of elsewhere (other: Ours), batch 16, ANOTHER batch shape" in md
    assert "1 trials of elsewhere (other: Ours), batch size not recorded" in md
