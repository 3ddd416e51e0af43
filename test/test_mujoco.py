"""piano_mujoco: the MuJoCo stand-in for the robots (docs/mujoco.md).

First the plain modules (world building and stepping, no ROS): pushes turn and translate the body as
r x F and F say, friction stops it, walls block it, the wall boxes cover exactly the occupied cells,
and the scans see the walls where an independent grid traversal (piano_sim.collision.ray_distance) says,
never the body itself. Then the node through rclpy, in this process and as an executable.
"""

import math
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ["ROS_DOMAIN_ID"] = str(random.randint(100, 200))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

mujoco = pytest.importorskip("mujoco")

from piano_mujoco.sim import MujocoSim, ScanLayout  # noqa: E402
from piano_mujoco.world import (  # noqa: E402
    WALL_GROUP,
    WorldOptions,
    cell_rectangles,
    outward_angles,
    wall_boxes,
)
from piano_sim.collision import ray_distance  # noqa: E402
from piano_sim.world import Pose2D, load  # noqa: E402

RES = 0.05  # m per cell of the test world
COLS, ROWS = 120, 80  # 6 x 4 m
ORIGIN = (-1.0, -0.5)
LENGTH, WIDTH, MASS = 1.0, 0.5, 2.0
START = (2.0, 1.5)  # the middle of the map


def write_pgm(path: Path, occupied: np.ndarray) -> None:
    """occupied[iy, ix] with row 0 the lowest y, as a binary PGM (image row 0 is the top)."""
    pixels = np.where(occupied[::-1], 0, 254).astype(np.uint8)
    path.write_bytes(f"P5\n{pixels.shape[1]} {pixels.shape[0]}\n255\n".encode() + pixels.tobytes())


def box_world(directory: Path, *, pillar: bool = True) -> tuple[Path, np.ndarray]:
    """A 6 x 4 m room in metres (negative origin): walls 2 cells thick around, and a pillar east of the
    start; returns the scenario path and the occupancy grid."""
    occupied = np.zeros((ROWS, COLS), dtype=bool)
    occupied[:2], occupied[-2:], occupied[:, :2], occupied[:, -2:] = True, True, True, True
    if pillar:
        occupied[30:50, 80:90] = True  # x in [3.0, 3.5), y in [1.0, 2.0)
    write_pgm(directory / "box.pgm", occupied)
    (directory / "box_map.yaml").write_text(
        f"image: box.pgm\nresolution: {RES}\norigin: [{ORIGIN[0]}, {ORIGIN[1]}, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.25\nmode: trinary\n")
    (directory / "box.yaml").write_text(
        f"name: box\nmap: box_map.yaml\nstart: {{x: {START[0]}, y: {START[1]}, theta: 0.0}}\n"
        f"goal: {{x: 0.5, y: 0.5, half_size: 0.3}}\n"
        f"object: {{length: {LENGTH}, width: {WIDTH}, mass: {MASS}}}\n")
    return directory / "box.yaml", occupied


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    path, occupied = box_world(tmp_path_factory.mktemp("mujoco_world"))
    return load(path), occupied


@pytest.fixture
def sim(world):
    return MujocoSim(world[0])


def run(sim: MujocoSim, seconds: float) -> None:
    sim.step(int(round(seconds / sim.timestep)))


def set_pushes(sim: MujocoSim, pushes) -> None:
    for i, (fx, fy) in enumerate(pushes):
        sim.set_push(i, fx, fy)


# -- the world ---------------------------------------------------------------------------------------
def test_rectangles_cover_exactly_the_occupied_cells():
    rng = np.random.default_rng(3)
    for density in (0.1, 0.5, 0.9):
        occupied = rng.random((37, 53)) < density
        cover = np.zeros(occupied.shape, dtype=int)
        for x0, y0, x1, y1 in cell_rectangles(occupied):
            assert x0 < x1 and y0 < y1
            cover[y0:y1, x0:x1] += 1
        np.testing.assert_array_equal(cover, occupied.astype(int))  # all covered, none twice
    # big solid regions stay few boxes: a ring of walls is 4, a block 1
    ring = np.zeros((100, 100), dtype=bool)
    ring[:3], ring[-3:], ring[:, :3], ring[:, -3:] = True, True, True, True
    assert len(cell_rectangles(ring)) == 4
    assert len(cell_rectangles(np.ones((50, 70), dtype=bool))) == 1


