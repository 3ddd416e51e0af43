"""A corner's five ranges out of a sensor_msgs/LaserScan, by angle (no rclpy).

The rays' angles are body-frame angles (piano_sim's env.ray_angles); a corner's scan is in frame
piano_corner_{i}, which has the body frame's axes, so a ray's angle is a scan angle up to a whole
turn. The beam for angle a is round((a - angle_min) / angle_increment), for whatever angle_min,
increment (negative too) and count the scan has; a ray outside the fan is a ScanLayoutError.
Readings follow REP 117: +inf, NaN and finite values outside [range_min, range_max] say nothing is
seen (inf); -inf means too close to measure (0). Beyond the contract's range_max a range is inf too,
as the simulator reports it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from piano_contract.encoding import RAY_OFFSETS
from piano_sim.physics import PUSH_ANGLES

TWO_PI = 2.0 * math.pi


class ScanLayoutError(ValueError):
    """A scan whose fan does not hold every ray; str() is one line."""


def ray_angles() -> np.ndarray:
    """(4, 5) body-frame angles of every corner's rays, as piano_sim.env.PianoEnv.ray_angles."""
    return PUSH_ANGLES[:, None] + RAY_OFFSETS[None, :]


@dataclass(frozen=True)
class Layout:
    """What decides the beams: a scan's angle_min, angle_increment and number of ranges."""

    angle_min: float
    angle_increment: float
    count: int


def beam_indices(angles: np.ndarray, layout: Layout) -> np.ndarray:
    """The beam index of each angle (radians, any turn); ScanLayoutError if one is outside the fan."""
    inc, count, start = layout.angle_increment, layout.count, layout.angle_min
    if not (math.isfinite(inc) and math.isfinite(start)) or inc == 0.0 or count < 1:
        raise ScanLayoutError(f"unusable layout (angle_min {start:g}, angle_increment {inc:g}, "
                              f"{count} ranges)")
    end = start + inc * (count - 1)
    lo, hi = min(start, end), max(start, end)
    slack = abs(inc) / 2.0 + 1e-9  # a beam covers half an increment either side
    out = np.empty(len(angles), dtype=np.int64)
    for n, a in enumerate(np.asarray(angles, dtype=np.float64)):
        turned = a + TWO_PI * math.ceil((lo - slack - a) / TWO_PI)  # the smallest turn of a at or above lo
        index = math.floor((turned - start) / inc + 0.5)  # round half up: ties go one way
        if turned > hi + slack or not 0 <= index < count:
            raise ScanLayoutError(f"ray {n} at {a:+.4f} rad is outside the fan [{lo:+.4f}, {hi:+.4f}] rad "
                                  f"(angle_min {start:g}, angle_increment {inc:g}, {count} ranges)")
        out[n] = index
    return out


def select(ranges, indices: np.ndarray, range_min: float, range_max: float, cap: float) -> np.ndarray:
    """The chosen beams' ranges as the Observation carries them (float32, inf = nothing within cap)."""
    values = np.asarray(ranges, dtype=np.float64)[indices]
    out = np.full(len(values), np.inf)
    valid = np.isfinite(values) & (values >= range_min) & (values <= range_max)
    out[valid] = values[valid]
    out[np.isneginf(values)] = 0.0  # REP 117: -inf = an object closer than the sensor can measure
    out[out > cap] = np.inf
    return out.astype(np.float32)


class BeamCache:
    """Beam indices per layout (a scan's layout seldom changes: computed once per layout seen)."""

    def __init__(self, angles: np.ndarray) -> None:
        self.angles = np.asarray(angles, dtype=np.float64)
        self._known: dict[Layout, np.ndarray | ScanLayoutError] = {}

    def indices(self, layout: Layout) -> np.ndarray:
        found = self._known.get(layout)
        if found is None:
            try:
                found = beam_indices(self.angles, layout)
            except ScanLayoutError as exc:
                found = exc
            self._known[layout] = found
        if isinstance(found, ScanLayoutError):
            raise found
        return found
