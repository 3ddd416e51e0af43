"""The viz node: what a person wants to see in Foxglove, made from the contract's topics.

    viz_node --ros-args -p scenario:=mouse -p copy:=0

It listens to the graph (docs/interfaces.md): /piano/observation (piano_interfaces/Observation,
every copy of the world in one message per step) and /piano/direction (piano_interfaces/Direction),
and draws ONE copy of the batch, the `copy` parameter's. Everything it publishes is in frame map,
stamped with the sim time of the observation it shows (the observations' stamps: it needs no
/clock, and the bringup starts it without use_sim_time), and lifted above the map, which the
simulator publishes at z = 0 and a viewer draws opaque (`LAYERS`: goal 0.1, path 0.2, footprint
0.3, rays 0.4, pose and direction 0.5; at z = 0 they were hidden under it):

* /piano/pose (geometry_msgs/PoseStamped): the copy's centre and heading, per observation;
* /piano/footprint (geometry_msgs/PolygonStamped): the object's 4 corners, per observation
  (needs the `scenario` parameter for the object's shape; without it there is no footprint and no
  rays, said once in the log);
* /piano/viz/direction (geometry_msgs/PoseStamped): the training agent's indicated direction of
  that copy, at its centre, drawn as an arrow; none for a copy whose episode just ended (NaN);
* /piano/viz/rays (visualization_msgs/MarkerArray): one LINE_LIST marker per corner, the five
  rays from the corner, as long as the observation's range (range_max when nothing is within
  range), each ray coloured by its level (0 = touching: red ... 5 = nothing within range: green);
  published as bytes patched into a message serialized once (ray_markers.py: rclpy's
  serialization of it cost more than the rest). The ranges are the observation's own;
* /piano/viz/goal (visualization_msgs/Marker, transient local): the goal square, once (from the
  scenario; without one nothing is published there);
* /piano/viz/path (nav_msgs/Path): the centre's path so far in this episode, reset at each
  episode's first observation; published every `path_period` observations and on the episode's
  last one; a point is added when the centre moved at least `path_spacing`; past
  `path_max_points` every other point is dropped and the spacing doubles, so the points stay
  evenly spread, a message small on 5,000-step episodes, and fewer points are built on long
  episodes (not one per observation);
* /piano/episode_stats (piano_interfaces/EpisodeStats): one per finished episode of the copy (an
  observation where the copy's terminated or truncated is 1), for plots.

Its input messages are taken in batches, every `take_period` s (default 0.05), by a timer and not
one executor callback per message (piano_contract.batching): nothing waits for the viz node, and
an executor wake-up per message costs more than drawing it (docs/BENCHMARKS.md, "Viz node").
`take_period` 0: one callback per message. A take dispatches the messages in the order received,
so a direction meets its observation's centre whatever the take's size.

A malformed message is dropped, counted by topic (`rejects`) and logged (throttled).
"""

from __future__ import annotations

import math
import sys

import numpy as np
from geometry_msgs.msg import Point, Point32, PolygonStamped, PoseStamped
from nav_msgs.msg import Path
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from piano_contract import codec, health, names, runtime
from piano_contract.batching import TakenByTimer, take_in_order
from piano_interfaces.msg import Direction, EpisodeStats, Observation

from .lengths import scale_factor
from .ray_markers import RAY_WIDTH, RayMarkerBytes, ray_vertices

BIG = 2**31 - 1
GOAL_WIDTH = 2.0  # the goal square's line, world units for the paper's object (scaled as RAY_WIDTH)
# Height above the map (z = 0, drawn opaque) of each thing drawn, world units: later ones on top.
LAYERS = {"goal": 0.1, "path": 0.2, "footprint": 0.3, "rays": 0.4, "pose": 0.5, "direction": 0.5}
TAKE_LIMIT = 1000  # messages taken per input and take (the rest wait for the next)
RECENT = 64  # observations whose centre is kept for a direction still to come (and directions early)


