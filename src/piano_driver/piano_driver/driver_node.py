"""The robot driver node: the simulator's place in the graph, robots behind standard interfaces.

    ros2 run piano_driver driver_node --ros-args --params-file <run>/params.yaml -r __node:=piano_sim

Piano side (docs/interfaces.md), as piano_sim's sim_node with one copy (N = 1): /piano/map once,
/piano/start, one /piano/observation per step, /clock, /piano/command in. Robot side, per corner i:
/piano/corner_{i}/wrench out (geometry_msgs/WrenchStamped, frame piano_corner_{i}), and in
/piano/corner_{i}/scan (sensor_msgs/LaserScan) and /piano/odom (nav_msgs/Odometry, map -> piano) or
TF. Every name is a plain topic name: remap with --ros-args -r. Runs in wall time at `rate` Hz
(core.DriverCore); the outcome comes from the reported poses (outcome.py).
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import OccupancyGrid, Odometry
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan
from std_srvs.srv import Trigger

from piano_contract import codec, health, names, runtime
from piano_interfaces.msg import Command, Observation
from piano_sim.lengths import effective_lengths
from piano_sim.world import WorldError, load

from . import scan
from .core import DriverCore, Readings, Settings, StepRecord
from .outcome import MotionModel, default_thresholds
from .pose import FrameTree, PoseError, planar

BIG = 2**31 - 1
ODOM_TOPIC = "/piano/odom"
RESET_SERVICE = "/piano/reset"  # the stand-in's (auto_reset): put the object back at the start
WRENCH_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)  # a best-effort robot matches it too
TF_STATIC_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)


def wrench_topic(corner: int) -> str:
    return f"/piano/corner_{corner}/wrench"


def scan_topic(corner: int) -> str:
    return f"/piano/corner_{corner}/scan"


def corner_frame(corner: int) -> str:
    return f"piano_corner_{corner}"


def _refuse(name: str, value, reason: str) -> runtime.ParameterError:
    return runtime.ParameterError(f"parameter {name} = {value!r} refused: {reason}")


class DriverNode(Node):
    def __init__(self, **kwargs):
        super().__init__(kwargs.pop("node_name", names.SIM_NODE), **kwargs)
        self._declare()
        self.rejects = codec.Rejects(self.get_logger())
        self.health = health.Health(self, self.rejects)
        self.readings = Readings()
        self.beams = [scan.BeamCache(angles) for angles in scan.ray_angles()]
        self._bad_layouts: set[tuple[int, scan.Layout]] = set()
        self._last_stamp = {}  # topic -> header stamp (ns) of the last message taken
        self._tf = FrameTree()
        self._reset_future = None
        self._reset_asked = -math.inf
        self._announced_reset = -1
        self._make_endpoints()
        self.map_pub.publish(codec.map_message(self.scenario.map))
        self.get_logger().info(f"scenario {self.scenario.name}: driving one object at {self.rate:g} Hz, "
                               f"{self.core.s.episodes} training + {self.core.s.eval_episodes} evaluation "
                               f"episodes, waiting for {names.START_SERVICE}")

    # -- parameters -------------------------------------------------------------------------------
    def _declare(self) -> None:
        d = runtime.declare
        scenario = d(self, "scenario", "", "Scenario YAML path or shipped world name: the map, the start, "
                     "the goal and the object (required).")
        episodes = d(self, "episodes", 1000, "Training episodes (learning on).", int_range=(0, BIG))
        eval_episodes = d(self, "eval_episodes", 1, "Evaluation episodes after training (learning off).",
                          int_range=(0, BIG))
        max_steps = d(self, "max_steps", 5000, "Steps after which an episode is truncated.",
                      int_range=(1, BIG))
        d(self, "seed", 0, "Accepted from the run's params.yaml; a real object has no randomness to seed.",
          int_range=(0, BIG))
        envs = d(self, "envs", 1, "Copies of the world: a driver drives one object, so only 1.",
                 int_range=(0, codec.MAX_COPIES))
        step_period = d(self, "step_period", 0.1, "Observation k is stamped k * step_period (the contract's "
                        "step clock, not wall time).", float_range=(1e-6, 3600.0))
        step_length = d(self, "step_length", 0.0, "The model's step (world units): the default move "
                        "threshold is 5% of it; 0 = the scenario's (docs/worlds.md#lengths).",
                        float_range=(0.0, 1e6))
        clock_period = d(self, "clock_period", 0.0, "Step-clock time between two /clock messages, s (0 = one "
                         "per observation).", float_range=(0.0, 3600.0))
        self.rate = d(self, "rate", 10.0, "Control rate, Hz of wall time: pushes are applied, held and "
                      "observed at this rate.", float_range=(0.1, 1000.0))
        push_force = d(self, "push_force", 1.0, "Force of one corner's push, N (times the command's force).",
                       float_range=(1e-9, 1e6))
        push_periods = d(self, "push_periods", 1, "Control periods a step's pushes act before the step is "
                         "observed.", int_range=(1, 100000))
        settle_periods = d(self, "settle_periods", 1, "Control periods of zero force after the pushes before "
                           "the step is observed: the robots' latency, the object coming to rest.",
                           int_range=(0, 100000))
        sensor_timeout = d(self, "sensor_timeout", 0.5, "Age (wall s) past which a pose or scan is stale: no "
                           "push, no observation until it is fresh.", float_range=(1e-3, 3600.0))
        command_timeout = d(self, "command_timeout", 1.0, "Wall s waiting for a command after which a "
                            "diagnostic says the graph is silent (the robots stand still from each "
                            "observation until its command).", float_range=(1e-3, 3600.0))
        self.pose_source = d(self, "pose_source", "odom", "Where the object's pose comes from: odom "
                             f"({ODOM_TOPIC}, nav_msgs/Odometry) or tf (/tf, /tf_static).")
        self.map_frame = d(self, "map_frame", names.MAP_FRAME, "The fixed frame of the pose.")
        self.object_frame = d(self, "object_frame", "piano", "The object's body frame (odometry child "
                              "frame, TF frame).")
        self.scale = d(self, "scale", 1.0, "Metres per world unit: the robots' poses and ranges (metres) are "
                       "divided by it into the scenario's units (as the MuJoCo stand-in's scale).",
                       float_range=(1e-9, 1e9))
        range_max = d(self, "range_max", 0.0, "The contract's range_max (world units): a range beyond it is "
                      "inf (nothing within range), as the corners quantise; 0 = the scenario's sensor range.",
                      float_range=(0.0, 1e9))
        self.auto_reset = d(self, "auto_reset", False, f"At an episode's end call {RESET_SERVICE} "
                            "(std_srvs/Trigger) of a stand-in that puts the object back; else wait for "
                            "~/reset_episode.")
        if envs != 1:
            raise _refuse("envs", envs, "the driver drives one object (N = 1)")
        if self.pose_source not in ("odom", "tf"):
            raise _refuse("pose_source", self.pose_source, "must be odom or tf")
        if not scenario:
            raise _refuse("scenario", scenario, "empty (give a scenario YAML or a shipped world name)")
        if episodes + eval_episodes < 1:
            raise runtime.ParameterError("parameters episodes and eval_episodes refused: the run needs at "
                                         "least one episode")
        try:
            self.scenario = load(scenario)
        except WorldError as exc:
            raise _refuse("scenario", scenario, str(exc)) from None
        spec = self.scenario.object
        lengths = effective_lengths(self.scenario, step_length=step_length, sensor_range=range_max)
        step_length, range_max = lengths.step_length, lengths.sensor_range
        move, turn = default_thresholds(step_length, spec)
        move = d(self, "move_threshold", move, "Centre translation above which a step moved (world units; "
                 "default 5% of step_length).", float_range=(0.0, 1e9))
        turn = d(self, "turn_threshold", turn, "Turn above which a step moved (rad; default: the turn that "
                 "moves a corner by move_threshold).", float_range=(0.0, 10.0))
        start_tol = d(self, "start_tolerance", spec.width / 2.0, "Distance from the scenario's start within "
                      "which a reset object is accepted (world units; 0 = anywhere).", float_range=(0.0, 1e9))
        start_turn = d(self, "start_turn_tolerance", 0.3, "Heading error within which a reset object is "
                       "accepted, rad.", float_range=(0.0, 10.0))
        owned = ["scenario", "episodes", "eval_episodes", "max_steps", "seed", "envs", "step_period",
                 "step_length", "clock_period", "scale", "rate", "push_force", "push_periods",
                 "settle_periods", "sensor_timeout",
                 "command_timeout", "pose_source", "map_frame", "object_frame", "range_max", "auto_reset",
                 "move_threshold", "turn_threshold", "start_tolerance", "start_turn_tolerance"]
        runtime.refuse_changes(self, owned)
        pose_label = ODOM_TOPIC if self.pose_source == "odom" else \
            f"TF {self.map_frame} -> {self.object_frame}"
        settings = Settings(episodes, eval_episodes, max_steps, push_force, push_periods, settle_periods,
                            sensor_timeout,
                            command_timeout, move, turn, start_tol, start_turn, pose_label,
                            tuple(self.resolve_topic_name(scan_topic(i)) for i in range(4)))
        self.core = DriverCore(settings, self.scenario.goal, self.scenario.start,
                               MotionModel(spec, step_length))
        self.range_max = range_max
        self.period = codec.period_ns(step_period)
        self.clock_every = codec.period_ns(clock_period)
        self.last_clock = -1

    # -- endpoints --------------------------------------------------------------------------------
    def _make_endpoints(self) -> None:
        qos = codec.STEP_QOS
        self.map_pub = self.create_publisher(OccupancyGrid, names.MAP_TOPIC, codec.MAP_QOS)
        self.clock_pub = self.create_publisher(Clock, names.CLOCK_TOPIC, qos)
        self.observation_pub = self.create_publisher(Observation, names.OBSERVATION_TOPIC, qos)
        self.create_subscription(Command, names.COMMAND_TOPIC, self._on_command, qos)
        self.create_service(Trigger, names.START_SERVICE, self._on_start)
        self.create_service(Trigger, "~/reset_episode", self._on_reset_episode)
        self.wrench_pubs = [self.create_publisher(WrenchStamped, wrench_topic(i), WRENCH_QOS)
                            for i in range(4)]
        self._wrenches = [WrenchStamped() for _ in range(4)]
        for i, msg in enumerate(self._wrenches):
            msg.header.frame_id = corner_frame(i)
        for i in range(4):
            self.create_subscription(LaserScan, scan_topic(i), lambda m, i=i: self._on_scan(i, m),
                                     qos_profile_sensor_data)  # best effort: matches any sensor's QoS
        if self.pose_source == "odom":
            self.create_subscription(Odometry, ODOM_TOPIC, self._on_odom, qos_profile_sensor_data)
        else:
            self._subscribe_tf()
        self.reset_client = self.create_client(Trigger, RESET_SERVICE) if self.auto_reset else None
        self._observation = codec.ObservationWriter(self.range_max)
        self._clock_msg = Clock()
        self._wall = health.steady_clock()
        self.timer = self.create_timer(1.0 / self.rate, self._on_tick, clock=self._wall)

    def _subscribe_tf(self) -> None:
        try:
            from tf2_msgs.msg import TFMessage
        except ImportError:
            raise _refuse("pose_source", "tf", "tf2_msgs is not installed here (it comes with any ROS 2 "
                          "install; use odom)") from None
        self.create_subscription(TFMessage, "/tf", lambda m: self._on_tf(m, False), qos_profile_sensor_data)
        self.create_subscription(TFMessage, "/tf_static", lambda m: self._on_tf(m, True), TF_STATIC_QOS)

    # -- sensors ----------------------------------------------------------------------------------
    def _in_order(self, topic: str, stamp) -> bool:
        """False (and counted) for a message stamped before the last one taken from the topic."""
        ns = codec.stamp_ns(stamp)
        last = self._last_stamp.get(topic, 0)
        if ns and ns < last:
            self.rejects.reject(topic, f"stamp {ns * 1e-9:.3f} s is older than the last one taken")
            return False
        self._last_stamp[topic] = max(ns, last)
        return True

    def _on_odom(self, msg: Odometry) -> None:
        frames = (msg.header.frame_id.lstrip("/"), msg.child_frame_id.lstrip("/"))
        if frames != (self.map_frame, self.object_frame):
            self.rejects.reject(ODOM_TOPIC, f"frames {frames[0]!r} -> {frames[1]!r}, expected "
                                f"{self.map_frame!r} -> {self.object_frame!r}")
            return
        if not self._in_order(ODOM_TOPIC, msg.header.stamp):
            return
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        try:
            pose = planar(p.x, p.y, q.x, q.y, q.z, q.w)
        except PoseError as exc:
            self.rejects.reject(ODOM_TOPIC, str(exc))
            return
        self.readings.pose, self.readings.pose_time = self._units(pose), time.monotonic()

    def _units(self, pose):
        """A pose in metres as world units (scale: metres per unit)."""
        if self.scale == 1.0:
            return pose
        return type(pose)(pose.x / self.scale, pose.y / self.scale, pose.theta)

    def _on_tf(self, msg, static: bool) -> None:
        now = time.monotonic()
        for t in msg.transforms:
            p, q = t.transform.translation, t.transform.rotation
            try:
                self._tf.set(t.header.frame_id, t.child_frame_id, planar(p.x, p.y, q.x, q.y, q.z, q.w), now,
                             static)
            except PoseError as exc:
                self.rejects.reject("/tf_static" if static else "/tf", str(exc))
        found = self._tf.lookup(self.map_frame, self.object_frame)
        if found is not None:
            self.readings.pose, self.readings.pose_time = self._units(found[0]), found[1]

    def _on_scan(self, corner: int, msg: LaserScan) -> None:
        topic = self.core.s.scan_labels[corner]
        layout = scan.Layout(float(msg.angle_min), float(msg.angle_increment), len(msg.ranges))
        try:
            beams = self.beams[corner].indices(layout)
        except scan.ScanLayoutError as exc:
            self.readings.scan_error[corner] = f"{topic}: {exc}"
            if (corner, layout) not in self._bad_layouts:  # once per layout: it will not change by itself
                self._bad_layouts.add((corner, layout))
                self.get_logger().error(f"scans on {topic} refused: {exc}")
            self.rejects.add(topic)
            return
        if not self._in_order(topic, msg.header.stamp):
            return
        r = self.readings
        ranges = scan.select(msg.ranges, beams, msg.range_min, msg.range_max, self.range_max * self.scale)
        r.ranges[corner] = ranges / np.float32(self.scale) if self.scale != 1.0 else ranges
        r.scan_time[corner], r.scan_error[corner] = time.monotonic(), None

    # -- the piano side ---------------------------------------------------------------------------
    def _on_start(self, request, response):
        response.success = self.core.start(time.monotonic())
        response.message = f"started {self.scenario.name}" if response.success else "already started"
        return response

    def _on_reset_episode(self, request, response):
        response.success, response.message = self.core.operator_reset(time.monotonic(), self.readings)
        self.get_logger().info(f"~/reset_episode: {response.message}")
        return response

    def _on_command(self, msg: Command) -> None:
        try:
            command = codec.decode_command(msg)
        except codec.CodecError as exc:
            self.rejects.reject(names.COMMAND_TOPIC, str(exc))
            return
        current = self.core.k * self.period
        if command.stamp != current:
            self.rejects.reject(names.COMMAND_TOPIC, f"stamp {command.stamp * 1e-9:.9f} s is not the current "
                                f"observation's ({current * 1e-9:.9f} s)")
            return
        if command.copy.tolist() != [0]:
            self.rejects.reject(names.COMMAND_TOPIC, f"copies {command.copy.tolist()[:8]} are not [0]")
            return
        reason = self.core.on_command(command.push[0], command.force, time.monotonic())
        if reason:
            self.rejects.reject(names.COMMAND_TOPIC, reason)
        elif self.core.phase.name == "FINISHED":
            self.get_logger().info(f"run done: {self.core.k + 1} observations")

    # -- the control period -----------------------------------------------------------------------
    def _on_tick(self) -> None:
        now = time.monotonic()
        tick = self.core.tick(now, self.readings)
        self._push(tick.forces)
        if tick.observation is not None:
            self._publish(tick.observation)
        for line in self.core.warnings:
            self.get_logger().warning(line)
        self.core.warnings.clear()
        stale = self.core.stale(now, self.readings)
        self.health.set("sensors", health.WARN if stale else health.OK, stale or "pose and scans fresh")
        if tick.held:
            self.health.set("step", health.WARN, f"holding, robots stopped: {tick.held}")
            self.get_logger().warning(f"holding, robots stopped: {tick.held}", throttle_duration_sec=5.0)
        else:
            self.health.set("step", health.OK, self.core.phase.value)
        self._report_silence(now)
        if tick.request_reset:
            self._reset(now)

    def _push(self, forces: np.ndarray) -> None:
        stamp = self.get_clock().now().to_msg()
        for pub, msg, (fx, fy) in zip(self.wrench_pubs, self._wrenches, forces, strict=True):
            msg.header.stamp = stamp
            msg.wrench.force.x, msg.wrench.force.y = float(fx), float(fy)
            pub.publish(msg)

    def _publish(self, step: StepRecord) -> None:
        ns = self.core.k * self.period
        if self.last_clock < 0 or ns - self.last_clock >= self.clock_every or step.done:
            self.last_clock = ns
            codec.set_stamp(self._clock_msg.clock, ns)
            self.clock_pub.publish(self._clock_msg)
        def col(*values, dtype=float):
            return tuple(np.array([v], dtype=dtype) for v in values)

        batch = codec.ObservationBatch(
            ns, step.done, np.zeros(1, dtype=np.int64), *col(step.episode, step.step, dtype=np.int64),
            *col(step.pose.x, step.pose.y, step.pose.theta),
            *col(step.collided, step.moved, step.reached, step.terminated, step.truncated, step.learning,
                 dtype=bool),
            *col(step.path_length), *col(step.collisions, dtype=np.int64), step.ranges.reshape(1, 4, 5),
            self.range_max)
        self.observation_pub.publish(self._observation.fill(batch))
        if step.step == 0:
            self.health.set("episode", health.OK, f"episode {step.episode} running")
        if step.final and not step.done and not self.auto_reset and self._announced_reset != step.episode:
            self._announced_reset = step.episode
            service = self.resolve_service_name("~/reset_episode")
            how = "reached" if step.reached else "truncated"
            self.get_logger().info(f"episode {step.episode} ended ({how}): put the object back at the "
                                   f"start, then call {service} (std_srvs/Trigger)")

    def _report_silence(self, now: float) -> None:
        quiet = self.core.silent_for(now)
        if quiet > self.core.s.command_timeout:
            text = f"no command for {quiet:.1f} s (observation {self.core.k}): graph silent, robots stopped"
            self.health.set("graph", health.WARN, text)
            self.get_logger().warning(text, throttle_duration_sec=5.0)
        else:
            self.health.set("graph", health.OK, "commands coming")

    def _reset(self, now: float) -> None:
        """auto_reset: ask the stand-in to put the object back (once a second until it says yes)."""
        self.health.set("episode", health.WARN, f"episode {self.core.episode} over: waiting for the object "
                        "at the start")
        if self.reset_client is None:
            return
        future = self._reset_future
        if future is not None and future.done():
            self._reset_future = None
            result = future.result()
            ok = result is not None and result.success
            if not ok:
                why = result.message if result is not None else "no reply"
                self.get_logger().warning(f"{RESET_SERVICE} refused: {why}", throttle_duration_sec=5.0)
            self.core.reset_replied(time.monotonic(), ok)
            return
        if future is None and now - self._reset_asked > 1.0 and self.reset_client.service_is_ready():
            self._reset_asked = now
            self._reset_future = self.reset_client.call_async(Trigger.Request())

    # -- shutdown ---------------------------------------------------------------------------------
    def save(self) -> None:
        """Called by runtime.run_node when the spin ends (SIGINT, SIGTERM), the context still valid: stop
        every robot, and wait (briefly) until the stop is acknowledged by the robots that listen."""
        self.timer.cancel()
        self._push(np.zeros((4, 2)))
        for pub in self.wrench_pubs:
            pub.wait_for_all_acked(Duration(seconds=0.3))
        self.get_logger().info("robots stopped: zero wrench on every corner")


def main(args=None) -> int:
    return runtime.run_node(DriverNode, names.SIM_NODE, args)


if __name__ == "__main__":
    sys.exit(main())
