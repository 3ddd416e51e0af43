"""The robot driver (piano_driver): its plain modules alone (beams by angle, REP 117 readings, pushes,
outcomes, the step machine), then the node against a test node playing the robots (odometry, four
laser scans of other layouts, per-corner wrenches): ranges by angle, a pose that stops arriving, a robot
that does not move when pushed, silence, SIGINT, bad parameters."""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

os.environ["ROS_DOMAIN_ID"] = str(random.randint(100, 200))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from piano_driver import scan  # noqa: E402
from piano_driver.core import DriverCore, Phase, Readings, Settings  # noqa: E402
from piano_driver.outcome import MotionModel, Pose, decide, default_thresholds  # noqa: E402
from piano_driver.pose import FrameTree, planar, yaw_of  # noqa: E402
from piano_driver.pushes import corner_forces  # noqa: E402
from piano_sim.physics import N_JOINT_ACTIONS, decode_joint_action, joint_action_table  # noqa: E402
from piano_sim.world import Goal, ObjectSpec, Pose2D, load  # noqa: E402

TWO_PI = 2 * math.pi
DIAGONALS = (math.pi / 4, 3 * math.pi / 4, -3 * math.pi / 4, -math.pi / 4)
# (angle_min, angle_increment, count) per corner: a full turn, a negative increment, a fan starting below
# -pi, a fine fan: none like another, none like the simulator's five rays
LAYOUTS = [(-math.pi, TWO_PI / 720, 720), (DIAGONALS[1] + 1.8, -0.013, 277), (DIAGONALS[2] - 1.7, 0.02, 171),
           (DIAGONALS[3] - 1.6, 0.0087, 370)]


def nearest_beam(angle: float, layout) -> int:
    """The beam closest to angle, by brute force over every beam (independent of scan.beam_indices)."""
    start, inc, count = layout
    beams = start + inc * np.arange(count)
    gap = np.abs((beams - angle + math.pi) % TWO_PI - math.pi)
    return int(np.argmin(gap))


def beam_values(corner: int, count: int) -> np.ndarray:
    return (1.0 + corner + 0.01 * np.arange(count)).astype(np.float32)  # distinct per beam, all < 30


# -- plain modules -------------------------------------------------------------------------------------
def test_ray_angles_are_the_simulators():
    from piano_sim.env import PianoEnv

    np.testing.assert_array_equal(scan.ray_angles(), PianoEnv(load("open")).ray_angles)


@pytest.mark.parametrize("corner", range(4))
def test_beams_by_angle_whatever_the_layout(corner):
    angles = scan.ray_angles()[corner]
    for layout in [LAYOUTS[corner], (-math.pi, TWO_PI / 360, 360), (math.pi, -TWO_PI / 360, 360),
                   (DIAGONALS[corner] - math.pi / 2, math.pi / 4, 5)]:
        got = scan.beam_indices(angles, scan.Layout(*layout))
        assert got.tolist() == [nearest_beam(a, layout) for a in angles], layout


def test_a_ray_outside_the_fan_is_refused_in_one_line():
    narrow = scan.Layout(DIAGONALS[0] - 1.0, 0.01, 201)  # +-57 degrees: rays 0 and 4 (+-90) are outside
    with pytest.raises(scan.ScanLayoutError) as err:
        scan.beam_indices(scan.ray_angles()[0], narrow)
    assert "ray 0 at -0.7854 rad is outside the fan" in str(err.value) and "\n" not in str(err.value)
    for bad in (scan.Layout(0.0, 0.0, 10), scan.Layout(0.0, 0.1, 0), scan.Layout(math.nan, 0.1, 10)):
        with pytest.raises(scan.ScanLayoutError, match="unusable layout"):
            scan.beam_indices(scan.ray_angles()[0], bad)
    cache = scan.BeamCache(scan.ray_angles()[0])
    for _ in range(2):  # the refusal is remembered, not recomputed
        with pytest.raises(scan.ScanLayoutError):
            cache.indices(narrow)