def test_wall_boxes_hold_exactly_the_occupied_points(world, sim):
    scenario, occupied = world
    boxes = wall_boxes(scenario.map)
    assert len(boxes) == 5  # four walls and the pillar
    rng = np.random.default_rng(0)
    points = rng.uniform([ORIGIN[0], ORIGIN[1]], [ORIGIN[0] + COLS * RES, ORIGIN[1] + ROWS * RES], (4000, 2))
    ix = np.floor((points[:, 0] - ORIGIN[0]) / RES + 1e-9).astype(int)
    iy = np.floor((points[:, 1] - ORIGIN[1]) / RES + 1e-9).astype(int)
    for (px, py), want in zip(points, occupied[iy, ix], strict=True):
        assert any(b.contains(px, py) for b in boxes) == want, (px, py)
    # the model holds them (and four borders outside the map), the body and the floor
    model = sim.model
    assert int((model.geom_group == WALL_GROUP).sum()) == 5 + 4
    assert model.ngeom == 5 + 4 + 2
    assert sim.pose() == pytest.approx((*START, 0.0))


def test_scale_and_mass_options(world):
    scenario, _ = world
    sim = MujocoSim(scenario, WorldOptions(scale=2.0, mass=5.0))
    assert sim.pose()[:2] == pytest.approx((2 * START[0], 2 * START[1]))
    assert sim.corners[0] == pytest.approx((LENGTH, WIDTH))  # (a, b) doubled
    assert sim.model.body_mass[sim.body] == pytest.approx(5.0)
    assert MujocoSim(scenario).model.body_mass[sim.body] == pytest.approx(MASS)  # the scenario's
    with pytest.raises(ValueError, match="height"):
        MujocoSim(scenario, WorldOptions(height=0.0))


# -- pushes --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("sign", [1, -1])
def test_opposite_pushes_at_two_corners_turn_the_body_as_r_cross_f(sim, sign):
    f = 20.0 * sign
    set_pushes(sim, [(-f, 0.0), (0, 0), (f, 0.0), (0, 0)])  # corner 0 (+a, +b) and corner 2 (-a, -b)
    fx, fy, moment = sim.body_wrench()
    assert (fx, fy) == (0.0, 0.0) and moment == pytest.approx(2 * (WIDTH / 2) * f)
    run(sim, 0.4)
    x, y, yaw = sim.pose()
    vx, vy, wz = sim.twist()
    assert np.sign(yaw) == np.sign(moment) and np.sign(wz) == np.sign(moment) and abs(yaw) > 0.05
    assert math.hypot(x - START[0], y - START[1]) < 1e-3  # no resultant: it turns in place


def test_the_turn_follows_the_moment_of_inertia_without_friction(world):
    scenario, _ = world
    sim = MujocoSim(scenario, WorldOptions(friction=0.0))
    set_pushes(sim, [(0.0, 3.0), (0, 0), (0.0, -3.0), (0, 0)])  # M = 2 a f
    inertia = MASS * ((LENGTH / 2) ** 2 + (WIDTH / 2) ** 2) / 3  # the paper's I = M (a^2 + b^2) / 3
    run(sim, 0.2)
    assert sim.twist()[2] == pytest.approx(2 * (LENGTH / 2) * 3.0 / inertia * 0.2, rel=0.02)


