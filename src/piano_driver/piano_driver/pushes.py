"""A command's pushes as the four robots' forces (no rclpy).

Corner action a (0..3) pushes along PUSH_SIGNS[a] / sqrt(2) in the body frame (pi/4, 3pi/4, -3pi/4,
-pi/4, piano_sim.physics), so a robot at corner i gets force push_force * force * that direction in
frame piano_corner_{i} (the body frame's axes at the corner); `force` is the command's magnitude f
(1 in the project's graph). Zero force is the stop command.
"""

from __future__ import annotations

import math

import numpy as np

from piano_sim.physics import N_CORNERS, PUSH_SIGNS

ZERO = np.zeros((N_CORNERS, 2))
ZERO.setflags(write=False)


def corner_forces(push, push_force: float, force: float = 1.0) -> np.ndarray:
    """(4, 2) body-frame forces (N) of the corners' actions `push` (4 values in 0..3)."""
    actions = np.asarray(push, dtype=np.int64).reshape(N_CORNERS)
    if ((actions < 0) | (actions >= len(PUSH_SIGNS))).any():
        raise ValueError(f"corner actions must be 0..3, got {actions.tolist()}")
    return PUSH_SIGNS[actions] * (push_force * force / math.sqrt(2.0))