def test_readings_follow_rep_117_and_the_contracts_range_max():
    raw = [math.inf, math.nan, -math.inf, 0.05, 5.0, 40.0, 200.0]  # range_min 0.1, range_max 100, cap 30
    got = scan.select(raw, np.arange(7), 0.1, 100.0, 30.0)
    assert got.dtype == np.float32
    assert got.tolist() == [math.inf, math.inf, 0.0, math.inf, 5.0, math.inf, math.inf]


def test_pushes_become_forces_along_the_push_directions():
    forces = corner_forces([0, 1, 2, 3], 2.0)
    np.testing.assert_allclose(forces, 2.0 * np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) / math.sqrt(2))
    np.testing.assert_allclose(np.hypot(*forces.T), 2.0)
    half = math.sqrt(0.5)
    np.testing.assert_allclose(corner_forces([3, 3, 3, 3], 2.0, force=0.5)[0], [half, -half])
    assert not corner_forces([1, 2, 0, 3], 5.0, force=0.0).any()
    with pytest.raises(ValueError):
        corner_forces([0, 1, 2, 4], 1.0)


def test_outcome_from_poses():
    goal = Goal(50.0, 160.0, 20.0)
    move, turn = default_thresholds(4.0, ObjectSpec())
    assert move == pytest.approx(0.2) and turn == pytest.approx(0.2 / math.hypot(20, 10))
    before = Pose(50.0, 40.0, 0.0)
    out = decide(before, Pose(50.3, 40.0, 0.0), True, goal, move, turn)
    assert out.moved and not out.collided and not out.reached and out.distance == pytest.approx(0.3)
    out = decide(before, Pose(50.1, 40.05, 0.005), True, goal, move, turn)  # noise: held by something
    assert not out.moved and out.collided
    out = decide(Pose(0, 0, math.pi - 0.003), Pose(0, 0, -math.pi + 0.003), True, goal, move, turn)
    assert not out.moved  # 0.006 rad across the wrap, not 2 pi
    assert decide(before, Pose(50.0, 40.0, 0.05), True, goal, move, turn).moved  # a turn on the spot
    assert decide(before, Pose(40.0, 150.0, 0.0), True, goal, move, turn).reached
    model = MotionModel(ObjectSpec(), 4.0)
    table = joint_action_table(ObjectSpec(), 4.0)
    still = [decode_joint_action(j) for j in range(N_JOINT_ACTIONS) if not table.moves[j]]
    assert len(still) == 16 and not model.expects_motion(still[0]) and model.expects_motion((0, 0, 0, 0))
    out = decide(before, before, model.expects_motion(still[0]), goal, move, turn)
    assert not out.moved and not out.collided  # forces that cancel hold nothing back


def test_pose_from_quaternions_and_a_tf_chain():
    assert yaw_of(0, 0, math.sin(0.4), math.cos(0.4)) == pytest.approx(0.8)
    tilted = planar(1, 2, 0.001, -0.002, math.sin(0.4), math.cos(0.4))  # a little roll and pitch
    assert tilted.theta == pytest.approx(0.8, abs=1e-4)
    tree = FrameTree()
    tree.set("map", "odom", Pose(10.0, 0.0, math.pi / 2), 0.0, static=True)
    assert tree.lookup("map", "piano") is None
    tree.set("odom", "piano", Pose(1.0, 0.0, 0.1), 5.0)
    pose, received = tree.lookup("map", "piano")
    assert (pose.x, pose.y, pose.theta) == pytest.approx((10.0, 1.0, math.pi / 2 + 0.1))
    assert received == 5.0  # the dynamic edge's age; the static one never ages


def _settings(**kw) -> Settings:
    base = dict(episodes=1, eval_episodes=1, max_steps=3, push_force=1.0, push_periods=1, settle_periods=0,
                sensor_timeout=0.5,
                command_timeout=1.0, move_threshold=0.2, turn_threshold=0.01, start_tolerance=10.0,
                start_turn_tolerance=0.3)
    return Settings(**{**base, **kw})


def _fresh(now: float, pose: Pose) -> Readings:
    r = Readings(pose=pose, pose_time=now)
    r.scan_time[:] = now
    return r