def test_equal_pushes_translate_without_turning(sim):
    set_pushes(sim, [(5.0, 0.0)] * 4)  # 0.23 m in 0.3 s: short of the pillar 0.5 m east
    assert sim.body_wrench() == (20.0, 0.0, 0.0)
    run(sim, 0.3)
    x, y, yaw = sim.pose()
    vx, vy, wz = sim.twist()
    assert x > START[0] + 0.1 and abs(y - START[1]) < 1e-6 and abs(yaw) < 1e-6 and abs(wz) < 1e-6
    # F - mu M g = M a (Coulomb friction of the floor, g = 9.81)
    assert vx == pytest.approx((20.0 - 0.5 * MASS * 9.81) / MASS * 0.3, rel=0.05)


def test_pushes_turn_with_the_body(world):
    """A body-frame push keeps pushing along the body's x axis after the body has turned."""
    sim = MujocoSim(world[0])
    sim.reset(Pose2D(*START, math.pi / 2))
    set_pushes(sim, [(10.0, 0.0)] * 4)
    run(sim, 0.3)
    x, y, yaw = sim.pose()
    assert y > START[1] + 0.1 and abs(x - START[0]) < 1e-6 and yaw == pytest.approx(math.pi / 2)
    assert sim.twist()[0] > 0.5 and abs(sim.twist()[1]) < 1e-6  # body frame: forward, no sideways


def test_friction_stops_the_body_and_holds_it_against_small_pushes(sim):
    set_pushes(sim, [(10.0, 5.0), (10.0, 5.0), (10.0, -5.0), (10.0, 5.0)])
    run(sim, 0.3)
    assert math.hypot(*sim.twist()[:2]) > 0.5 and abs(sim.twist()[2]) > 0.01
    set_pushes(sim, [(0.0, 0.0)] * 4)
    run(sim, 1.0)
    vx, vy, wz = sim.twist()
    assert math.hypot(vx, vy) < 1e-3 and abs(wz) < 1e-3
    still = sim.pose()
    set_pushes(sim, [(1.0, 0.0)] * 4)  # 4 N < mu M g = 9.8 N: static friction holds
    run(sim, 1.0)
    assert sim.pose() == pytest.approx(still, abs=1e-3)


def test_a_wall_stops_the_body(sim):
    """Pushed east into the pillar (its face at x = 3.0): the body stops at it, never through it."""
    set_pushes(sim, [(15.0, 0.0)] * 4)
    run(sim, 3.0)
    x, y, yaw = sim.pose()
    assert x + LENGTH / 2 == pytest.approx(3.0, abs=0.01)
    assert abs(sim.twist()[0]) < 1e-2


def test_max_force_cuts_long_pushes(world):
    sim = MujocoSim(world[0], max_force=5.0)
    sim.set_push(1, 30.0, 40.0)
    assert sim.pushes[1] == pytest.approx((3.0, 4.0))
    with pytest.raises(ValueError, match="not finite"):
        sim.set_push(0, math.nan, 0.0)


def test_reset_puts_the_body_back_at_rest_and_time_goes_on(sim):
    set_pushes(sim, [(10.0, 0.0)] * 4)
    run(sim, 0.5)
    t = sim.time
    sim.reset()
    assert sim.pose() == pytest.approx((*START, 0.0)) and sim.twist() == (0.0, 0.0, 0.0)
    assert sim.time == t and not sim.pushes.any()
    sim.reset(Pose2D(1.0, 1.0, 0.5))
    assert sim.pose() == pytest.approx((1.0, 1.0, 0.5))


# -- scans -----------------------------------------------------------------------------------------
def grid_ranges(scenario, sim: MujocoSim, corner: int, layout: ScanLayout) -> np.ndarray:
    """The same beams by an exact grid traversal of the occupancy map (outside the map counts as wall)."""
    m = scenario.map
    px, py = sim.corner_points()[corner]
    yaw = sim.pose()[2]
    return np.array([ray_distance(m.occupied, m.resolution, m.origin_x, m.origin_y, px, py, math.cos(a),
                                  math.sin(a), layout.range_max) for a in yaw + layout.angles()])


def default_layouts(range_max: float = 30.0) -> list[ScanLayout]:
    half = 3 * math.pi / 4
    return [ScanLayout(o - half, o + half, 271, 0.0, range_max) for o in outward_angles()]


