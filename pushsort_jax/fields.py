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


def parse_overrides(cls, text: str, base=None, *, what: str, identity: tuple[str, ...] = ("",)):
    """``base`` (default: ``cls()``) with the overrides of ``text``, ``"FIELD=VALUE,FIELD=VALUE"``,
    each value read as its field's declared type: ``bool`` (true/false), ``int``, ``float``,
    ``tuple`` of floats (``a:b:c``), ``str``, and ``None`` (``None`` or ``none``) where the type
    allows it. A text in ``identity`` is ``base`` itself. Every bad item raises one ValueError
    that starts ``"{what}: "`` and names the field, the value or the fields there are; a value
    that the class's own checks refuse keeps their message after that prefix.

    `world.PhysicsConfig.parse` and `engines.warp.WarpSettings.parse` are this."""
    base = cls() if base is None else base
    text = text.strip()
    if text in identity:
        return base
    fields = {f.name: f for f in dataclasses.fields(cls)}
    changes = {}
    for item in text.split(","):
        name, sep, value = (part.strip() for part in item.partition("="))
        if not sep or not name or not value:
            raise ValueError(f"{what}: expected FIELD=VALUE[,FIELD=VALUE...], got {item!r} in {text!r}")
        if name not in fields:
            raise ValueError(f"{what}: unknown field {name!r}; fields: {', '.join(fields)}")
        # The field's declared type, as written ("float | None"): a string under postponed
        # annotations, else the class (its name) or a union (its str).
        declared = fields[name].type
        kind = declared if isinstance(declared, str) else getattr(declared, "__name__", str(declared))
        try:
            if "None" in kind and value.lower() == "none":
                parsed = None
            elif kind.startswith("bool"):
                parsed = {"true": True, "false": False}[value.lower()]
            elif kind.startswith("tuple"):
                parsed = tuple(float(v) for v in value.split(":"))
            elif kind.startswith("int"):
                parsed = int(value)
            elif kind.startswith("float"):
                parsed = float(value)
            else:
                parsed = value
        except (KeyError, ValueError):
            expected = kind.replace(" | None", " or None")
            raise ValueError(f"{what}: {name}={value!r} is not a valid {expected}") from None
        changes[name] = parsed
    try:
        return dataclasses.replace(base, **changes)
    except ValueError as err:  # a field's own check, e.g. "push_steps: must be at least 1"
        raise ValueError(f"{what}: {err}") from None