def test_step_machine_pushes_observes_truncates_and_waits_for_the_operator():
    core = DriverCore(_settings(), Goal(50, 160, 20), Pose2D(50, 40, 0), MotionModel(ObjectSpec(), 4.0))
    start = Pose(50.0, 40.0, 0.0)
    assert core.tick(0.0, _fresh(0.0, start)).observation is None  # not started
    assert core.start(0.0) and not core.start(0.0)
    first = core.tick(0.1, _fresh(0.1, start)).observation
    assert (first.episode, first.step, first.learning) == (0, 0, True)
    assert not (first.moved or first.collided)
    now = 0.1
    for step in range(1, 4):  # the robot never moves: every step collided, truncated at max_steps 3
        assert core.on_command([0, 0, 0, 0], 1.0, now) is None
        assert core.on_command([0, 0, 0, 0], 1.0, now) is not None  # one command per observation
        now += 0.1
        pushing = core.tick(now, _fresh(now, start))
        assert pushing.observation is None and pushing.forces[0] == pytest.approx([math.sqrt(0.5)] * 2)
        now += 0.1
        assert not core.tick(now, _fresh(now - 0.2, start)).observation  # no pose since the pushes
        got = core.tick(now, _fresh(now, start))
        assert not got.forces.any() and got.observation.step == step and got.observation.collided
    assert got.observation.truncated and got.observation.collisions == 3 and not got.observation.done
    core.on_command([0, 0, 0, 0], 1.0, now)  # answers the final observation: its pushes are ignored
    assert core.phase is Phase.RESET and not core.tick(now, _fresh(now, start)).forces.any()
    ok, why = core.operator_reset(now, _fresh(now, Pose(80.0, 40.0, 0.0)))
    assert not ok and "30.000 and 0.000 rad from the start" in why
    assert core.operator_reset(now, _fresh(now, Pose(52.0, 41.0, 0.1)))[0]
    evaluation = core.tick(now + 0.1, _fresh(now + 0.1, start)).observation
    assert (evaluation.episode, evaluation.step, evaluation.learning) == (1, 0, False)
    core.on_command([1, 1, 1, 1], 1.0, now)
    core.tick(now + 0.2, _fresh(now + 0.2, start))
    moved = core.tick(now + 0.3, _fresh(now + 0.3, Pose(50.0, 41.0, 0.0))).observation
    assert moved.moved and not moved.collided and moved.path_length == pytest.approx(1.0)


def test_stale_sensors_hold_the_step():
    core = DriverCore(_settings(), Goal(50, 160, 20), Pose2D(50, 40, 0), MotionModel(ObjectSpec(), 4.0))
    start = Pose(50.0, 40.0, 0.0)
    core.start(0.0)
    r = _fresh(0.0, start)
    r.scan_time[2] = -math.inf
    held = core.tick(0.1, r)
    assert held.observation is None and held.held == "no scan on scan 2 yet"
    core.tick(0.1, _fresh(0.1, start))
    core.on_command([0, 0, 0, 0], 1.0, 0.1)
    stale = core.tick(1.0, _fresh(0.1, start))
    assert not stale.forces.any() and stale.held == "pose is 0.90 s old (sensor_timeout 0.5 s)"
    assert core.tick(1.1, _fresh(1.1, start)).forces.any()  # fresh again: the pushes go on


# -- the node, against a test node playing the robots ------------------------------------------------
rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import LaserScan  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from piano_contract import codec, middleware, names  # noqa: E402
from piano_driver.driver_node import DriverNode, scan_topic, wrench_topic  # noqa: E402
from piano_interfaces.msg import Command, Observation  # noqa: E402

try:  # the graph's Fast DDS profile, as piano run gives every node
    os.environ.update(middleware.with_profile(os.environ))
except middleware.ProfileError:
    pass

START = (50.0, 40.0, 0.0)  # the open world's start
ODOM_IN_MAP = (10.0, -5.0, 0.3)  # the test robots' odom frame in the map (TF route)
CORNERS = np.array([[20, 10], [-20, 10], [-20, -10], [20, -10]], dtype=float)


@pytest.fixture(scope="module")
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


