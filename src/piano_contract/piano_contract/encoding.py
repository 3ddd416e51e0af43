"""Encodings every node agrees on, independent of ROS: sensor levels and the peer bit.

Ranges travel as float32 (sensor_msgs/LaserScan); levels are always computed from the float32
value, in the node graph and in the in-process trainer alike, so both quantise identically.
"""

from __future__ import annotations

import numpy as np

SENSOR_RANGE = 30.0  # paper section 4: range 30, for its 40 x 20 object (a scenario's: piano_sim.lengths)
SENSOR_LEVELS = 6  # "sensibility = 6 levels": 0 = touching ... 5 = nothing within range
RAYS_PER_CORNER = 5
RAY_OFFSETS = np.deg2rad([-90.0, -45.0, 0.0, 45.0, 90.0])  # around the corner's outward diagonal


def quantise(ranges: np.ndarray, max_range: float = SENSOR_RANGE, levels: int = SENSOR_LEVELS) -> np.ndarray:
    """Ranges (any shape) -> levels 0..levels-1: equal bins over [0, max_range); beyond or inf -> top."""
    bins = levels - 1
    scaled = np.asarray(ranges, dtype=np.float32).astype(np.float64) * (bins / max_range)
    return np.minimum(np.floor(scaled), bins).astype(np.int64)  # floor(inf) = inf -> top level


def obstacle_bits(levels: np.ndarray, levels_count: int = SENSOR_LEVELS) -> np.ndarray:
    """The bit each corner tells its peers (levels: (..., rays)): 1 when it senses an obstacle
    closer than the top level."""
    return (np.asarray(levels).min(axis=-1) < levels_count - 1).astype(np.int64)


def obstacle_bit(levels: np.ndarray, levels_count: int = SENSOR_LEVELS) -> int:
    """One corner's bit (levels: (rays,))."""
    return int(obstacle_bits(levels, levels_count))


def peer_bits(own_bits: np.ndarray) -> np.ndarray:
    """What each corner hears: 1 when any *other* corner's bit is 1."""
    own = np.asarray(own_bits, dtype=np.int64)
    return ((own.sum() - own) > 0).astype(np.int64)
