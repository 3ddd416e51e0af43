"""The corner sensor rays as a visualization_msgs/MarkerArray, serialized once and patched per step.

Filling and serializing a MarkerArray of four LINE_LIST markers (40 points, 40 colours) costs rclpy
about 0.28 ms, the viz node's largest cost per step; publishing bytes costs a few microseconds. The
message's shape never changes (per corner: the five rays' start and end points and their colours),
so each step writes only the stamps, the points and the colours into a copy of the serialized
message. Where each of those values sits in the bytes is found by serializing the message with
distinct sentinel values in them: rclpy's own serializer lays the bytes out, this module only reads
the byte order from the CDR encapsulation header. The serializer leaves CDR's alignment padding
uninitialised, so stale bytes there may repeat a sentinel: the message is serialized twice, with
two random sets of sentinels, and a field's offset is the one aligned offset holding its sentinel
in both.
"""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point
from rclpy.serialization import serialize_message
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from piano_contract import names
from piano_contract.encoding import RAY_OFFSETS, SENSOR_LEVELS, quantise

from .physics import PUSH_ANGLES

CORNERS = 4
RAYS = len(RAY_OFFSETS)
VERTICES = 2 * RAYS  # LINE_LIST: a start and an end point per ray
RAYS_Z = 0.4  # above the map (z = 0), which a viewer draws opaque


def level_colours(levels: int = SENSOR_LEVELS) -> np.ndarray:
    """(levels, 4) RGBA: red (0 = touching) through yellow to green (nothing within range)."""
    t = np.clip(np.arange(levels) / max(1, levels - 1), 0.0, 1.0)
    return np.stack([np.minimum(1.0, 2.0 * (1.0 - t)), np.minimum(1.0, 2.0 * t),
                     np.full(levels, 0.1), np.ones(levels)], axis=1).astype(np.float32)


LEVEL_COLOURS = level_colours()


def ray_vertices(corners, theta: float, ranges, range_max: float) -> tuple[np.ndarray, np.ndarray]:
    """The LINE_LIST vertices (4, 10, 2) and their levels (4, 10) of the 20 rays: ray j of corner i
    starts at corners[i], heads theta + PUSH_ANGLES[i] + RAY_OFFSETS[j] (the corner's outward
    diagonal, as the simulator casts it), and ends at its range (range_max where nothing is hit)."""
    corners = np.asarray(corners, dtype=np.float64).reshape(CORNERS, 2)
    ranges = np.asarray(ranges, dtype=np.float32).reshape(CORNERS, RAYS)
    levels = quantise(ranges, range_max)
    lengths = np.where(np.isfinite(ranges), ranges.astype(np.float64), range_max)
    angles = theta + PUSH_ANGLES[:, None] + RAY_OFFSETS[None, :]
    ends = corners[:, None, :] + lengths[..., None] * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    vertices = np.empty((CORNERS, VERTICES, 2))
    vertices[:, 0::2] = corners[:, None, :]
    vertices[:, 1::2] = ends
    return vertices, np.repeat(levels, 2, axis=1)


RAY_WIDTH = 0.8  # world units, for the paper's 40 x 20 object (the viz node scales it with the object)


def make_marker_array(z: float = RAYS_Z, width: float = RAY_WIDTH) -> MarkerArray:
    """The message's fixed part: one LINE_LIST per corner in frame map, namespace "rays", drawn at
    height z (the marker's pose; the points' own z is 0), lines `width` wide."""
    markers = MarkerArray()
    for i in range(CORNERS):
        m = Marker()
        m.header.frame_id = names.MAP_FRAME
        m.ns, m.id, m.type, m.action = "rays", i, Marker.LINE_LIST, Marker.ADD
        m.pose.position.z = float(z)
        m.pose.orientation.w = 1.0
        m.scale.x = float(width)
        m.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
        m.frame_locked = False
        m.lifetime = Duration()
        m.points = [Point() for _ in range(VERTICES)]
        m.colors = [ColorRGBA() for _ in range(VERTICES)]
        markers.markers.append(m)
    return markers


