"""summary.png's layout: one panel per task, about 1600 px wide for Table I."""

from PIL import Image

from pushsort_jax import evaluate as E
from pushsort_jax import experiment as X


def test_table1_summary_is_a_grid_of_task_panels(tmp_path):
    exp = X.load_experiment("table1")
    table = E.summarize(exp, str(tmp_path), rows=[])  # no trials: every bar reads "not run"
    path = tmp_path / "summary.png"
    E.plot_summary(exp, table, str(path))
    width, height = Image.open(path).size
    # 6 tasks in 2 rows of 3 panels; the old strip of 42 bars was 3696 x 462.
    assert 1400 <= width <= 1700, width
    assert 700 <= height <= 1100, height


def test_one_task_summary_is_one_panel(tmp_path):
    exp = X.load_experiment("study_trap")
    path = tmp_path / "summary.png"
    E.plot_summary(exp, E.summarize(exp, str(tmp_path), rows=[]), str(path))
    width, _ = Image.open(path).size
    assert width < 700, width


def test_failed_trials_list_each_failure_with_its_end_and_last_searches():
    from pushsort_jax.evaluate.summary import failed_trials

    row = lambda seed, ok, steps, end, imp, task="t", reason="none": dict(  # noqa: E731
        task=task, method="m", seed=seed, success=ok, steps=steps, final_reward=end, improvements=imp,
        failure_reason=reason)
    rows = [row(3, True, 20, -2.5, [0.2]), row(1, True, 30, -6.0, [0.3]),
            row(7, False, 12, -9.25, [0.5] * 3 + [0.3, 0.0413], reason="no_improvement"),
            row(5, False, 40, -3.0, [], reason="no_contact"), row(9, False, 4, -1.0, [0.1], task="other")]
    assert failed_trials(rows, "t", "m", last=2) == [
        "- t | m (g(x) at the end; the sorted trials ended at -6.00 to -2.50; the last 2 searches' improvement):",
        "  - seed 5: no_contact at step 40, g(x) -3.00; none recorded",
        "  - seed 7: no_improvement at step 12, g(x) -9.25; 0.300, 0.041"]
    assert failed_trials(rows, "t", "m", most=1)[-1] == "  - and 1 more"
    assert failed_trials(rows, "other", "m")[0] == "- other | m (g(x) at the end; the last 10 searches' improvement):"
    assert failed_trials(rows[:2], "t", "m") == []
