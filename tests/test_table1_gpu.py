"""configs/table1_gpu.py: Table I with Algorithm 1 as written."""

from pushsort_jax import experiment
from pushsort_jax.evaluate.adopt import experiment_cells
from pushsort_jax.mcts import RootParallelMCTS


def test_ours_cells_are_algorithm1s_so_its_trials_adopt():
    table, algorithm1 = experiment.load_experiment("table1_gpu"), experiment.load_experiment("algorithm1")
    ours, theirs = experiment_cells(table, "mujoco"), experiment_cells(algorithm1, "mujoco")
    shared = {ours[k] for k in ours.keys() & theirs.keys()}
    assert shared == {(t.name, "Ours") for t in algorithm1.tasks}


def test_every_method_but_greedy_one_step_runs_inside_algorithm1_with_the_trap_test():
    table = experiment.load_experiment("table1_gpu")
    assert [m.name for m in table.methods] == [m.name for m in experiment.load_experiment("table1").methods]
    assert {t.name for t in table.tasks} == {f"{n} objs, {c} classes" for n in (20, 30) for c in (2, 3, 4)}
    assert len(table.paper) == len(table.tasks) * len(table.methods)
    for m in table.methods:
        # Greedy-one-step's g_hat is one push ahead: with the test on, every trial ended at steps 0-12.
        assert m.planner.use_trap_test == (m.name != "Greedy-one-step") and m.planner.trap_threshold == 0.05, m.name
    trees = {m.name: m.planner.planner for m in table.methods if isinstance(m.planner.planner, RootParallelMCTS)}
    assert {name: (p.num_trees, p.search.variant, p.search.max_iterations) for name, p in trees.items()} == {
        "Ours": (8, "max", 500), "Ours-avg": (8, "avg", 500)}
