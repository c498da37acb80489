"""Field declarations shared by the frozen config dataclasses.

Saved results are keyed by a hash of the config that made them (`experiment.Experiment.digest`,
through `experiment.to_jsonable`). A field added to a config class later, whose default keeps
the old behaviour, is declared with `added_field`: it stays out of the hash while it holds that
default, so every earlier config keeps its hash and its results can still be extended.
"""

from __future__ import annotations

import dataclasses
from typing import Any

OMIT_AT_DEFAULT = "omit_from_hash_at_default"
"""The metadata key `added_field` sets; `experiment.to_jsonable` reads it."""


def added_field(default: Any) -> Any:
    """``dataclasses.field(default=default)`` that the config hash leaves out while it is ``default``."""
    return dataclasses.field(default=default, metadata={OMIT_AT_DEFAULT: True})


def hashed_fields(obj) -> list[dataclasses.Field]:
    """The fields of dataclass ``obj`` that its config hash covers."""
    return [f for f in dataclasses.fields(obj)
            if not (f.metadata.get(OMIT_AT_DEFAULT) and getattr(obj, f.name) == f.default)]
