"""Shared pieces of the paper's experiment configs (not a config itself: names starting
with an underscore are skipped by `experiment.available_configs`)."""

from pushsort_jax import baselines, episode
from pushsort_jax.experiment import Experiment, Method, PaperResult, Task
from pushsort_jax.scene import SceneDistribution


def cube_tasks(objects, classes, **scene):
    """One task per (objects, classes), named like the paper's tables."""
    return tuple(Task(f"{n} objs, {c} classes", SceneDistribution(num_objects=n, num_classes=c, **scene))
                 for c in classes for n in objects)


def methods(names, *, iterations=500, num_leaves=8, max_steps=1000, use_trap_test=False, **planner):
    """Table I's columns (`baselines.paper_methods`) as `Method`s with the same loop settings.

    The trap test is off unless asked for: the evaluation applies IsTrapped's nu afterwards,
    exactly (`evaluate.with_trap_test`), so one trap-off run gives the results with and without
    it. Said here rather than left to `episode.PlannerConfig`'s default, so that these configs
    (and the results their hashes pin) do not change with that default."""
    table = baselines.paper_methods(iterations=iterations, num_leaves=num_leaves)
    return tuple(Method(name, episode.PlannerConfig(planner=table[name], max_steps=max_steps,
                                                    use_trap_test=use_trap_test, **planner))
                 for name in names)


def paper_cells(rows):
    """``{(task, method): PaperResult}`` from ``(task, method, success %, steps, sem)`` rows."""
    return {(t, m): PaperResult(s / 100, mean, sem) for t, m, s, mean, sem in rows}


def algorithm1_screen(name, description, tasks, **method_options):
    """One screen of the studies of Algorithm 1 as written (studies/): Algorithm 1 as written (the trap test on, nu = 0.05) as Table I's
    "Ours" (n_max 500, K 8, d_max 3; ``method_options`` go to `methods`), one task per setting
    tried, batch 16, so that every row runs the same seeds as the others."""
    return Experiment(name=name, description=description, tasks=tuple(tasks),
                      methods=methods(("Ours",), use_trap_test=True, **method_options), batch_size=16)


def planning_method(name, planning="exact", *, rollouts=None, checked=False):
    """Table I's "Ours" (n_max 500, K 8, d_max 3, trap test off) planning in another physics model
    than the one that executes (the planning-model study's sweep, studies/planning_model/: `episode.PlannerConfig.planning_physics`).

    ``planning``: the search's model as `world.PhysicsConfig.parse` reads it (``"exact"``: the
    execution model itself); ``rollouts``: the truncated rollouts' model, if not the search's
    (`PlannerConfig.rollout_physics`); ``checked``: the execution model vets the chosen push
    before it executes (`PlannerConfig.check_action`)."""
    import dataclasses

    from pushsort_jax.world import PhysicsConfig

    (ours,) = methods(("Ours",))
    planner = dataclasses.replace(ours.planner, planning_physics=None if planning == "exact" else PhysicsConfig.parse(planning))
    if rollouts is not None:
        planner = dataclasses.replace(planner, rollout_physics=PhysicsConfig.parse(rollouts))
    if checked:
        planner = dataclasses.replace(planner, check_action=True)
    return Method(name, planner)


def planning_sweep(name, description, planning_methods):
    """One of the planning-model study's sweeps: 20 cubes of 2 and of 4 classes, batch 16, executing in the
    default model, so that every method of every sweep runs the same scenes and seeds."""
    return Experiment(name=name, description=description, tasks=cube_tasks((20,), (2, 4)),
                      methods=tuple(planning_methods), batch_size=16)
