"""Frozen dataclasses that are JAX pytrees (every field an array or a pytree), and the
checks and stacking they share."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy
import numpy


def pytree_dataclass(cls):
    """A frozen dataclass registered as a JAX pytree, with a ``replace`` method."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    cls.replace = lambda self, **changes: dataclasses.replace(self, **changes)
    names = [f.name for f in dataclasses.fields(cls)]
    return jax.tree_util.register_dataclass(cls, data_fields=names, meta_fields=[])


def assert_shape(x, shape: tuple, name: str = "array") -> None:
    """Static shape check at trace time (shapes are static, so this costs nothing at run time)."""
    if tuple(x.shape) != tuple(shape):
        raise ValueError(f"{name}: expected shape {tuple(shape)}, got {tuple(x.shape)}")


def check_positive(obj, *names: str, integer: bool = False) -> None:
    """A ValueError naming the first field of ``names`` of dataclass ``obj`` that is not a
    positive finite number (with ``integer``: not a positive Python int; bools are neither)."""
    for name in names:
        value = getattr(obj, name)
        if integer:
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name}: must be a positive int, got {value!r}")
        elif not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
                  and value > 0):
            raise ValueError(f"{name}: must be a positive finite number, got {value!r}")


def pad_batch(items, width: int) -> list:
    """``items`` (a non-empty sequence) filled up to ``width`` with copies of its last item:
    a batch of fixed width runs one compiled program; the caller drops the filled rows."""
    items = list(items)
    if not items or width < len(items):
        raise ValueError(f"width: must be at least the number of items ({len(items)}, at least 1), got {width}")
    return items + [items[-1]] * (width - len(items))


def stack(trees, xp=jax.numpy):
    """Stack a list of same-structure pytrees along a new leading axis (a batch of trials).

    The leaves are stacked on the host, then (unless ``xp=numpy``, which keeps the batch on the
    host for `jax.make_array_from_callback`) moved to the default device once: JAX's own stack
    of B arrays is one concatenation of B operands, which XLA compiles anew for every B and takes
    minutes over at thousands of trials (149 s for 2,048 scenes on 2 CPU cores, against
    milliseconds here). PRNG key leaves, which numpy cannot hold, stack in JAX.
    """
    def leaf(*leaves):
        if any(isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) for x in leaves):
            return jax.numpy.stack(leaves)
        host = numpy.stack([numpy.asarray(x) for x in leaves])
        return host if xp is numpy else jax.numpy.asarray(host)

    return jax.tree.map(leaf, *trees)