class Robots(Node):
    """The four robots and the object: odometry and scans at 50 Hz; the wrenches move the object (a
    quasi-static point of view: velocity along the resultant, turn rate by the moment) unless `mobile`
    is off (something holds it)."""

    def __init__(self, layouts=LAYOUTS):
        super().__init__(f"robots_{random.randint(0, 10**9)}")
        self.pose = list(START)
        self.mobile, self.odom_on, self.tf_on = True, True, False
        self.forces = np.zeros((4, 2))
        self.wrenches: list[list[WrenchStamped]] = [[] for _ in range(4)]
        for i in range(4):
            self.create_subscription(WrenchStamped, wrench_topic(i), lambda m, i=i: self._on_wrench(i, m), 10)
        self.odom = self.create_publisher(Odometry, "/piano/odom", 10)
        self.scans = [self.create_publisher(LaserScan, scan_topic(i), 10) for i in range(4)]
        self.messages = []
        for i, (start, inc, count) in enumerate(layouts):
            m = LaserScan()
            m.header.frame_id = f"piano_corner_{i}"
            m.angle_min, m.angle_increment = start, inc
            m.angle_max = start + inc * (count - 1)
            m.range_min, m.range_max = 0.01, 100.0
            m.ranges = beam_values(i, count).tolist()
            self.messages.append(m)
        self.create_timer(0.02, self._tick)

    def _on_wrench(self, i, msg):
        self.wrenches[i].append(msg)
        self.forces[i] = msg.wrench.force.x, msg.wrench.force.y

    def _tick(self):
        x, y, theta = self.pose
        if self.mobile:
            c, s = math.cos(theta), math.sin(theta)
            fx, fy = self.forces.sum(axis=0)
            moment = float((CORNERS[:, 0] * self.forces[:, 1] - CORNERS[:, 1] * self.forces[:, 0]).sum())
            self.pose = [x + 0.5 * (c * fx - s * fy), y + 0.5 * (s * fx + c * fy), theta + 0.002 * moment]
        stamp = self.get_clock().now().to_msg()
        if self.odom_on:
            o = Odometry()
            o.header.frame_id, o.child_frame_id, o.header.stamp = "map", "piano", stamp
            o.pose.pose.position.x, o.pose.pose.position.y = self.pose[0], self.pose[1]
            o.pose.pose.orientation.z, o.pose.pose.orientation.w = math.sin(self.pose[2] / 2), \
                math.cos(self.pose[2] / 2)
            self.odom.publish(o)
        if self.tf_on:
            self._publish_tf(stamp)
        for pub, m in zip(self.scans, self.messages, strict=True):
            m.header.stamp = stamp
            pub.publish(m)

    def _publish_tf(self, stamp):
        """The pose as TF: map -> odom (static, turned and shifted) -> piano (dynamic), as a robot's
        localisation and odometry would give it."""
        from geometry_msgs.msg import TransformStamped
        from rclpy.qos import DurabilityPolicy, QoSProfile
        from tf2_msgs.msg import TFMessage

        def transform(parent, child, x, y, yaw):
            t = TransformStamped()
            t.header.frame_id, t.child_frame_id, t.header.stamp = parent, child, stamp
            t.transform.translation.x, t.transform.translation.y = x, y
            t.transform.rotation.z, t.transform.rotation.w = math.sin(yaw / 2), math.cos(yaw / 2)
            return t

        if not hasattr(self, "tf"):
            self.tf = self.create_publisher(TFMessage, "/tf", 10)
            static = self.create_publisher(TFMessage, "/tf_static",
                                           QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
            static.publish(TFMessage(transforms=[transform("map", "odom", *ODOM_IN_MAP)]))
        ox, oy, oa = ODOM_IN_MAP
        x, y, theta = self.pose
        c, s = math.cos(-oa), math.sin(-oa)
        dx, dy = x - ox, y - oy
        self.tf.publish(TFMessage(transforms=[transform("odom", "piano", c * dx - s * dy, s * dx + c * dy,
                                                        theta - oa)]))


class Bench:
    """The driver and the robots on one executor, and a test node in the agents' place."""

    def __init__(self, **params):
        base = {"scenario": "open", "episodes": 2, "eval_episodes": 0, "max_steps": 50, "rate": 20.0,
                "sensor_timeout": 0.3, "command_timeout": 0.5}
        base.update(params)
        self.driver = DriverNode(parameter_overrides=[Parameter(k, value=v) for k, v in base.items()])
        self.robots = Robots()
        self.node = Node(f"agents_{random.randint(0, 10**9)}")
        self.executor = SingleThreadedExecutor()
        for n in (self.driver, self.robots, self.node):
            self.executor.add_node(n)
        self.observations: list[codec.ObservationBatch] = []
        self.node.create_subscription(Observation, names.OBSERVATION_TOPIC,
                                      lambda m: self.observations.append(codec.decode_observation(m)),
                                      codec.STEP_QOS)
        self.diagnostics: list[DiagnosticArray] = []
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, 100)
        self.commands = self.node.create_publisher(Command, names.COMMAND_TOPIC, codec.STEP_QOS)

    def spin_until(self, predicate, timeout=10.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end and not predicate():
            self.executor.spin_once(timeout_sec=0.01)
        return predicate()

    def idle(self, seconds):
        self.spin_until(lambda: False, seconds)

    def start(self):
        client = self.node.create_client(Trigger, names.START_SERVICE)
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(Trigger.Request())
        assert self.spin_until(future.done)
        assert future.result().success
        assert self.spin_until(lambda: self.observations), "no observation 0"

    def command(self, push):
        last = self.observations[-1]
        self.commands.publish(codec.CommandWriter().fill(last.stamp, last.copy, np.asarray([push]),
                                                         np.zeros((1, 4))))

    def step(self, push, timeout=5.0):
        n = len(self.observations)
        self.command(push)
        assert self.spin_until(lambda: len(self.observations) > n, timeout), "no observation"
        return self.observations[-1]

    def status(self, key):
        for array in reversed(self.diagnostics):
            for s in array.status:
                if s.name == f"piano_sim: {key}":
                    return s
        return None

    def close(self):
        for n in (self.driver, self.robots, self.node):
            self.executor.remove_node(n)
            n.destroy_node()


@pytest.fixture
def bench(ros):
    made = []

    def make(**params):
        made.append(Bench(**params))
        return made[-1]

    yield make
    for b in made:
        b.close()


def test_the_five_ranges_of_each_corner_by_angle_from_scans_of_other_layouts(bench):
    b = bench()
    b.start()
    first = b.observations[0]
    assert first.copy.tolist() == [0] and first.step.tolist() == [0] and first.range_max == 30.0
    assert (first.x[0], first.y[0], first.theta[0]) == pytest.approx(START)
    want = np.array([[beam_values(i, LAYOUTS[i][2])[nearest_beam(a, LAYOUTS[i])]
                      for a in scan.ray_angles()[i]] for i in range(4)], dtype=np.float32)
    np.testing.assert_array_equal(first.ranges[0], want)


def test_moved_then_collided_when_the_robot_is_held_and_the_wrenches(bench):
    b = bench()
    b.start()
    moved = b.step([0, 0, 0, 0])  # unanimous push at pi/4
    assert moved.moved[0] and not moved.collided[0] and moved.path_length[0] > 0.2
    assert moved.x[0] > START[0] and moved.y[0] > START[1]
    pushes = [[w for w in b.robots.wrenches[i] if w.wrench.force.x or w.wrench.force.y] for i in range(4)]
    for i, sent in enumerate(pushes):
        assert sent and sent[0].header.frame_id == f"piano_corner_{i}"
        f = sent[0].wrench.force
        assert (f.x, f.y, f.z) == pytest.approx((math.sqrt(0.5), math.sqrt(0.5), 0.0))
    b.robots.mobile = False  # something holds the object
    held = b.step([1, 1, 1, 1])
    assert held.collided[0] and not held.moved[0] and held.collisions[0] == 1 and held.step[0] == 2
    # the graph goes silent: no command for the last observation; the robots stay stopped, a diagnostic
    assert b.spin_until(lambda: (s := b.status("graph")) is not None and "no command" in s.message, 3.0)
    assert all(not w[-1].wrench.force.x and not w[-1].wrench.force.y for w in b.robots.wrenches)


def test_the_pose_from_tf_through_a_frame_chain(bench):
    """pose_source:=tf: map -> odom -> piano from /tf_static and /tf (tf2_msgs: a ROS install's, or the
    set-up's stand-in), composed in the plane; no odometry at all."""
    b = bench(pose_source="tf")
    b.robots.odom_on, b.robots.tf_on = False, True
    b.start()
    first = b.observations[0]
    assert (first.x[0], first.y[0], first.theta[0]) == pytest.approx(START, abs=1e-9)
    moved = b.step([0, 0, 0, 0])
    assert moved.moved[0] and moved.x[0] > START[0] and moved.y[0] > START[1]
    assert (moved.x[0], moved.y[0], moved.theta[0]) == pytest.approx(b.robots.pose, abs=0.5)


def test_a_pose_that_stops_arriving_holds_the_step(bench):
    b = bench()
    b.start()
    b.robots.odom_on = False
    b.idle(0.5)  # past sensor_timeout
    sent = [len(w) for w in b.robots.wrenches]
    b.command([0, 0, 0, 0])
    b.idle(1.0)
    assert len(b.observations) == 1  # no observation without a pose
    after = [w for i, ws in enumerate(b.robots.wrenches) for w in ws[sent[i]:]]
    assert len(after) >= 4 * 5 and not any(w.wrench.force.x or w.wrench.force.y for w in after)
    status = b.status("sensors")
    assert status is not None and status.level == DiagnosticStatus.WARN and "/piano/odom is" in status.message
    assert "robots stopped" in b.status("step").message
    b.robots.odom_on = True  # back: the step goes on
    assert b.spin_until(lambda: len(b.observations) == 2, 5.0)
    assert b.observations[-1].moved[0]


def test_a_scan_whose_fan_misses_a_ray_is_refused_naming_the_topic(bench):
    b = bench()
    narrow = (DIAGONALS[2] - 1.0, 0.01, 201)
    b.robots.messages[2].angle_min, b.robots.messages[2].angle_increment = narrow[0], narrow[1]
    b.robots.messages[2].ranges = beam_values(2, narrow[2]).tolist()
    client = b.node.create_client(Trigger, names.START_SERVICE)
    assert client.wait_for_service(timeout_sec=10.0)
    future = client.call_async(Trigger.Request())
    b.idle(1.0)
    assert future.done() and not b.observations
    status = b.status("sensors")
    assert status is not None and status.message.startswith("/piano/corner_2/scan: ray 0 at")


def test_episode_reset_by_the_operator(bench):
    b = bench(max_steps=1)
    b.start()
    final = b.step([0, 0, 0, 0])
    assert final.truncated[0] and not final.done
    b.command([0, 0, 0, 0])  # answers the final observation: the driver waits for the object
    b.idle(0.5)
    assert len(b.observations) == 2
    client = b.node.create_client(Trigger, "/piano_sim/reset_episode")
    assert client.wait_for_service(timeout_sec=5.0)

    def reset():
        future = client.call_async(Trigger.Request())
        assert b.spin_until(future.done)
        return future.result()

    b.robots.mobile = False
    b.robots.pose = [90.0, 40.0, 0.0]
    b.idle(0.2)  # the new pose reaches the driver
    refused = reset()
    assert not refused.success and "from the start" in refused.message
    b.robots.pose = list(START)
    b.idle(0.2)
    assert reset().success
    assert b.spin_until(lambda: len(b.observations) == 3, 3.0)
    nxt = b.observations[-1]
    assert (nxt.episode[0], nxt.step[0]) == (1, 0)


def _driver_process(*args):
    return [sys.executable, "-m", "piano_driver.driver_node", "--ros-args", *args]


def test_sigint_leaves_zero_wrenches_on_every_corner(ros, tmp_path):
    """The node as a process, pushing (push_periods long), gets SIGINT: the last wrench of every corner
    is zero, and it exits with status 0."""
    robots = Robots()
    agents = Node(f"agents_{random.randint(0, 10**9)}")
    executor = SingleThreadedExecutor()
    for n in (robots, agents):
        executor.add_node(n)
    got = []
    agents.create_subscription(Observation, names.OBSERVATION_TOPIC, got.append, codec.STEP_QOS)
    commands = agents.create_publisher(Command, names.COMMAND_TOPIC, codec.STEP_QOS)
    log = open(tmp_path / "driver.log", "w")
    args = ["-p", "scenario:=open", "-p", "rate:=20.0", "-p", "push_periods:=1000", "-p",
            "command_timeout:=100.0"]
    proc = subprocess.Popen(_driver_process(*args), stdout=log, stderr=subprocess.STDOUT)

    def spin_until(predicate, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end and not predicate():
            executor.spin_once(timeout_sec=0.01)
        return predicate()

    try:
        client = agents.create_client(Trigger, names.START_SERVICE)
        assert client.wait_for_service(timeout_sec=20.0)
        future = client.call_async(Trigger.Request())
        assert spin_until(lambda: got, 10.0)
        first = codec.decode_observation(got[0])
        assert spin_until(lambda: commands.get_subscription_count() > 0, 5.0)
        commands.publish(codec.CommandWriter().fill(first.stamp, first.copy, np.array([[2, 2, 2, 2]]),
                                                    np.zeros((1, 4))))
        pushing = lambda: all(w and w[-1].wrench.force.x < 0 for w in robots.wrenches)  # noqa: E731
        assert spin_until(pushing, 5.0), "no push"
        proc.send_signal(signal.SIGINT)
        spin_until(lambda: proc.poll() is not None, 5.0)
        spin_until(lambda: False, 0.3)  # what was in flight
        assert proc.returncode == 0
        assert future.done()
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
        for n in (robots, agents):
            executor.remove_node(n)
            n.destroy_node()
    assert all(not w[-1].wrench.force.x and not w[-1].wrench.force.y for w in robots.wrenches), \
        (tmp_path / "driver.log").read_text()
    assert "robots stopped: zero wrench on every corner" in (tmp_path / "driver.log").read_text()


@pytest.mark.parametrize("args, words", [
    (["-p", "rate:=0.0"], "parameter rate = 0.0 refused: must be a number in [0.1, 1000]"),
    (["-p", "envs:=2"], "parameter envs = 2 refused: the driver drives one object (N = 1)"),
    (["-p", "pose_source:=gps"], "parameter pose_source = 'gps' refused: must be odom or tf"),
    (["-p", "push_periods:=0"], "parameter push_periods = 0 refused: must be an integer in 1..100000"),
    ([], "parameter scenario = '' refused: empty"),
    (["-p", "scenario:=/nonexistent/world.yaml"], "parameter scenario = '/nonexistent/world.yaml' refused"),
])
def test_bad_parameters_are_refused_with_a_reason(args, words):
    scenario = [] if any(a.startswith("scenario") for a in args) or not args else ["-p", "scenario:=open"]
    done = subprocess.run(_driver_process(*scenario, *args), capture_output=True, text=True, timeout=30)
    lines = [line for line in (done.stdout + done.stderr).splitlines() if line.strip()]
    assert done.returncode == 2 and len(lines) == 1, lines
    assert words in lines[0]


ROBOTS_SCRIPT = '''
import math, numpy as np, rclpy
from rclpy.node import Node
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import LaserScan
from std_srvs.srv import Trigger
START = (50.0, 40.0, 0.0)
C = np.array([[20, 10], [-20, 10], [-20, -10], [20, -10]], float)
class Robots(Node):  # a stand-in that can teleport: it offers /piano/reset
    def __init__(self):
        super().__init__("robots")
        self.pose, self.f, self.resets = list(START), np.zeros((4, 2)), 0
        for i in range(4):
            topic = f"/piano/corner_{i}/wrench"
            self.create_subscription(WrenchStamped, topic, lambda m, i=i: self.w(i, m), 10)
        self.odom = self.create_publisher(Odometry, "/piano/odom", 10)
        self.scans = [self.create_publisher(LaserScan, f"/piano/corner_{i}/scan", 10) for i in range(4)]
        self.create_service(Trigger, "/piano/reset", self.reset)
        self.create_timer(0.01, self.tick)
    def w(self, i, m):
        self.f[i] = m.wrench.force.x, m.wrench.force.y
    def reset(self, request, response):
        self.pose, self.resets = list(START), self.resets + 1
        self.f[:] = 0
        print(f"reset {self.resets}", flush=True)
        response.success, response.message = True, "at the start"
        return response
    def tick(self):
        x, y, t = self.pose
        c, s = math.cos(t), math.sin(t)
        fx, fy = self.f.sum(0)
        moment = float((C[:, 0] * self.f[:, 1] - C[:, 1] * self.f[:, 0]).sum())
        self.pose = [x + 0.3 * (c * fx - s * fy), y + 0.3 * (s * fx + c * fy), t + 0.001 * moment]
        o = Odometry()
        o.header.frame_id, o.child_frame_id = "map", "piano"
        o.header.stamp = self.get_clock().now().to_msg()
        o.pose.pose.position.x, o.pose.pose.position.y = self.pose[:2]
        q = o.pose.pose.orientation
        q.z, q.w = math.sin(self.pose[2] / 2), math.cos(self.pose[2] / 2)
        self.odom.publish(o)
        for i, p in enumerate(self.scans):
            m = LaserScan()
            m.header.frame_id = f"piano_corner_{i}"
            m.angle_min, m.angle_increment = -math.pi, 2 * math.pi / 360
            m.angle_max, m.range_max, m.ranges = math.pi - m.angle_increment, 100.0, [math.inf] * 360
            p.publish(m)
rclpy.init()
try:
    rclpy.spin(Robots())
except BaseException:
    pass
'''


def test_the_driver_joins_piano_run_external_sim(tmp_path):
    """piano run --external sim, the driver started as docs/interfaces.md says (params.yaml, node name
    piano_sim), robots that teleport on /piano/reset (auto_reset): the run completes, one reset per
    episode boundary."""
    from test_bringup import _graph_env, _installed, _piano, _wait_for

    from piano_bringup import launcher

    if not _installed():
        pytest.skip("node executables not installed: . scripts/setup.sh")
    env = _graph_env()
    out, err = tmp_path / "run", tmp_path / "stderr.txt"
    (tmp_path / "robots.py").write_text(ROBOTS_SCRIPT)
    command = _piano("run", "open", "--episodes", "2", "--eval-episodes", "1", "--max-steps", "10",
                     "--external", "sim", "--no-progress", "--no-pictures", "--no-record", "-o", str(out),
                     "--startup-timeout", "60")
    procs = []
    with open(err, "w") as err_file, open(tmp_path / "robots.log", "w") as robots_log, \
            open(tmp_path / "driver.log", "w") as driver_log:
        run = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=err_file, text=True)
        try:
            procs.append(subprocess.Popen([sys.executable, str(tmp_path / "robots.py")], env=env,
                                          stdout=robots_log, stderr=subprocess.STDOUT))
            _wait_for(lambda: "join with" in err.read_text() or run.poll() is not None, 30, "the join line")
            driver = [str(launcher.executable_path("piano_driver", "driver_node")), "--ros-args",
                      "--params-file", str(out / "params.yaml"), "-r", "__node:=piano_sim",
                      "-p", "rate:=50.0", "-p", "auto_reset:=true"]
            procs.append(subprocess.Popen(driver, env=env, stdout=driver_log, stderr=subprocess.STDOUT))
            run.communicate(timeout=150)
        finally:
            for p in [run, *procs]:
                if p.poll() is None:
                    p.send_signal(signal.SIGINT)
                    try:
                        p.wait(timeout=5)
                    except subprocess.TimeoutExpired:
                        p.kill()
    logs = err.read_text()[-3000:] + (tmp_path / "driver.log").read_text()[-2000:]
    assert run.returncode == 0, logs
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 2 and summary["eval_episodes"] == 1 and summary["external"] == "piano_sim"
    assert "run done:" in (tmp_path / "driver.log").read_text(), logs
    assert "reset 2" in (tmp_path / "robots.log").read_text()  # between the three episodes
