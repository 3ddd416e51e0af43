"""The object's planar pose from nav_msgs/Odometry or from TF transforms (no rclpy).

yaw_of: the yaw of a quaternion (the ZYX convention), tolerant of the small roll and pitch a real
or simulated object on a floor shows. FrameTree keeps the latest transform of every TF edge, and
composes map -> ... -> object in the plane: the chain a robot's TF gives (map -> odom -> piano), not
only a direct map -> piano. Its age is that of the oldest dynamic edge on the chain (static edges,
from /tf_static, never age).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .outcome import Pose

MAX_DEPTH = 32


class PoseError(ValueError):
    """A pose message that cannot be used; str() is one line."""


def yaw_of(x: float, y: float, z: float, w: float) -> float:
    values = (x, y, z, w)
    if not all(math.isfinite(v) for v in values):
        raise PoseError("orientation is not finite")
    if math.sqrt(sum(v * v for v in values)) < 1e-9:
        raise PoseError("orientation is a zero quaternion")
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def planar(px: float, py: float, qx: float, qy: float, qz: float, qw: float) -> Pose:
    if not (math.isfinite(px) and math.isfinite(py)):
        raise PoseError("position is not finite")
    return Pose(float(px), float(py), yaw_of(qx, qy, qz, qw))


def compose(a: Pose, b: Pose) -> Pose:
    """b expressed in a's parent: a * b."""
    c, s = math.cos(a.theta), math.sin(a.theta)
    return Pose(a.x + c * b.x - s * b.y, a.y + s * b.x + c * b.y, a.theta + b.theta)


@dataclass
class _Edge:
    parent: str
    pose: Pose  # the child's pose in the parent's frame
    received: float  # when it came (the driver's clock), inf for a static edge


class FrameTree:
    def __init__(self) -> None:
        self._edges: dict[str, _Edge] = {}  # by child frame: a TF tree has one parent per frame

    def set(self, parent: str, child: str, pose: Pose, received: float, static: bool = False) -> None:
        self._edges[child.lstrip("/")] = _Edge(parent.lstrip("/"), pose, math.inf if static else received)

    def lookup(self, target: str, source: str) -> tuple[Pose, float] | None:
        """(source's pose in target, when the oldest dynamic edge came), or None without a chain."""
        target, frame = target.lstrip("/"), source.lstrip("/")
        pose, received = Pose(0.0, 0.0, 0.0), math.inf
        for _ in range(MAX_DEPTH):
            if frame == target:
                return pose, received
            edge = self._edges.get(frame)
            if edge is None:
                return None
            pose = compose(edge.pose, pose)
            received = min(received, edge.received)
            frame = edge.parent
        return None
