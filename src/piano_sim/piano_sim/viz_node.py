"""The viz node: what a person wants to see in Foxglove, made from the contract's topics.

    viz_node --ros-args -p scenario:=mouse

It only listens to the graph (docs/interfaces.md) and publishes, in frame map, stamped with the
sim time of the observation it shows (the stamps of the records: it needs no /clock, and the
bringup starts it without use_sim_time):

* /piano/viz/rays (visualization_msgs/MarkerArray): one LINE_LIST marker per corner, the five
  rays from the corner to the hit point (or to range_max), each ray coloured by its level
  (0 = touching: red ... 5 = nothing within range: green); published as bytes patched into a
  message serialized once (ray_markers.py: rclpy's serialization of it cost more than the rest).
  Where the ranges come from is the `rays_from` parameter: `scenario` casts them from the step
  record's pose with the simulator's own sensor model (PianoEnv.observe, the same code and map, so
  the same ranges as the scans) and reads nothing but /piano/step; `scans` reads the four
  /piano/corner{i}/scan (a robot's or an outside simulator's sensors); `auto` (the default) is
  `scenario` when a scenario is given. Casting 20 rays costs less than taking four more messages
  per step, which a recorded run pays in both processes (docs/BENCHMARKS.md, "Recording");
* /piano/viz/goal (visualization_msgs/Marker, transient local): the goal square, once (needs the
  `scenario` parameter; without it nothing is published there);
* /piano/viz/path (nav_msgs/Path): the centre's path so far in this episode, reset at each
  episode's first record; published every `path_period` records and on the episode's last one;
  a point is added when the centre moved at least `path_spacing`; past `path_max_points` every
  other point is dropped and the spacing doubles, so the points stay evenly spread, a message
  small on 5,000-step episodes, and fewer points are built on long episodes (not one per record);
* /piano/episode_stats (sensor_msgs/JointState record, names.EPISODE_STATS_FIELDS): one per
  finished episode, for plots.

Its input messages are taken in batches, every `take_period` s (default 0.05), by a timer and not
one executor callback per message (piano_contract.batching): nothing waits for the viz node,
and a callback per step record cost 657 us of CPU per record against 507 batched, of which drawing
is about 150 (docs/BENCHMARKS.md, "Viz node"). `take_period` 0: one callback per message.

The training agent's direction needs no marker: /piano/direction is a PoseStamped at the
object's centre, which Foxglove's 3D panel draws as an arrow.
"""

from __future__ import annotations

import math
import sys

from geometry_msgs.msg import Point, PolygonStamped, PoseStamped
from nav_msgs.msg import Path
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState, LaserScan
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from piano_contract import codec, health, names, runtime
from piano_contract.batching import TakenByTimer, take_in_order

from .ray_markers import RayMarkerBytes, ray_vertices

BIG = 2**31 - 1