def test_scans_see_the_walls_at_the_right_distances(world, sim):
    scenario, _ = world
    layouts = default_layouts()
    # straight beams at the start: corner 0 (2.5, 1.75) east to the pillar face x = 3.0, north to the wall
    # face y = 3.4; corner 2 (1.5, 1.25) west to x = -0.9, south to y = -0.4
    r0, r2 = sim.scan(0, layouts[0]), sim.scan(2, layouts[2])
    assert (layouts[0].angle_min, layouts[0].increment) == pytest.approx((-math.pi / 2, math.radians(1)))
    assert r0[90] == pytest.approx(0.5, abs=1e-6) and r0[180] == pytest.approx(1.65, abs=1e-6)
    assert r2[90] == pytest.approx(2.4, abs=1e-6) and r2[180] == pytest.approx(1.65, abs=1e-6)
    # every beam of every corner, at the start and turned, against the grid traversal: within a cell
    for pose in (None, Pose2D(1.2, 2.1, 0.7), Pose2D(3.9, 1.4, -2.3)):
        if pose is not None:
            sim.reset(pose)
        for i, layout in enumerate(layouts):
            got, want = sim.scan(i, layout), grid_ranges(scenario, sim, i, layout)
            assert got.dtype == np.float32 and got.shape == (271,)
            assert np.isfinite(got).all() and np.isfinite(want).all()  # the room is smaller than 30 m
            np.testing.assert_allclose(got, want, atol=RES, err_msg=f"corner {i} at {pose}")


def test_nothing_within_range_max_reads_inf(world, sim):
    layout = ScanLayout(-math.pi / 2, math.pi, 271, 0.0, 1.0)  # corner 0: only the pillar, 0.5 m east
    ranges = sim.scan(0, layout)
    want = grid_ranges(world[0], sim, 0, layout)
    np.testing.assert_array_equal(np.isinf(ranges), np.isinf(want))
    assert np.isinf(ranges).sum() > 100 and ranges[90] == pytest.approx(0.5, abs=1e-6)


def test_the_body_is_not_seen_by_its_own_scans(world, sim):
    """A full turn of beams from corner 0: those pointing into the body read the wall beyond it."""
    layout = ScanLayout(-math.pi, math.pi, 361, 0.0, 30.0)
    ranges = sim.scan(0, layout)
    into_body = (layout.angles() > -math.pi + 0.05) & (layout.angles() < -math.pi / 2 - 0.05)
    assert into_body.sum() > 50
    diagonal = math.hypot(LENGTH, WIDTH)
    assert (ranges[into_body] > diagonal - 1e-6).all()
    np.testing.assert_allclose(ranges, grid_ranges(world[0], sim, 0, layout), atol=RES)


def test_a_corner_pressed_into_a_wall_reads_zero(world, sim):
    sim.reset(Pose2D(3.0 - LENGTH / 2 + 0.01, START[1], 0.0))  # corner 0 a centimetre inside the pillar
    assert (sim.scan(0, default_layouts()[0]) == 0.0).all()
    assert sim.scan(1, default_layouts()[1]).min() > 0
    near = ScanLayout(-math.pi / 2, math.pi, 271, 0.05, 30.0)  # REP 117: too close to measure is -inf
    assert np.isneginf(sim.scan(0, near)).all()
    sim.reset(Pose2D(3.0 - LENGTH / 2 - 0.02, START[1], 0.0))  # 2 cm short of the pillar
    ranges = sim.scan(0, near)
    assert np.isneginf(ranges[90]) and np.isfinite(ranges[180])


