"""The MuJoCo world stepped: corner pushes in, pose, twist and laser scans out. Plain Python (no rclpy).

A push is a force (fx, fy) in the body frame at one of the four corners, held until changed; every
physics step turns it into the world frame at the current heading and applies it at the corner point
(force on the body plus the moment r x F about its centre, through xfrc_applied). Scans are MuJoCo
ray casts from a corner point, horizontal at the body's mid-height, against the wall geoms only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from piano_sim.world import Pose2D, Scenario

from .world import BODY_NAME, DEFAULT_OPTIONS, WALL_GROUP, WorldOptions, corners, mjcf

N_CORNERS = 4


@dataclass(frozen=True)
class ScanLayout:
    """Beams of a scan in the corner's frame (axes parallel to the body's): count beams from angle_min
    to angle_max (rad) inclusive, ranges in [range_min, range_max] metres."""

    angle_min: float
    angle_max: float
    count: int
    range_min: float = 0.0
    range_max: float = 30.0

    @property
    def increment(self) -> float:
        return (self.angle_max - self.angle_min) / (self.count - 1) if self.count > 1 else 0.0

    def angles(self) -> np.ndarray:
        return self.angle_min + self.increment * np.arange(self.count)


class MujocoSim:
    """One scenario's world in MuJoCo (see piano_mujoco.world for what it builds)."""

    def __init__(self, scenario: Scenario, options: WorldOptions = DEFAULT_OPTIONS, max_force: float = 0.0):
        self.scenario = scenario
        self.options = options
        self.xml = mjcf(scenario, options)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        self.body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, BODY_NAME)
        self.corners = corners(scenario, options.scale)
        self.max_force = max_force  # N per corner, 0: no limit
        self.pushes = np.zeros((N_CORNERS, 2))
        self._geomgroup = np.zeros(6, dtype=np.uint8)
        self._geomgroup[WALL_GROUP] = 1
        walls = self.model.geom_group == WALL_GROUP
        self._wall_lo = (self.model.geom_pos[walls, :2] - self.model.geom_size[walls, :2]).copy()
        self._wall_hi = (self.model.geom_pos[walls, :2] + self.model.geom_size[walls, :2]).copy()
        self.reset()

    # -- state -----------------------------------------------------------------------------------
    def reset(self, pose: Pose2D | None = None) -> None:
        """Back to the scenario's start (or to pose, metres and rad), at rest, pushes zero; the physics
        time goes on (a clock taken from it never runs backwards)."""
        now = self.data.time
        mujoco.mj_resetDataKeyframe(self.model, self.data, 0)
        self.data.time = now
        if pose is not None:
            self.data.qpos[[0, 1, 3]] = pose.x, pose.y, pose.theta
        self.pushes[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def timestep(self) -> float:
        return float(self.model.opt.timestep)

    def pose(self) -> tuple[float, float, float]:
        """(x, y, yaw) of the body's centre in the map frame (metres, rad in (-pi, pi])."""
        x, y, _, yaw = self.data.qpos
        return float(x), float(y), math.atan2(math.sin(yaw), math.cos(yaw))

    def twist(self) -> tuple[float, float, float]:
        """(vx, vy, wz) in the body frame (REP 105's child frame): m/s and rad/s."""
        vx, vy, _, wz = self.data.qvel
        c, s = math.cos(self.data.qpos[3]), math.sin(self.data.qpos[3])
        return float(c * vx + s * vy), float(-s * vx + c * vy), float(wz)

    def corner_points(self) -> np.ndarray:
        """World-frame (x, y) of the four corners."""
        x, y, yaw = self.pose()
        c, s = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, -s], [s, c]])
        return np.array([x, y]) + self.corners @ rot.T

    # -- pushes and stepping ---------------------------------------------------------------------
    def set_push(self, corner: int, fx: float, fy: float) -> None:
        """Corner's push, body frame, newtons; longer than max_force is cut to it (same direction)."""
        force = np.array([fx, fy], dtype=float)
        if not np.isfinite(force).all():
            raise ValueError(f"push of corner {corner} is not finite: {force.tolist()}")
        norm = float(np.hypot(*force))
        if self.max_force > 0 and norm > self.max_force:
            force *= self.max_force / norm
        self.pushes[corner] = force

    def body_wrench(self) -> tuple[float, float, float]:
        """Resultant (Fx, Fy) and moment Mz of the pushes, body frame: F = sum f_i, M = sum r_i x f_i."""
        f = self.pushes.sum(axis=0)
        r = self.corners
        moment = float((r[:, 0] * self.pushes[:, 1] - r[:, 1] * self.pushes[:, 0]).sum())
        return float(f[0]), float(f[1]), moment

    def step(self, n: int = 1) -> None:
        fx, fy, moment = self.body_wrench()
        frc = self.data.xfrc_applied[self.body]
        for _ in range(n):
            yaw = self.data.qpos[3]
            c, s = math.cos(yaw), math.sin(yaw)
            # the moment r x F of a planar push is the same in body and world frames
            frc[:] = (c * fx - s * fy, s * fx + c * fy, 0.0, 0.0, 0.0, moment)
            mujoco.mj_step(self.model, self.data)

    # -- scans -----------------------------------------------------------------------------------
    def scan(self, corner: int, layout: ScanLayout) -> np.ndarray:
        """Ranges (float32, metres) of corner's beams against the walls, as REP 117 says: inf where nothing
        is hit within range_max, -inf where a wall is closer than range_min. A corner inside a wall (pressed
        into it) reads 0 on every beam (-inf when range_min > 0)."""
        point = self.corner_points()[corner]
        ranges = np.full(layout.count, np.inf, dtype=np.float32)
        if self._inside_wall(point):
            ranges[:] = 0.0 if layout.range_min <= 0 else -np.inf
            return ranges
        angles = self.pose()[2] + layout.angles()
        vec = np.zeros((layout.count, 3))
        vec[:, 0], vec[:, 1] = np.cos(angles), np.sin(angles)
        dist = np.empty(layout.count)
        geomid = np.empty(layout.count, dtype=np.int32)
        origin = np.array([point[0], point[1], self.data.xpos[self.body, 2]])
        mujoco.mj_multiRay(self.model, self.data, origin, vec.ravel(), self._geomgroup, 1, self.body,
                           geomid, dist, None, layout.count, layout.range_max)
        hit = (geomid >= 0) & (dist >= 0) & (dist <= layout.range_max)
        ranges[hit] = dist[hit]
        ranges[ranges < layout.range_min] = -np.inf
        return ranges

    def _inside_wall(self, point: np.ndarray) -> bool:
        return bool(((self._wall_lo < point) & (point < self._wall_hi)).all(axis=1).any())
