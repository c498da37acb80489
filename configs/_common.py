"""Shared pieces of the paper's experiment configs (not a config itself: names starting
with an underscore are skipped by `experiment.available_configs`)."""

from pushsort_jax import baselines, episode
from pushsort_jax.experiment import Method, PaperResult, Task
from pushsort_jax.scene import SceneDistribution


def cube_tasks(objects, classes, **scene):
    """One task per (objects, classes), named like the paper's tables."""
    return tuple(Task(f"{n} objs, {c} classes", SceneDistribution(num_objects=n, num_classes=c, **scene))
                 for c in classes for n in objects)


def methods(names, *, iterations=500, num_leaves=8, max_steps=1000, **planner):
    """Table I's columns (`baselines.paper_methods`) as `Method`s with the same loop settings."""
    table = baselines.paper_methods(iterations=iterations, num_leaves=num_leaves)
    return tuple(Method(name, episode.PlannerConfig(planner=table[name], max_steps=max_steps, **planner))
                 for name in names)


def paper_cells(rows):
    """``{(task, method): PaperResult}`` from ``(task, method, success %, steps, sem)`` rows."""
    return {(t, m): PaperResult(s / 100, mean, sem) for t, m, s, mean, sem in rows}