class VizNode(Node):
    def __init__(self, **kwargs):
        super().__init__(kwargs.pop("node_name", names.VIZ_NODE), **kwargs)
        d = runtime.declare
        scenario = d(self, "scenario", "", "Scenario YAML path or shipped world name, for the goal square "
                     "(empty: no goal marker).")
        self.path_period = d(self, "path_period", 50, "Publish the path every this many step records "
                             "(and at each episode's end).", int_range=(1, BIG))
        self.path_spacing = d(self, "path_spacing", 1.0, "Add a path point when the centre moved at least "
                              "this far (world units).", float_range=(0.0, 1e6))
        self.path_max_points = d(self, "path_max_points", 300, "Past this many points, every other "
                                 "point of the path is dropped.", int_range=(2, BIG))
        rays_from = d(self, "rays_from", "auto", "Where the rays' ranges come from: scenario (cast from the "
                      "record's pose with the simulator's sensor model; needs scenario), scans (the four "
                      "corner scans), auto (scenario when one is given, else scans).")
        if rays_from not in ("auto", "scenario", "scans"):
            raise runtime.ParameterError(f"parameter rays_from = {rays_from!r} refused: choose auto, scenario "
                                       "or scans")
        if rays_from == "scenario" and not scenario:
            raise runtime.ParameterError("parameter rays_from = 'scenario' refused: the scenario parameter is "
                                       "empty")
        take_period = d(self, "take_period", 0.05, "Take the queued input messages every this many "
                        "seconds (steady clock); 0: one executor callback per message.",
                        float_range=(0.0, 10.0))
        runtime.refuse_changes(self, ["scenario", "path_period", "path_spacing", "path_max_points",
                                    "rays_from", "take_period"])
        self.rejects = codec.Rejects(self.get_logger())
        # Not in lockstep: the viz node may fall behind the graph for a while (a busy machine); deep
        # reader queues (compatible with the step publishers) keep it from losing observations.
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self.rays_pub = self.create_publisher(MarkerArray, names.RAYS_TOPIC, codec.STEP_QOS)
        self.path_pub = self.create_publisher(Path, names.PATH_TOPIC, codec.STEP_QOS)
        self.stats_pub = self.create_publisher(JointState, names.EPISODE_STATS_TOPIC, codec.STEP_QOS)
        self.goal_pub = self.create_publisher(Marker, names.GOAL_TOPIC, codec.MAP_QOS)
        # The object's body-frame corners, from the scenario: then the record's pose gives the corners
        # and the footprint topic is not needed (one delivery less per step); without, it is read.
        self._body_corners: list[tuple[float, float]] | None = None
        world = None
        self._sensors = None  # the simulator's sensor model, when the rays are cast from the scenario
        if scenario:
            from .env import PianoEnv
            from .physics import corner_positions
            from .world import WorldError, load

            try:
                world = load(scenario)
            except WorldError as exc:
                raise runtime.ParameterError(f"parameter scenario = {scenario!r} refused: {exc}") from None
            self._body_corners = [(float(bx), float(by)) for bx, by in corner_positions(world.object)]
            if rays_from != "scans":
                self._sensors = PianoEnv(world)  # SimParams() as the sim node's: range 30, 5 rays
        # The executor runs these callbacks only when take_period is 0 (or it is an EventsExecutor,
        # which ignores callback groups); else the take timer calls them.
        group = TakenByTimer() if take_period > 0 else None
        self._inputs = []
        if self._sensors is None:
            for i in range(4):
                self._inputs.append(self.create_subscription(
                    LaserScan, names.scan_topic(i), self._scan_callback(i), qos, callback_group=group))
        self.rays_from = "scans" if self._sensors is None else "scenario"
        if self._body_corners is None:
            self._inputs.append(self.create_subscription(
                PolygonStamped, names.FOOTPRINT_TOPIC, self._on_footprint, qos, callback_group=group))
        self._inputs.append(self.create_subscription(JointState, names.STEP_TOPIC, self._on_step, qos,
                                                     callback_group=group))
        if take_period > 0:
            self.create_timer(take_period, self.take, clock=health.steady_clock())

        # stamp -> what has arrived of that observation: corner i -> (ranges, range_max), "theta" and
        # "corners" (topics arrive in any order, and the next observation's may overtake this one's)
        self._partial: dict[int, dict] = {}
        self._last_rays = -1
        self._rays = RayMarkerBytes()
        self._stats = codec.VectorWriter(names.EPISODE_STATS_FIELDS, names.MAP_FRAME)
        self._path = Path()
        self._path.header.frame_id = names.MAP_FRAME
        self._episode = -1
        self._spacing = self.path_spacing  # doubles each time the episode's path is halved
        self._since_publish = 0
        self.published_rays = 0
        if world is not None:
            self.goal_pub.publish(self._goal_marker(world.goal))

    def take(self) -> None:
        """Every queued input message, through its subscription's callback, in the order received
        (as callbacks per message would have run: an observation's parts come in together, and
        `_add` keeps only the 64 newest observations that are still missing parts)."""
        depth = self._inputs[0].qos_profile.depth  # every input has this queue depth
        for _received, callback, msg in take_in_order(((s.callback, s) for s in self._inputs), depth):
            callback(msg)

    # -- rays ----------------------------------------------------------------------------------
    def _scan_callback(self, corner: int):
        def on_scan(msg: LaserScan) -> None:
            try:
                stamp, ranges = codec.decode_scan(msg)
            except codec.CodecError as exc:
                return self.rejects.reject(names.scan_topic(corner), str(exc))
            self._add(stamp, corner, (ranges, float(msg.range_max)))
        return on_scan

    def _on_footprint(self, msg: PolygonStamped) -> None:
        points = msg.polygon.points
        if len(points) != 4:
            return self.rejects.reject(names.FOOTPRINT_TOPIC, f"{len(points)} points, expected 4")
        self._add(codec.stamp_ns(msg.header.stamp), "corners", [(p.x, p.y) for p in points])

    def _cast_rays(self, stamp: int, x: float, y: float, theta: float) -> None:
        """The rays of the observation at this pose, cast as the simulator casts its scans."""
        env = self._sensors
        env.x, env.y, env.theta = x, y, theta
        ranges = env.observe().ranges
        vertices, levels = ray_vertices(self._corners_at(x, y, theta), theta, ranges, env.params.sensor_range)
        self.rays_pub.publish(self._rays.fill(stamp, vertices, levels))
        self.published_rays += 1

    def _add_pose(self, stamp: int, x: float, y: float, theta: float) -> None:
        """The heading of the rays (the record has the pose), and the corners when the shape is known."""
        if self._sensors is not None:
            return self._cast_rays(stamp, x, y, theta)
        if self._body_corners is not None:
            self._add(stamp, "corners", self._corners_at(x, y, theta))
        self._add(stamp, "theta", theta)

    def _corners_at(self, x: float, y: float, theta: float) -> list[tuple[float, float]]:
        """The object's corners in map at this pose (from the scenario's shape)."""
        c, s = math.cos(theta), math.sin(theta)
        return [(x + c * bx - s * by, y + s * bx + c * by) for bx, by in self._body_corners]

    def _add(self, stamp: int, key, value) -> None:
        """Publish the rays once the four scans, the record and the footprint of `stamp` are in."""
        if stamp == 0 and self._last_rays > 0:  # a new run (a viz node started alone outlives runs)
            self._last_rays, self._partial = -1, {}
        if stamp <= self._last_rays:
            return
        parts = self._partial.setdefault(stamp, {})
        parts[key] = value
        if len(parts) < 6:
            if len(self._partial) > 64:
                del self._partial[min(self._partial)]
            return
        for old in [k for k in self._partial if k <= stamp]:
            del self._partial[old]
        self._last_rays = stamp
        scans = [parts[i] for i in range(4)]
        vertices, levels = ray_vertices(parts["corners"], parts["theta"], [s[0] for s in scans], scans[0][1])
        self.rays_pub.publish(self._rays.fill(stamp, vertices, levels))
        self.published_rays += 1

    # -- path and episode statistics -------------------------------------------------------------
    def _on_step(self, msg: JointState) -> None:
        try:
            r = codec.decode_step(msg)
        except codec.CodecError as exc:
            return self.rejects.reject(names.STEP_TOPIC, str(exc))
        self._add_pose(r.stamp, r.x, r.y, r.theta)
        if r.episode != self._episode or r.step == 0:
            self._episode = r.episode
            self._path.poses = []
            self._spacing = self.path_spacing
            self._since_publish = self.path_period  # publish the first point at once
        self._extend_path(r)
        self._since_publish += 1
        final_episode = r.terminated or r.truncated
        if self._since_publish >= self.path_period or final_episode:
            codec.set_stamp(self._path.header.stamp, r.stamp)
            self.path_pub.publish(self._path)
            self._since_publish = 0
        if final_episode:
            values = [r.episode, r.step, r.collisions, float(r.reached), r.path_length, float(r.learning)]
            self.stats_pub.publish(self._stats.fill(r.stamp, values))

    def _extend_path(self, r: codec.StepRecord) -> None:
        """Add the record's pose to the path if it moved `_spacing` from the last point (or ends)."""
        poses = self._path.poses
        if poses and not r.final and math.hypot(r.x - poses[-1].pose.position.x,
                                                r.y - poses[-1].pose.position.y) < self._spacing:
            return
        pose = PoseStamped()
        pose.header.frame_id = names.MAP_FRAME
        codec.set_stamp(pose.header.stamp, r.stamp)
        pose.pose.position.x, pose.pose.position.y = float(r.x), float(r.y)
        q = pose.pose.orientation
        q.x, q.y, q.z, q.w = codec.yaw_to_quaternion(r.theta)
        poses.append(pose)
        if len(poses) > self.path_max_points:  # halve it (first and last kept) and add half as often
            self._path.poses = poses[::2] if len(poses) % 2 else [*poses[:-1:2], poses[-1]]
            self._spacing *= 2.0

    def _goal_marker(self, goal) -> Marker:
        m = Marker()
        m.header.frame_id = names.MAP_FRAME
        m.ns, m.id, m.type, m.action = "goal", 0, Marker.LINE_STRIP, Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x = 2.0
        m.color = ColorRGBA(r=1.0, g=0.1, b=0.1, a=1.0)
        h = float(goal.half_size)
        corners = [(-h, -h), (h, -h), (h, h), (-h, h), (-h, -h)]
        m.points = [Point(x=float(goal.x) + dx, y=float(goal.y) + dy) for dx, dy in corners]
        return m


def main(args=None) -> int:
    from rclpy.executors import SingleThreadedExecutor

    # The SingleThreadedExecutor skips the TakenByTimer group: it wakes for the take timer only.
    return runtime.run_node(VizNode, names.VIZ_NODE, args, executor_factory=SingleThreadedExecutor)


if __name__ == "__main__":
    sys.exit(main())
