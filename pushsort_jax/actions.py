"""The 10 actions of Sec. V-A: 8 pushes of 5 cm along the pusher's axes and diagonals and 2
turns of 45 degrees, as a table of pusher motions in the pusher's frame. Where an action takes
the pusher and whether it is valid is `validity`.
"""

from __future__ import annotations

import math

import numpy as np

NUM_ACTIONS = 10
PUSH_DISTANCE = 0.05
"""Translation of one push: 5 cm (Sec. VI-A)."""
TURN_ANGLE = math.pi / 4
"""Rotation of one turn: 45 degrees (Sec. VI-A)."""


def action_table() -> np.ndarray:
    """The 10 robot-centric actions of Sec. V-A as ``[10, 3]`` (forward, left, turn).

    Actions 0-7 translate 5 cm in the directions 0, 45, ..., 315 degrees relative to the
    pusher's heading (0 = straight ahead along the pusher's +x axis); action 8 turns +45
    degrees (counter-clockwise), action 9 turns -45 degrees.
    """
    rows = []
    for k in range(8):
        a = k * math.pi / 4
        rows.append((PUSH_DISTANCE * math.cos(a), PUSH_DISTANCE * math.sin(a), 0.0))
    rows.append((0.0, 0.0, TURN_ANGLE))
    rows.append((0.0, 0.0, -TURN_ANGLE))
    return np.array(rows, dtype=np.float32)