def _sentinel(base: int, kind: int, i: int, j: int, field: int) -> float:
    """A value no other field of the message holds, exact in float32 (< 2**24) and float64."""
    return float(base + kind * 100_000 + i * 1_000 + j * 10 + field)


def _sentinel_template(base: int, z: float = RAYS_Z, width: float = RAY_WIDTH) -> bytes:
    message = make_marker_array(z, width)
    for i, m in enumerate(message.markers):
        m.header.stamp.sec = int(_sentinel(base, 0, i, 0, 0))
        m.header.stamp.nanosec = int(_sentinel(base, 0, i, 0, 1))
        for j in range(VERTICES):
            p, c = m.points[j], m.colors[j]
            p.x, p.y = _sentinel(base, 1, i, j, 0), _sentinel(base, 1, i, j, 1)
            c.r, c.g, c.b, c.a = (_sentinel(base, 2, i, j, f) for f in range(4))
    return serialize_message(message)


class RayMarkerBytes:
    """The serialized rays message; fill() writes one observation's rays into it and returns bytes."""

    def __init__(self, z: float = RAYS_Z, width: float = RAY_WIDTH) -> None:
        # Two bases, multiples of 250,000 below 2**24 - 250,000: each set of sentinels spans < 210,000.
        bases = [int(b) * 250_000 for b in np.random.default_rng().choice(np.arange(1, 66), 2, replace=False)]
        first, second = (_sentinel_template(b, z, width) for b in bases)
        if len(first) != len(second):
            raise RuntimeError("rays template: two serializations of the message differ in length")
        order = "<" if first[1] == 1 else ">"  # CDR encapsulation: 0x0001 little endian, 0x0000 big
        self._template = bytearray(first)
        find = _Finder(first, second, bases, order)
        # Views of the buffer at the alignments CDR gives these fields (relative to the 4-byte header).
        self._stamp_index = np.array([[find.index((0, i, 0, f), "u4") for f in range(2)]
                                      for i in range(CORNERS)])
        self._point_index = np.array([[[find.index((1, i, j, f), "f8") for f in range(2)]
                                       for j in range(VERTICES)] for i in range(CORNERS)])
        self._colour_index = np.array([[[find.index((2, i, j, f), "f4") for f in range(4)]
                                        for j in range(VERTICES)] for i in range(CORNERS)])
        self._f8, self._f4, self._u4 = (_view(self._template, order, t) for t in ("f8", "f4", "u4"))
        # The sentinels are overwritten before the first fill: the points' z stays 0, the colours' alpha 1.
        self._f8[self._point_index] = 0.0
        self._f4[self._colour_index] = 1.0

    def fill(self, stamp_ns: int, vertices: np.ndarray, levels: np.ndarray) -> bytes:
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        self._u4[self._stamp_index[:, 0]] = sec
        self._u4[self._stamp_index[:, 1]] = nanosec
        self._f8[self._point_index] = vertices
        self._f4[self._colour_index] = LEVEL_COLOURS[levels]
        return bytes(self._template)


def _view(data, order: str, dtype: str) -> np.ndarray:
    """data as an array of dtype at the alignment CDR gives it: float64 relative to the 4-byte
    encapsulation header, 4-byte types from the start (the header is 4 bytes)."""
    size = int(dtype[1])
    start = 4 if size == 8 else 0
    return np.frombuffer(data, dtype=f"{order}{dtype}", offset=start, count=(len(data) - start) // size)


class _Finder:
    """Where each field sits in the serialized message, as an index into the aligned view."""

    def __init__(self, first: bytes, second: bytes, bases: list[int], order: str) -> None:
        self.serialized, self.bases, self.order = (first, second), bases, order

    def index(self, key: tuple[int, int, int, int], dtype: str) -> int:
        both = np.ones(1, dtype=bool)
        for data, base in zip(self.serialized, self.bases, strict=True):
            both = both & (_view(data, self.order, dtype) == _sentinel(base, *key))
        found = np.flatnonzero(both)
        if len(found) != 1:
            raise RuntimeError(f"rays template: field {key} found at {len(found)} aligned offsets, not 1")
        return int(found[0])
