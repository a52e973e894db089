"""Ego conventions shared by the evaluation and the training data: the driving command."""

from __future__ import annotations

from typing import Final

import numpy as np
import numpy.typing as npt

#: SparseDrive's command indices and rule: the lateral offset (ego frame, y left) of the last valid
#: ego-future position (3 s) beyond 2 m means a turn.
COMMAND_RIGHT: Final[int] = 0
COMMAND_LEFT: Final[int] = 1
COMMAND_STRAIGHT: Final[int] = 2
COMMAND_LATERAL_M: Final[float] = 2.0


def driving_command(ego_future: npt.ArrayLike, mask: npt.ArrayLike) -> int:
    """The command of an ego future ``(T, 2)`` in the ego frame (x forward, y left) with its mask."""
    valid = np.flatnonzero(np.asarray(mask, dtype=bool))
    if valid.size == 0:
        return COMMAND_STRAIGHT
    y = float(np.asarray(ego_future)[valid[-1], 1])
    if y <= -COMMAND_LATERAL_M:
        return COMMAND_RIGHT
    if y >= COMMAND_LATERAL_M:
        return COMMAND_LEFT
    return COMMAND_STRAIGHT
