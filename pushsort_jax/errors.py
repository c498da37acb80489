"""`InputError`: what a library entry point refuses before it runs anything.

`solving.solve_and_save` and `evaluate.run` check their inputs (the engine, the policy, the
scene, the tree's memory, the output directory, the trial counts) first and raise this
ValueError naming the field. The CLI turns only this one into a usage line: a ValueError raised
later, from inside a run, is a defect and keeps its traceback.

`OutDirLocked`, an InputError, is `evaluate.run`'s refusal of a results folder another run
holds (`evaluate.lock`); the CLI gives it a status of its own.
"""


class InputError(ValueError):
    """A value the caller passed, refused before anything ran (or, for a task whose scenes
    cannot be drawn, before that task's trials run); the message starts with the field's name
    (``batch_size: ...``), so the CLI can say the flag instead."""


class OutDirLocked(InputError):
    """``pushsort eval``'s results folder is in use: another run holds its lock
    (`evaluate.lock.OutDirLock`). Refused before anything is written there; the same call
    continues once that run ends. The CLI says so in one line and exits with status 4 (not 2:
    nothing the caller typed is wrong, and a script can tell "try again later" from a bad flag).

    Attributes: ``out_dir``, the folder; ``holder``, what the holding run wrote into the lock
    file (pid, host, command, start time; {} where it could not be read)."""

    def __init__(self, message: str, out_dir: str, holder: dict):
        super().__init__(message)
        self.out_dir, self.holder = out_dir, holder