class VizNode(Node):
    def __init__(self, **kwargs):
        super().__init__(kwargs.pop("node_name", names.VIZ_NODE), **kwargs)
        d = runtime.declare
        scenario = d(self, "scenario", "", "Scenario YAML path or shipped world name: the object's shape "
                     "(footprint, the rays' corners) and the goal square (empty: pose, direction, path "
                     "and statistics only).")
        self.drawn_copy = d(self, "copy", 0, "The copy of the world to draw (its index in the "
                            "observations' copy field).", int_range=(0, codec.MAX_COPIES))
        self.path_period = d(self, "path_period", 50, "Publish the path every this many observations "
                             "(and at each episode's end).", int_range=(1, BIG))
        self.path_spacing = d(self, "path_spacing", 0.0, "Add a path point when the centre moved at least "
                              "this far (world units); 0: the object's length / 40 (1 for the paper's "
                              "object).", float_range=(0.0, 1e6))
        self.path_max_points = d(self, "path_max_points", 300, "Past this many points, every other "
                                 "point of the path is dropped.", int_range=(2, BIG))
        take_period = d(self, "take_period", 0.05, "Take the queued input messages every this many "
                        "seconds (steady clock); 0: one executor callback per message.",
                        float_range=(0.0, 10.0))
        runtime.refuse_changes(self, ["scenario", "copy", "path_period", "path_spacing", "path_max_points",
                                      "take_period"])
        self.rejects = codec.Rejects(self.get_logger())
        # The object's body-frame corners, from the scenario: with the observation's pose they give
        # the footprint and where the rays start.
        self._body_corners: np.ndarray | None = None
        self._line_scale = 1.0  # the drawn lines' widths follow the object (1 for the paper's 40 x 20)
        world = None
        if scenario:
            from .physics import corner_positions
            from .world import WorldError, load

            try:
                world = load(scenario)
            except WorldError as exc:
                raise runtime.ParameterError(f"parameter scenario = {scenario!r} refused: {exc}") from None
            self._body_corners = np.asarray(corner_positions(world.object), dtype=np.float64)
            self._line_scale = scale_factor(world.object)
        if self.path_spacing == 0.0:
            self.path_spacing = self._line_scale
        else:
            self.get_logger().info("no scenario parameter: the object's shape is unknown, so no footprint "
                                   f"({names.FOOTPRINT_TOPIC}) and no rays ({names.RAYS_TOPIC}) are drawn")

        self.pose_pub = self.create_publisher(PoseStamped, names.POSE_TOPIC, codec.STEP_QOS)
        self.footprint_pub = self.create_publisher(PolygonStamped, names.FOOTPRINT_TOPIC, codec.STEP_QOS)
        self.direction_pub = self.create_publisher(PoseStamped, names.HEADING_TOPIC, codec.STEP_QOS)
        self.rays_pub = self.create_publisher(MarkerArray, names.RAYS_TOPIC, codec.STEP_QOS)
        self.path_pub = self.create_publisher(Path, names.PATH_TOPIC, codec.STEP_QOS)
        self.stats_pub = self.create_publisher(EpisodeStats, names.EPISODE_STATS_TOPIC, codec.STEP_QOS)
        self.goal_pub = self.create_publisher(Marker, names.GOAL_TOPIC, codec.MAP_QOS)

        # Not in lockstep: the viz node may fall behind the graph for a while (a busy machine); its
        # reader queues keep every sample (KEEP_ALL) so that it loses no observation meanwhile.
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        # The executor runs these callbacks only when take_period is 0 (or it is an EventsExecutor,
        # which ignores callback groups); else the take timer calls them.
        group = TakenByTimer() if take_period > 0 else None
        # raw: the codec reads the serialized bytes (no rclpy message object is built), as the agents do
        self._inputs = [
            self.create_subscription(Observation, names.OBSERVATION_TOPIC, self._on_observation, qos,
                                     callback_group=group, raw=True),
            self.create_subscription(Direction, names.DIRECTION_TOPIC, self._on_direction, qos,
                                     callback_group=group, raw=True)]
        if take_period > 0:
            self.create_timer(take_period, self.take, clock=health.steady_clock())

        self._pose = _pose_message(LAYERS["pose"])
        self._heading = _pose_message(LAYERS["direction"])
        self._footprint = PolygonStamped()
        self._footprint.header.frame_id = names.MAP_FRAME
        self._rays = RayMarkerBytes(z=LAYERS["rays"], width=RAY_WIDTH * self._line_scale)
        self._path = Path()
        self._path.header.frame_id = names.MAP_FRAME
        self._episode = -1
        self._spacing = self.path_spacing  # doubles each time the episode's path is halved
        self._since_publish = 0
        self._last_stamp = -1
        self._centres: dict[int, tuple[float, float]] = {}  # stamp -> the copy's centre, RECENT newest
        self._early: dict[int, float] = {}  # stamp -> a direction whose observation has not come yet
        self.drawn = 0  # observations of the copy drawn
        self.published_rays = 0
        self.missing_copy = 0  # observations without the copy
        if world is not None:
            self.goal_pub.publish(self._goal_marker(world.goal))

    def take(self) -> None:
        """Every queued input message, through its subscription's callback, in the order received
        (as callbacks per message would have run: a direction comes after its observation)."""
        for _received, callback, msg in take_in_order(((s.callback, s) for s in self._inputs), TAKE_LIMIT):
            callback(msg)

    # -- observation -----------------------------------------------------------------------------
    def _row(self, copies: np.ndarray) -> int | None:
        """The drawn copy's row in a message's copy field (None when it is not there)."""
        row = int(np.searchsorted(copies, self.drawn_copy))  # ascending (the codec checks it)
        return row if row < len(copies) and copies[row] == self.drawn_copy else None

    def _on_observation(self, msg: bytes) -> None:
        try:
            batch = codec.decode_observation(msg)
        except codec.CodecError as exc:
            return self.rejects.reject(names.OBSERVATION_TOPIC, str(exc))
        row = self._row(batch.copy)
        if row is None:
            self.missing_copy += 1
            self.get_logger().warning(
                f"copy {self.drawn_copy} is not in the observation (copies {int(batch.copy[0])}.."
                f"{int(batch.copy[-1])}): nothing drawn ({self.missing_copy} so far)",
                throttle_duration_sec=5.0)
            return
        stamp = batch.stamp
        if stamp < self._last_stamp:  # a new run (a viz node started alone outlives runs)
            self._centres, self._early, self._episode = {}, {}, -1
        self._last_stamp = stamp
        x, y, theta = float(batch.x[row]), float(batch.y[row]), float(batch.theta[row])
        final = bool(batch.final[row])
        self._publish_pose(self._pose, stamp, x, y, theta)
        self.pose_pub.publish(self._pose)
        if self._body_corners is not None:
            corners = self._corners_at(x, y, theta)
            self._publish_footprint(stamp, corners)
            vertices, levels = ray_vertices(corners, theta, batch.ranges[row], batch.range_max)
            self.rays_pub.publish(self._rays.fill(stamp, vertices, levels))
            self.published_rays += 1
        self._remember_centre(stamp, x, y)
        self._update_path(stamp, int(batch.episode[row]), int(batch.step[row]), x, y, theta,
                          final or batch.done)
        if final:
            self.stats_pub.publish(codec.episode_stats_message(codec.EpisodeStatsRecord(
                stamp, self.drawn_copy, int(batch.episode[row]), int(batch.step[row]),
                int(batch.collisions[row]), bool(batch.reached[row]), bool(batch.learning[row]),
                float(batch.path_length[row]))))
        self.drawn += 1

    def _corners_at(self, x: float, y: float, theta: float) -> np.ndarray:
        """The object's corners (4, 2) in map at this pose (from the scenario's shape)."""
        c, s = math.cos(theta), math.sin(theta)
        return self._body_corners @ np.array([[c, s], [-s, c]]) + np.array([x, y])

    def _publish_footprint(self, stamp: int, corners: np.ndarray) -> None:
        m = self._footprint
        codec.set_stamp(m.header.stamp, stamp)
        z = LAYERS["footprint"]
        m.polygon.points = [Point32(x=float(cx), y=float(cy), z=z) for cx, cy in corners]
        self.footprint_pub.publish(m)

    @staticmethod
    def _publish_pose(m: PoseStamped, stamp: int, x: float, y: float, yaw: float) -> None:
        codec.set_stamp(m.header.stamp, stamp)
        m.pose.position.x, m.pose.position.y = x, y
        q = m.pose.orientation
        q.x, q.y, q.z, q.w = codec.yaw_to_quaternion(yaw)

    # -- direction ---------------------------------------------------------------------------------
    def _remember_centre(self, stamp: int, x: float, y: float) -> None:
        self._centres[stamp] = (x, y)
        if len(self._centres) > RECENT:
            del self._centres[min(self._centres)]
        direction = self._early.pop(stamp, None)
        if direction is not None:
            self._publish_direction(stamp, direction)

    def _on_direction(self, msg: bytes) -> None:
        try:
            batch = codec.decode_direction(msg)
        except codec.CodecError as exc:
            return self.rejects.reject(names.DIRECTION_TOPIC, str(exc))
        row = self._row(batch.copy)
        if row is None or math.isnan(batch.direction[row]):  # not drawn / the copy's episode ended
            return
        direction = float(batch.direction[row])
        if batch.stamp in self._centres:
            self._publish_direction(batch.stamp, direction)
        elif batch.stamp > self._last_stamp:  # before its observation (rare: another writer)
            self._early[batch.stamp] = direction
            if len(self._early) > RECENT:
                del self._early[min(self._early)]

    def _publish_direction(self, stamp: int, direction: float) -> None:
        x, y = self._centres[stamp]
        self._publish_pose(self._heading, stamp, x, y, direction)
        self.direction_pub.publish(self._heading)

    # -- path ----------------------------------------------------------------------------------------
    def _update_path(self, stamp: int, episode: int, step: int, x: float, y: float, theta: float,
                     last: bool) -> None:
        if episode != self._episode or step == 0:
            self._episode = episode
            self._path.poses = []
            self._spacing = self.path_spacing
            self._since_publish = self.path_period  # publish the first point at once
        self._extend_path(stamp, x, y, theta, last)
        self._since_publish += 1
        if self._since_publish >= self.path_period or last:
            codec.set_stamp(self._path.header.stamp, stamp)
            self.path_pub.publish(self._path)
            self._since_publish = 0

    def _extend_path(self, stamp: int, x: float, y: float, theta: float, last: bool) -> None:
        """Add the pose to the path if it moved `_spacing` from the last point (or ends the episode)."""
        poses = self._path.poses
        if poses and not last and math.hypot(x - poses[-1].pose.position.x,
                                             y - poses[-1].pose.position.y) < self._spacing:
            return
        pose = _pose_message(LAYERS["path"])
        self._publish_pose(pose, stamp, x, y, theta)
        poses.append(pose)
        if len(poses) > self.path_max_points:  # halve it (first and last kept) and add half as often
            self._path.poses = poses[::2] if len(poses) % 2 else [*poses[:-1:2], poses[-1]]
            self._spacing *= 2.0

    def _goal_marker(self, goal) -> Marker:
        m = Marker()
        m.header.frame_id = names.MAP_FRAME
        m.ns, m.id, m.type, m.action = "goal", 0, Marker.LINE_STRIP, Marker.ADD
        m.pose.position.z = LAYERS["goal"]
        m.pose.orientation.w = 1.0
        m.scale.x = GOAL_WIDTH * self._line_scale
        m.color = ColorRGBA(r=1.0, g=0.1, b=0.1, a=1.0)
        h = float(goal.half_size)
        corners = [(-h, -h), (h, -h), (h, h), (-h, h), (-h, -h)]
        m.points = [Point(x=float(goal.x) + dx, y=float(goal.y) + dy) for dx, dy in corners]
        return m


def _pose_message(z: float) -> PoseStamped:
    m = PoseStamped()
    m.header.frame_id = names.MAP_FRAME
    m.pose.position.z = float(z)
    m.pose.orientation.w = 1.0
    return m


def main(args=None) -> int:
    from rclpy.executors import SingleThreadedExecutor

    # The SingleThreadedExecutor skips the TakenByTimer group: it wakes for the take timer only.
    return runtime.run_node(VizNode, names.VIZ_NODE, args, executor_factory=SingleThreadedExecutor)


if __name__ == "__main__":
    sys.exit(main())