def test_shipped_worlds_build_small(capsys):
    """Every shipped world builds, with far fewer boxes than occupied cells; report costs."""
    for name in ("open", "room", "mouse", "pteranodon", "rooms"):
        scenario = load(name)
        t0 = time.perf_counter()
        sim = MujocoSim(scenario)
        built = time.perf_counter() - t0
        walls = int((sim.model.geom_group == WALL_GROUP).sum())
        assert walls < scenario.map.occupied.sum() / 20
        set_pushes(sim, [(1.0, 1.0)] * 4)
        t0 = time.perf_counter()
        sim.step(500)
        steps = 500 / (time.perf_counter() - t0)
        layouts = default_layouts()
        t0 = time.perf_counter()
        for i in range(4):
            sim.scan(i, layouts[i])
        scans = time.perf_counter() - t0
        with capsys.disabled():
            print(f"\n{name}: {walls} wall boxes, built in {built:.2f} s, {steps:,.0f} steps/s, "
                  f"4 scans of 271 beams in {scans * 1e3:.1f} ms", end="")


# -- the node -------------------------------------------------------------------------------------------
rclpy = pytest.importorskip("rclpy")
from geometry_msgs.msg import PoseWithCovarianceStamped, WrenchStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import LaserScan  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from piano_contract import middleware, runtime  # noqa: E402
from piano_mujoco import mujoco_node  # noqa: E402
from piano_mujoco.mujoco_node import MujocoNode  # noqa: E402

try:
    os.environ.update(middleware.with_profile(os.environ))
except middleware.ProfileError:
    pass

P = Parameter
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


