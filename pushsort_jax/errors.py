"""`InputError`: what a library entry point refuses before it runs anything.

`solving.solve_and_save` and `evaluate.run` check their inputs (the engine, the policy, the
scene, the tree's memory, the output directory, the trial counts) first and raise this
ValueError naming the field. The CLI turns only this one into a usage line: a ValueError raised
later, from inside a run, is a defect and keeps its traceback.
"""


class InputError(ValueError):
    """A value the caller passed, refused before anything ran (or, for a task whose scenes
    cannot be drawn, before that task's trials run); the message starts with the field's name
    (``batch_size: ...``), so the CLI can say the flag instead."""
