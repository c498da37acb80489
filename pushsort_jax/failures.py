"""Why an episode ended (Sec. V-B, VI-A): `FailureReason`, and the cause of an invalid executed push.

An episode ends sorted (no failure), or on IsTrapped (no contact for ``max_no_contact`` actions,
or a search whose improvement is below nu), the step cap, no valid action, diverged physics, or
an executed push that gave an invalid state. For the last, the cause is recorded (the object
left the workspace, penetration, a buffer overflow, a blocked path), read off the push's
`world.PushInfo` in the order `engines.common.finish_push` judges it, so that results.jsonl and
the summaries say why, on every engine alike.
"""

from __future__ import annotations

import enum

import jax
import jax.numpy as jnp

from pushsort_jax.world import PushInfo, World


class FailureReason(enum.IntEnum):
    """Why an episode ended (0 = it did not fail)."""

    NONE = 0
    NO_CONTACT = 1
    NO_IMPROVEMENT = 2
    STEP_CAP = 3
    INVALID_STATE = 4  # an invalid executed push of unrecorded cause (results written before the causes below)
    DIVERGED = 5
    NO_VALID_ACTION = 6
    # The executed push gave an invalid state (`world.PushInfo.valid` false), by cause:
    LEFT_WORKSPACE = 7  # an object left the workspace (or came nearer its edge than physics.edge_margin)
    PENETRATION = 8  # objects ended jammed deeper than physics.penetration_tolerance
    BUFFER_OVERFLOW = 9  # the engine's contact or constraint buffers overflowed (contacts dropped)
    PATH_BLOCKED = 10  # the pusher's own path left the workspace or hit an obstacle

    @property
    def label(self) -> str:
        """The name results and summaries use; an invalid executed push reads
        ``invalid_state: CAUSE`` (``invalid_state`` alone in results that predate the causes)."""
        if self in _INVALID_CAUSES:
            return f"invalid_state: {self.name.lower()}"
        return self.name.lower()

    @classmethod
    def from_label(cls, label: str) -> "FailureReason":
        """The reason a results line's ``failure_reason`` names (`label`'s inverse)."""
        name = label.removeprefix("invalid_state: ")
        try:
            return cls[name.upper()]
        except KeyError:
            raise ValueError(f"failure_reason: unknown {label!r}; known: "
                             f"{', '.join(r.label for r in cls)}") from None

    @property
    def invalid_state(self) -> bool:
        """Whether the episode ended on an invalid executed push (any cause but divergence)."""
        return self is FailureReason.INVALID_STATE or self in _INVALID_CAUSES

    @classmethod
    def of_invalid_push(cls, world: World, info: PushInfo) -> jax.Array:
        """``[]`` i32: why a push with ``info.valid`` false is invalid, checked in the order
        `engines.common.finish_push` judges it (divergence is `DIVERGED`, its own reason).
        Every engine reports the same `PushInfo`, so the cause is the same on all of them."""
        return jnp.select(
            [info.path_blocked, info.overflow, info.diverged, info.penetration > world.physics.penetration_tolerance],
            [cls.PATH_BLOCKED, cls.BUFFER_OVERFLOW, cls.DIVERGED, cls.PENETRATION],
            cls.LEFT_WORKSPACE).astype(jnp.int32)

    def searches(self, steps: int) -> int:
        """Searches an episode ran that executed ``steps`` actions and ended this way: one per
        action, plus the one that found no action or no gain (its action is not executed)."""
        return steps + (self in (FailureReason.NO_IMPROVEMENT, FailureReason.NO_VALID_ACTION))


_INVALID_CAUSES = frozenset((FailureReason.LEFT_WORKSPACE, FailureReason.PENETRATION, FailureReason.BUFFER_OVERFLOW,
                             FailureReason.PATH_BLOCKED))
