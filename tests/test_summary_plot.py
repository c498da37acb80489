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