class Harness:
    def __init__(self, node: MujocoNode):
        self.sut = node
        self.node = Node(f"mujoco_harness_{random.randint(0, 10**9)}")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(node)
        self.executor.add_node(self.node)
        self.odom: list[Odometry] = []
        self.node.create_subscription(Odometry, "/piano/odom", self.odom.append, 10)
        self.scans = {i: [] for i in range(4)}
        for i in range(4):
            self.node.create_subscription(LaserScan, f"/piano/corner_{i}/scan", self.scans[i].append, 10)
        self.wrench = [self.node.create_publisher(WrenchStamped, f"/piano/corner_{i}/wrench", 10)
                       for i in range(4)]

    def spin_until(self, predicate, timeout=10.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return predicate()

    def push(self, forces, frame="piano_corner_{i}") -> None:
        for i, (fx, fy) in enumerate(forces):
            msg = WrenchStamped()
            msg.header.frame_id = frame.format(i=i)
            msg.header.stamp = self.node.get_clock().now().to_msg()
            msg.wrench.force.x, msg.wrench.force.y = float(fx), float(fy)
            self.wrench[i].publish(msg)

    def pose(self) -> tuple[float, float, float]:
        p = self.odom[-1].pose.pose
        q = p.orientation
        return p.position.x, p.position.y, math.atan2(2 * q.w * q.z, 1 - 2 * q.z * q.z)

    def close(self) -> None:
        for n in (self.sut, self.node):
            self.executor.remove_node(n)
            n.destroy_node()


@pytest.fixture
def harness(ros, world):
    h = Harness(MujocoNode(parameter_overrides=[P("world", value=world[0].path), P("rate", value=50.0),
                                                P("command_timeout", value=0.3)]))
    assert h.spin_until(lambda: h.odom and all(h.scans.values()))
    yield h
    h.close()


def test_node_pushes_move_the_odometry_and_stop_when_the_wrenches_stop(harness):
    h = harness
    x0, y0, _ = h.pose()
    assert (x0, y0) == pytest.approx(START) and h.odom[-1].header.frame_id == "map"
    assert h.odom[-1].child_frame_id == "piano"
    # corners 1 and 3 push north (body frame, as the corner frames' axes), 0 and 2 nothing: +y, no turn
    end = time.monotonic() + 0.6
    while time.monotonic() < end:
        h.push([(0.0, 0.0), (0.0, 12.0), (0.0, 0.0), (0.0, 12.0)])
        h.spin_until(lambda: False, timeout=0.05)
    x, y, yaw = h.pose()
    twist = h.odom[-1].twist.twist
    assert y > y0 + 0.1 and abs(x - x0) < 1e-3 and abs(yaw) < 1e-3
    assert twist.linear.y > 0.1  # child-frame twist (the body has not turned: the same as map's)
    # no more wrenches: after command_timeout (0.3 s) they count as zero, friction stops the body
    h.spin_until(lambda: False, timeout=1.2)
    assert abs(h.odom[-1].twist.twist.linear.y) < 1e-3
    stopped = h.pose()
    h.spin_until(lambda: False, timeout=0.3)
    assert h.pose() == pytest.approx(stopped, abs=1e-4)
    assert h.sut.rejected == 0


def test_node_turns_by_opposite_pushes_and_twist_is_in_the_body_frame(harness):
    h = harness
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        h.push([(-10.0, 0.0), (0.0, 0.0), (10.0, 0.0), (0.0, 0.0)])  # moment +2 b f: counter-clockwise
        h.spin_until(lambda: False, timeout=0.05)
    assert 0.05 < h.pose()[2] < math.pi and h.odom[-1].twist.twist.angular.z > 0


def test_node_scans_have_the_parameters_layout(ros, world):
    h = Harness(MujocoNode(parameter_overrides=[
        P("world", value=world[0].path), P("rate", value=50.0), P("scan_angle_min", value=-1.0),
        P("scan_angle_max", value=1.0), P("scan_count", value=21), P("range_min", value=0.01),
        P("range_max", value=2.0)]))
    try:
        assert h.spin_until(lambda: all(h.scans.values()))
        for i, outward in enumerate(outward_angles()):
            msg = h.scans[i][-1]
            assert msg.header.frame_id == f"piano_corner_{i}"
            assert (msg.angle_min, msg.angle_max) == pytest.approx((outward - 1.0, outward + 1.0))
            assert msg.angle_increment == pytest.approx(0.1) and len(msg.ranges) == 21
            assert (msg.range_min, msg.range_max) == pytest.approx((0.01, 2.0))
            layout = ScanLayout(msg.angle_min, msg.angle_max, 21, msg.range_min, msg.range_max)
            np.testing.assert_allclose(msg.ranges, h.sut.sim.scan(i, layout), atol=1e-6)
        # corner 0 looks north-east to the pillar (0.5 m east) and out of range (inf) further north
        r0 = np.array(h.scans[0][-1].ranges)
        assert np.isinf(r0).any() and np.isfinite(r0).any()
        # the default: 271 beams over 270 degrees about the outward diagonal
        d = h.sut.get_parameter
        assert (d("scan_count").value, d("range_max").value) == (21, 2.0)
    finally:
        h.close()


def test_node_static_and_dynamic_tf(harness):
    import tf2_msgs.msg as tf2_msgs  # the set-up builds shims/tf2_msgs where no ROS install has one

    h = harness
    static, dynamic = [], []
    h.node.create_subscription(tf2_msgs.TFMessage, "/tf_static", static.append, mujoco_node.TF_STATIC_QOS)
    h.node.create_subscription(tf2_msgs.TFMessage, "/tf", dynamic.append, mujoco_node.TF_QOS)
    assert h.spin_until(lambda: static and dynamic)  # transient local: the late subscriber gets it
    frames = {(t.header.frame_id, t.child_frame_id): t.transform.translation for t in static[0].transforms}
    a, b = LENGTH / 2, WIDTH / 2
    for i, (sx, sy) in enumerate([(1, 1), (-1, 1), (-1, -1), (1, -1)]):
        t = frames[("piano", f"piano_corner_{i}")]
        assert (t.x, t.y) == pytest.approx((sx * a, sy * b))
    t = dynamic[-1].transforms[0]
    assert (t.header.frame_id, t.child_frame_id) == ("map", "piano")


def test_node_tf_messages_with_a_stand_in_type(ros, world, monkeypatch):
    """The TF branch, run here without tf2_msgs: a stand-in TFMessage and recording publishers."""
    from types import SimpleNamespace

    class FakeTF(SimpleNamespace):
        pass

    published: dict[str, list] = {"/tf": [], "/tf_static": []}
    real = MujocoNode.create_publisher

    def create_publisher(self, msg_type, topic, qos):
        if msg_type is FakeTF:
            assert qos.durability == (mujoco_node.TF_STATIC_QOS if topic == "/tf_static" else
                                      mujoco_node.TF_QOS).durability
            return SimpleNamespace(publish=published[topic].append)
        return real(self, msg_type, topic, qos)

    monkeypatch.setattr(mujoco_node, "TFMessage", FakeTF)
    monkeypatch.setattr(MujocoNode, "create_publisher", create_publisher)
    node = MujocoNode(parameter_overrides=[P("world", value=world[0].path), P("body_frame", value="box")])
    try:
        (static,) = published["/tf_static"]
        a, b = LENGTH / 2, WIDTH / 2
        got = {t.child_frame_id: (t.header.frame_id, t.transform.translation.x, t.transform.translation.y,
                                  t.transform.rotation.w) for t in static.transforms}
        assert got == {f"box_corner_{i}": ("box", sx * a, sy * b, 1.0)
                       for i, (sx, sy) in enumerate([(1, 1), (-1, 1), (-1, -1), (1, -1)])}
        node.sim.reset(Pose2D(1.0, 2.0, 0.5))
        node._publish()
        (t,) = published["/tf"][-1].transforms
        assert (t.header.frame_id, t.child_frame_id) == ("map", "box")
        r = t.transform.rotation
        assert (t.transform.translation.x, t.transform.translation.y) == pytest.approx((1.0, 2.0))
        assert (r.z, r.w) == pytest.approx((math.sin(0.25), math.cos(0.25)))
        assert [s.header.frame_id for s in node._scans] == [f"box_corner_{i}" for i in range(4)]
    finally:
        node.destroy_node()


def test_node_tf_missing_is_said(ros, world, monkeypatch):
    """Without tf2_msgs the node publishes odometry only (docs/mujoco.md) and says so."""
    monkeypatch.setattr(mujoco_node, "TFMessage", None)
    node = MujocoNode(parameter_overrides=[P("world", value=world[0].path)])
    try:
        assert node.tf_pub is None
    finally:
        node.destroy_node()


def test_node_reset_service_and_initialpose(harness):
    h = harness
    end = time.monotonic() + 0.4
    while time.monotonic() < end:
        h.push([(10.0, 0.0)] * 4)
        h.spin_until(lambda: False, timeout=0.05)
    assert h.pose()[0] > START[0] + 0.05
    client = h.node.create_client(Trigger, "/piano/reset")
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    assert h.spin_until(future.done) and future.result().success
    h.odom.clear()
    assert h.spin_until(lambda: h.odom)
    assert h.pose() == pytest.approx((*START, 0.0), abs=1e-3)  # the pushes were forgotten too
    pub = h.node.create_publisher(PoseWithCovarianceStamped, "/initialpose", 10)
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = "map"
    msg.pose.pose.position.x, msg.pose.pose.position.y = 1.0, 2.0
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = math.sin(0.25), math.cos(0.25)
    assert h.spin_until(lambda: pub.get_subscription_count() > 0)
    pub.publish(msg)
    assert h.spin_until(lambda: h.pose() == pytest.approx((1.0, 2.0, 0.5), abs=1e-3))


def test_node_ignores_wrenches_in_other_frames(harness):
    h = harness
    end = time.monotonic() + 0.4
    while time.monotonic() < end:
        h.push([(20.0, 0.0)] * 4, frame="map")
        h.spin_until(lambda: False, timeout=0.05)
    assert h.pose()[:2] == pytest.approx(START, abs=1e-4) and h.sut.rejected > 0


@pytest.mark.parametrize("overrides, word", [
    ({}, "world"),
    ({"world": "/nonexistent/world.yaml"}, "world"),
    ({"rate": 0.0}, "rate"),
    ({"command_timeout": -1.0}, "command_timeout"),
    ({"range_min": 5.0, "range_max": 2.0}, "range_min"),
    ({"scan_angle_min": 1.0, "scan_angle_max": -1.0}, "scan_angle_max"),
    ({"scan_angle_min": -4.0, "scan_angle_max": 4.0}, "scan_angle_min"),
    ({"scan_count": 0}, "scan_count"),
    ({"height": 3.0, "wall_height": 1.0}, "wall_height"),
    ({"body_frame": "my body"}, "body_frame"),
    ({"timestep": "fast"}, "timestep"),
    ({"friction": True}, "friction"),
    ({"real_time_factor": math.nan}, "real_time_factor"),
])
def test_node_refuses_bad_parameters_with_a_reason(ros, world, overrides, word):
    values = {"world": world[0].path, **overrides} if overrides else {}  # {}: no world at all
    with pytest.raises(runtime.ParameterError, match=f"parameter[s]? {word}") as caught:
        MujocoNode(parameter_overrides=[P(k, value=v) for k, v in values.items()])
    assert "refused" in str(caught.value)


def test_node_publish_clock_stamps_with_the_physics_time_at_the_real_time_factor(ros, world):
    from rosgraph_msgs.msg import Clock

    h = Harness(MujocoNode(parameter_overrides=[P("world", value=world[0].path), P("rate", value=50.0),
                                                P("publish_clock", value=True),
                                                P("real_time_factor", value=2.0)]))
    clocks = []
    h.node.create_subscription(Clock, "/clock", clocks.append, 10)
    try:
        assert h.spin_until(lambda: clocks and h.odom)
        t0, w0 = h.sut.sim.time, time.monotonic()
        h.spin_until(lambda: False, timeout=1.0)
        rate = (h.sut.sim.time - t0) / (time.monotonic() - w0)
        assert 1.6 < rate < 2.2, rate
        stamp = h.odom[-1].header.stamp
        assert stamp.sec + stamp.nanosec * 1e-9 == pytest.approx(h.sut.sim.time, abs=0.2)
        # odometry stamped with a /clock time (that /clock may be delivered just after the odometry)
        assert h.spin_until(lambda: any(c.clock == stamp for c in clocks), timeout=2.0)
    finally:
        h.close()


def test_node_takes_integers_for_numbers(ros, world):
    """`-p rate:=20` gives an integer: taken as 20.0, as a user means it."""
    node = MujocoNode(parameter_overrides=[P("world", value=world[0].path), P("rate", value=20),
                                           P("range_max", value=5)])
    assert (node.rate, node.range_max) == (20.0, 5.0) and isinstance(node.rate, float)
    node.destroy_node()


def test_node_parameters_are_fixed_at_run_time(harness):
    result = harness.sut.set_parameters([P("rate", value=10.0)])[0]
    assert not result.successful and "rate" in result.reason


def _executable() -> list[str]:
    exe = ROOT / "install" / "piano_mujoco" / "lib" / "piano_mujoco" / "mujoco_node"
    return [str(exe)] if exe.is_file() else [sys.executable, "-m", "piano_mujoco.mujoco_node"]


def test_executable_runs_publishes_and_stops_on_sigint(ros, world):
    proc = subprocess.Popen([*_executable(), "--ros-args", "-p", f"world:={world[0].path}"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    node = Node(f"mujoco_listener_{random.randint(0, 10**9)}")
    got: list[Odometry] = []
    node.create_subscription(Odometry, "/piano/odom", got.append, 10)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        end = time.monotonic() + 20
        while not got and time.monotonic() < end and proc.poll() is None:
            executor.spin_once(timeout_sec=0.05)
        assert got, proc.stdout.read() if proc.poll() is not None else "no odometry"
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
        assert proc.returncode == 0, out
        assert "Traceback" not in out and "wall boxes" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        executor.remove_node(node)
        node.destroy_node()


def test_executable_refuses_a_bad_parameter_in_one_line():
    proc = subprocess.run([*_executable(), "--ros-args", "-p", "world:=open", "-p", "range_max:=-1.0"],
                          capture_output=True, text=True, timeout=60)
    out = (proc.stdout + proc.stderr).strip()
    assert proc.returncode == 2, out
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) == 1 and "parameter range_max" in lines[0] and "refused" in lines[0], out
