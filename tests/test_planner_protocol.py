"""Every planner of the package satisfies the one planner protocol, `mcts.Planner` (nothing compiles)."""

import dataclasses
import inspect

import pytest

from pushsort_jax import baselines, episode, mcts

PAPER = baselines.paper_methods()
PLANNERS = {**PAPER, "Ours, tree reuse": mcts.MCTSConfig(reuse_tree=True),
            "Ours, 8 trees": mcts.RootParallelMCTS(mcts.MCTSConfig(num_leaves=8), num_trees=8)}


def _parameters(fn) -> list[str]:
    return [p for p in inspect.signature(fn).parameters if p != "self"]


@pytest.mark.parametrize("name", list(PLANNERS))
def test_planner_satisfies_the_protocol(name):
    planner = PLANNERS[name]
    assert isinstance(planner, mcts.Planner)
    for method in ("init_memory", "plan"):  # the protocol's arguments, in its order
        assert _parameters(getattr(type(planner), method)) == _parameters(getattr(mcts.Planner, method)), method
    assert dataclasses.is_dataclass(planner) and type(planner).__dataclass_params__.frozen  # static, hashable
    hash(planner)
    assert episode.PlannerConfig(planner=planner).planner is planner


def test_every_planner_class_of_the_package_is_checked():
    classes = {cls for _, cls in inspect.getmembers(baselines, inspect.isclass)
               if cls.__module__ == baselines.__name__ and callable(getattr(cls, "plan", None))}
    assert classes | {mcts.MCTSConfig, mcts.RootParallelMCTS} == {type(p) for p in PLANNERS.values()}


def test_something_else_is_refused_naming_the_protocol():
    assert not isinstance(object(), mcts.Planner)
    with pytest.raises(ValueError, match=r"planner: object has no init_memory\(\) \(see mcts.Planner\)"):
        episode.PlannerConfig(planner=object())
