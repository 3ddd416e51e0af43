"""The MuJoCo stand-in for the robots: a node that speaks only standard ROS interfaces (docs/mujoco.md).

Per corner i it takes the push of that corner's robot (geometry_msgs/WrenchStamped on
/piano/corner_i/wrench, frame piano_corner_i) and publishes a sensor_msgs/LaserScan from that corner
(/piano/corner_i/scan); for the body it publishes nav_msgs/Odometry (/piano/odom) and TF (map ->
piano, and the static piano -> piano_corner_i). /piano/reset (std_srvs/Trigger) and /initialpose put the
body back at the start or elsewhere, at rest. Physics follows wall time (times real_time_factor): a
steady timer at `rate` steps the world by the time that has passed, then publishes. Nothing here knows
the piano contract; a Gazebo world or the real robots would take its place.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import LaserScan
from std_srvs.srv import Trigger

from piano_contract import runtime
from piano_sim.world import Pose2D, WorldError, load

from .sim import N_CORNERS, MujocoSim, ScanLayout
from .world import WALL_GROUP, WorldOptions, outward_angles

try:  # not a wheel on these machines (docs/mujoco.md, "TF"); every Jazzy install has it
    from tf2_msgs.msg import TFMessage
except ImportError:  # pragma: no cover - depends on the installation
    TFMessage = None

NODE_NAME = "piano_mujoco"
ODOM_TOPIC = "/piano/odom"
INITIALPOSE_TOPIC = "/initialpose"
RESET_SERVICE = "/piano/reset"  # the object back at the start (the driver's auto_reset calls it)
BIG = 2**31 - 1
MAX_CATCH_UP = 0.25  # s of sim time stepped at most per tick: beyond, the world falls behind wall time
TF_QOS = QoSProfile(depth=100)
TF_STATIC_QOS = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                           reliability=ReliabilityPolicy.RELIABLE)
QOS = QoSProfile(depth=10)  # reliable: matches reliable and best-effort peers alike


def declare_number(node: Node, name: str, default: float, description: str,
                   float_range: tuple[float, float]) -> float:
    """A float parameter that takes an integer too (`-p rate:=20`), checked against its range; the
    value as a float, or a ParameterError naming the parameter."""
    low, high = float_range
    descriptor = ParameterDescriptor(description=f"{description} A number in [{low:g}, {high:g}].",
                                     dynamic_typing=True)
    value = node.declare_parameter(name, default, descriptor).value
    if isinstance(value, bool) or not isinstance(value, int | float) or not low <= value <= high:
        raise runtime.ParameterError(f"parameter {name} = {value!r} refused: must be a number in "
                                     f"[{low:g}, {high:g}]")
    return float(value)


def wrench_topic(i: int) -> str:
    return f"/piano/corner_{i}/wrench"


def scan_topic(i: int) -> str:
    return f"/piano/corner_{i}/scan"


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


class MujocoNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._declare_parameters()
        self.map_frame = self._frame("map_frame")
        self.body_frame = self._frame("body_frame")
        self.corner_frames = [f"{self.body_frame}_corner_{i}" for i in range(N_CORNERS)]
        try:
            scenario = load(self.world_name)
        except WorldError as exc:
            raise runtime.ParameterError(f"parameter world = {self.world_name!r} refused: {exc}") from None
        self.sim = MujocoSim(scenario, self.options, max_force=self.max_force)
        self.layouts = [ScanLayout(o + self.scan_min, o + self.scan_max, self.scan_count, self.range_min,
                                   self.range_max) for o in outward_angles()]
        self._pushes = np.zeros((N_CORNERS, 2))
        self._received = np.full(N_CORNERS, -math.inf)  # steady time of each corner's last wrench
        self.rejected = 0
        self._make_interfaces()
        self._steady = time.monotonic
        self._anchor = (self._steady(), self.sim.time)  # wall time and sim time that belong together
        self.ticks = 0
        self.behind = 0.0  # sim seconds dropped because stepping could not keep up
        walls = int((self.sim.model.geom_group == WALL_GROUP).sum())
        s, spec, start = self.options.scale, scenario.object, scenario.start
        self.get_logger().info(
            f"world {scenario.name}: {walls} wall boxes, object {spec.length * s:g} x {spec.width * s:g} m, "
            f"{self.sim.model.body_mass[self.sim.body]:g} kg at ({start.x * s:g}, {start.y * s:g}); "
            f"{self.rate:g} Hz, timestep {self.options.timestep:g} s"
            + ("" if TFMessage is not None else "; tf2_msgs is not installed: no TF, odometry only"))

    # -- parameters ------------------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        def d(node, name, default, description, **ranges):
            if isinstance(default, float):
                return declare_number(node, name, default, description, ranges["float_range"])
            return runtime.declare(node, name, default, description, **ranges)

        self.world_name = d(self, "world", "", "Scenario YAML path, or a shipped world name (open, room, "
                            "mouse, pteranodon, rooms). Required.")
        scale = d(self, "scale", 1.0, "Metres per scenario unit (lengths of map and object).",
                  float_range=(1e-6, 1e6))
        height = d(self, "height", 0.2, "Height of the object's box, m.", float_range=(1e-4, 100.0))
        wall_height = d(self, "wall_height", 1.0, "Height of the wall boxes, m (above the scan plane at "
                        "height / 2).", float_range=(1e-4, 1000.0))
        mass = d(self, "mass", 0.0, "Object mass, kg; 0: the scenario's object.mass.", float_range=(0.0, 1e6))
        friction = d(self, "friction", 0.5, "Sliding friction coefficient of floor and walls.",
                     float_range=(0.0, 10.0))
        damping = d(self, "damping", 0.0, "Viscous damping of the object's sliding, N s/m (its turning gets "
                    "damping * I / M: one time constant M / damping); 0: none.", float_range=(0.0, 1e9))
        timestep = d(self, "timestep", 0.002, "Physics timestep, s.", float_range=(1e-5, 0.1))
        self.rate = d(self, "rate", 20.0, "Ticks per second (wall time): each steps the physics, then "
                      "publishes odometry, TF and the four scans.", float_range=(0.1, 1000.0))
        self.real_time_factor = d(self, "real_time_factor", 1.0, "Sim seconds per wall second.",
                                  float_range=(0.01, 100.0))
        self.command_timeout = d(self, "command_timeout", 0.5, "A corner's wrench older than this (s, wall "
                                 "time since it came) counts as zero.", float_range=(1e-3, 3600.0))
        self.max_force = d(self, "max_force", 0.0, "Largest push of one corner, N (longer ones are cut to "
                           "it); 0: no limit.", float_range=(0.0, 1e9))
        self.scan_min = d(self, "scan_angle_min", -3 * math.pi / 4, "First beam, rad, from the corner's "
                          "outward diagonal (the scan's angle_min adds that direction).",
                          float_range=(-2 * math.pi, 2 * math.pi))
        self.scan_max = d(self, "scan_angle_max", 3 * math.pi / 4, "Last beam, rad, from the corner's "
                          "outward diagonal.", float_range=(-2 * math.pi, 2 * math.pi))
        self.scan_count = d(self, "scan_count", 271, "Beams per scan.", int_range=(1, 100000))
        self.range_min = d(self, "range_min", 0.0, "The scans' range_min, m.", float_range=(0.0, 1e6))
        self.range_max = d(self, "range_max", 30.0, "The scans' range_max, m: farther walls read inf.",
                           float_range=(1e-6, 1e6))
        self.publish_clock = d(self, "publish_clock", False, "Publish /clock with the physics time and "
                               "stamp everything with it (for use_sim_time peers).")
        d(self, "map_frame", "map", "Fixed frame of odometry and TF.")
        d(self, "body_frame", "piano", "The object's frame; corner frames are <body_frame>_corner_<i>.")
        self._check_ranges(height, wall_height)
        self.options = WorldOptions(scale=scale, height=height, wall_height=wall_height, mass=mass,
                                    friction=friction, timestep=timestep, damping=damping)
        runtime.refuse_changes(self, ["world", "scale", "height", "wall_height", "mass", "friction",
                                      "damping", "timestep", "rate", "real_time_factor", "command_timeout",
                                      "max_force",
                                      "scan_angle_min", "scan_angle_max", "scan_count", "range_min",
                                      "range_max", "publish_clock", "map_frame", "body_frame"])

    def _check_ranges(self, height: float, wall_height: float) -> None:
        if not self.world_name:
            raise runtime.ParameterError("parameter world refused: empty (give a scenario YAML or a shipped "
                                         "world name)")
        if self.scan_max < self.scan_min or (self.scan_count > 1 and self.scan_max == self.scan_min):
            raise runtime.ParameterError(f"parameter scan_angle_max = {self.scan_max} refused: must exceed "
                                         f"scan_angle_min ({self.scan_min}) when scan_count > 1")
        if self.scan_max - self.scan_min > 2 * math.pi + 1e-9:
            raise runtime.ParameterError(f"parameters scan_angle_min, scan_angle_max refused: they span "
                                         f"{self.scan_max - self.scan_min:.4f} rad, more than a turn")
        if self.range_min >= self.range_max:
            raise runtime.ParameterError(f"parameter range_min = {self.range_min} refused: must be below "
                                         f"range_max ({self.range_max})")
        if wall_height <= height / 2:
            raise runtime.ParameterError(f"parameter wall_height = {wall_height} refused: the scans run at "
                                         f"height / 2 = {height / 2:g} m, the walls must rise above it")

    def _frame(self, name: str) -> str:
        value = self.get_parameter(name).value.strip().lstrip("/")
        if not value or any(c.isspace() for c in value):
            raise runtime.ParameterError(f"parameter {name} = {value!r} refused: a frame name needs "
                                         "characters and no spaces")
        return value

    # -- publishers, subscriptions, timer ---------------------------------------------------------
    def _make_interfaces(self) -> None:
        self.odom_pub = self.create_publisher(Odometry, ODOM_TOPIC, QOS)
        self.scan_pubs = [self.create_publisher(LaserScan, scan_topic(i), QOS) for i in range(N_CORNERS)]
        for i in range(N_CORNERS):
            self.create_subscription(WrenchStamped, wrench_topic(i),
                                     lambda msg, i=i: self._on_wrench(i, msg), QOS)
        self.create_subscription(PoseWithCovarianceStamped, INITIALPOSE_TOPIC, self._on_initialpose, QOS)
        self.create_service(Trigger, RESET_SERVICE, self._on_reset)
        self.clock_pub = self.create_publisher(ClockMsg, "/clock", QOS) if self.publish_clock else None
        self.tf_pub = self.create_publisher(TFMessage, "/tf", TF_QOS) if TFMessage else None
        if TFMessage is not None:
            self.tf_static_pub = self.create_publisher(TFMessage, "/tf_static", TF_STATIC_QOS)
            self.tf_static_pub.publish(TFMessage(transforms=self._corner_transforms()))
        self._odom = Odometry()
        self._odom.header.frame_id = self.map_frame
        self._odom.child_frame_id = self.body_frame
        self._scans = [self._scan_message(i) for i in range(N_CORNERS)]
        # a steady timer: physics follows wall time even when this node's ROS clock is sim time
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.timer = self.create_timer(1.0 / self.rate, self._tick, clock=steady)

    def _corner_transforms(self) -> list[TransformStamped]:
        stamp = self._stamp()
        out = []
        for i, (cx, cy) in enumerate(self.sim.corners):
            t = TransformStamped()
            t.header.stamp = stamp
            t.header.frame_id = self.body_frame
            t.child_frame_id = self.corner_frames[i]
            t.transform.translation.x, t.transform.translation.y = float(cx), float(cy)
            t.transform.rotation.w = 1.0
            out.append(t)
        return out

    def _scan_message(self, i: int) -> LaserScan:
        layout = self.layouts[i]
        msg = LaserScan()
        msg.header.frame_id = self.corner_frames[i]
        msg.angle_min, msg.angle_max = float(layout.angle_min), float(layout.angle_max)
        msg.angle_increment = float(layout.increment)
        msg.time_increment = 0.0  # all beams at once
        msg.scan_time = 1.0 / self.rate
        msg.range_min, msg.range_max = float(layout.range_min), float(layout.range_max)
        return msg

    # -- input -----------------------------------------------------------------------------------
    def _on_wrench(self, i: int, msg: WrenchStamped) -> None:
        frame = msg.header.frame_id.lstrip("/")
        fx, fy = msg.wrench.force.x, msg.wrench.force.y
        if frame not in ("", self.corner_frames[i], self.body_frame):
            self._reject(wrench_topic(i), f"frame {frame!r} is not {self.corner_frames[i]!r}")
        elif not (math.isfinite(fx) and math.isfinite(fy)):
            self._reject(wrench_topic(i), "force is not finite")
        else:
            self._pushes[i] = fx, fy
            self._received[i] = self._steady()

    def _reject(self, topic: str, reason: str) -> None:
        self.rejected += 1
        self.get_logger().warning(f"{topic}: ignored a message: {reason}", throttle_duration_sec=5.0)

    def _on_initialpose(self, msg: PoseWithCovarianceStamped) -> None:
        frame = msg.header.frame_id.lstrip("/")
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
        if frame not in ("", self.map_frame):
            self._reject(INITIALPOSE_TOPIC, f"frame {frame!r} is not {self.map_frame!r}")
        elif not all(math.isfinite(v) for v in (p.x, p.y, yaw)):
            self._reject(INITIALPOSE_TOPIC, "pose is not finite")
        else:
            self._reset(Pose2D(p.x, p.y, yaw))

    def _on_reset(self, request, response):
        self._reset(None)
        x, y, yaw = self.sim.pose()
        response.success, response.message = True, f"at ({x:g}, {y:g}, yaw {yaw:g}), at rest"
        return response

    def _reset(self, pose: Pose2D | None) -> None:
        """The body at pose (the scenario's start when None), at rest; pushes forgotten until the next."""
        self.sim.reset(pose)
        self._pushes[:] = 0.0
        self._received[:] = -math.inf

    # -- the tick ----------------------------------------------------------------------------------
    def _tick(self) -> None:
        now = self._steady()
        stale = now - self._received > self.command_timeout
        for i in range(N_CORNERS):
            fx, fy = (0.0, 0.0) if stale[i] else self._pushes[i]
            self.sim.set_push(i, fx, fy)
        self.sim.step(self._steps_due(now))
        self.ticks += 1
        self._publish()

    def _steps_due(self, now: float) -> int:
        wall0, sim0 = self._anchor
        target = sim0 + (now - wall0) * self.real_time_factor
        lag = target - self.sim.time
        if lag > MAX_CATCH_UP:  # stepping cannot keep up (or the process was paused): drop the excess
            self.behind += lag - MAX_CATCH_UP
            self._anchor = (wall0, sim0 - (lag - MAX_CATCH_UP))
            lag = MAX_CATCH_UP
        return max(0, int(lag / self.sim.timestep + 0.5))

    def _stamp(self):
        if self.publish_clock:
            ns = int(round(self.sim.time * 1e9))
            return Time(sec=ns // 10**9, nanosec=ns % 10**9)
        return self.get_clock().now().to_msg()

    def _publish(self) -> None:
        stamp = self._stamp()
        if self.clock_pub is not None:
            self.clock_pub.publish(ClockMsg(clock=stamp))
        x, y, yaw = self.sim.pose()
        vx, vy, wz = self.sim.twist()
        qx, qy, qz, qw = yaw_quaternion(yaw)
        odom = self._odom
        odom.header.stamp = stamp
        pose = odom.pose.pose
        pose.position.x, pose.position.y = x, y
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = qx, qy, qz, qw
        odom.twist.twist.linear.x, odom.twist.twist.linear.y, odom.twist.twist.angular.z = vx, vy, wz
        self.odom_pub.publish(odom)
        if self.tf_pub is not None:
            t = TransformStamped()
            t.header.stamp, t.header.frame_id, t.child_frame_id = stamp, self.map_frame, self.body_frame
            t.transform.translation.x, t.transform.translation.y = x, y
            r = t.transform.rotation
            r.x, r.y, r.z, r.w = qx, qy, qz, qw
            self.tf_pub.publish(TFMessage(transforms=[t]))
        for i, msg in enumerate(self._scans):
            msg.header.stamp = stamp
            msg.ranges = self.sim.scan(i, self.layouts[i]).tolist()
            self.scan_pubs[i].publish(msg)

    def save(self) -> None:
        """Called by runtime.run_node when the spin ends: how far the physics fell behind wall time."""
        self.get_logger().info(f"{self.ticks} ticks, physics time {self.sim.time:.3f} s; {self.behind:.3f} s "
                               f"of physics dropped (ticks more than {MAX_CATCH_UP:g} s of physics apart)")


def main(args=None) -> int:
    return runtime.run_node(MujocoNode, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
