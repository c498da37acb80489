"""Field declarations shared by the frozen config dataclasses.

Saved results are keyed by a hash of the config that made them (`experiment.Experiment.digest`,
through `experiment.to_jsonable`). A field added to a config class after results were saved is
declared with `added_field`: the hash leaves it out while it holds the value that every config
had before the field existed (``before``, by default its default), so earlier configs keep their
hash and their results can still be extended. A field whose default is a new behaviour
(``added_field(True, before=False)``) is hashed at that default: configs that take it get a new
hash, since their trials are no longer the old ones.
"""

from __future__ import annotations

import dataclasses
from typing import Any

OMIT_WHEN = "omit_from_hash_when"
"""The metadata key `added_field` sets: the value at which the hash leaves the field out."""

_DEFAULT = object()


def added_field(default: Any, *, before: Any = _DEFAULT) -> Any:
    """``dataclasses.field(default=default)`` that the config hash leaves out while it equals
    ``before``, the behaviour configs had before the field existed (default: ``default``)."""
    return dataclasses.field(default=default, metadata={OMIT_WHEN: default if before is _DEFAULT else before})


def hashed_fields(obj) -> list[dataclasses.Field]:
    """The fields of dataclass ``obj`` that its config hash covers."""
    return [f for f in dataclasses.fields(obj)
            if not (OMIT_WHEN in f.metadata and getattr(obj, f.name) == f.metadata[OMIT_WHEN])]
