"""`piano run --external NODE` with stand-in drivers written here, not the project's nodes: they follow
docs/interfaces.md ("Driving a real robot") with plain rclpy messages.

- SIM_DRIVER replaces the simulator: its own point-mass kinematics (the pushes' resultant moves the
  centre, no rotation), an empty 800 x 800 world whose walls are its only collision, scans that
  see nothing.
- CORNER_DRIVER replaces corner1: a scripted pusher that always proposes the same Q-values and
  publishes bit 0.
Each run completes. Needs `. scripts/setup.sh`.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from test_bringup import _graph_env, _piano, _wait_for, needs_graph

COMMON = textwrap.dedent("""\
    import math, sys
    import rclpy, rclpy.executors
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy, HistoryPolicy
    from sensor_msgs.msg import JointState, LaserScan
    STEP = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
    LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    FIELDS = ["episode", "step", "x", "y", "theta", "collided", "moved", "reached", "terminated",
              "truncated", "learning", "done", "path_length", "collisions"]
    def ns_of(stamp):
        return stamp.sec * 1_000_000_000 + stamp.nanosec
    def set_ns(stamp, ns):
        stamp.sec, stamp.nanosec = divmod(ns, 1_000_000_000)
    def spin(node):
        try:
            while rclpy.ok():
                rclpy.spin_once(node, timeout_sec=0.1)
        except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
            pass
""")

SIM_DRIVER = COMMON + textwrap.dedent("""\
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import OccupancyGrid
    from rosgraph_msgs.msg import Clock
    from std_srvs.srv import Trigger
    EPISODES, EVAL, MAX_STEPS = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    PERIOD = 10_000_000  # 0.01 s
    PUSH = (math.pi / 4, 3 * math.pi / 4, -3 * math.pi / 4, -math.pi / 4)
    START, GOAL, HALF = (400.0, 400.0), (520.0, 520.0), 40.0

    class PointMassSim(Node):
        def __init__(self):
            super().__init__("robot_driver")
            m = OccupancyGrid()
            m.header.frame_id = "map"
            m.info.resolution, m.info.width, m.info.height = 10.0, 80, 80
            m.info.origin.orientation.w = 1.0
            m.data = [0] * (80 * 80)
            self.create_publisher(OccupancyGrid, "/piano/map", LATCHED).publish(m)
            self.clock = self.create_publisher(Clock, "/clock", STEP)
            self.scans = [self.create_publisher(LaserScan, f"/piano/corner{i}/scan", STEP) for i in range(4)]
            self.pose = self.create_publisher(PoseStamped, "/piano/pose", STEP)
            self.step_pub = self.create_publisher(JointState, "/piano/step", STEP)
            self.create_subscription(JointState, "/piano/command", self.on_command, STEP)
            self.create_service(Trigger, "/piano/start", self.on_start)
            self.k, self.episode, self.started, self.awaiting = -1, -1, False, False

        def on_start(self, request, response):
            response.success = not self.started
            response.message = "started" if not self.started else "already started"
            if not self.started:
                self.started = True
                self.reset()
            return response

        def reset(self):
            self.episode += 1
            self.x, self.y, self.t, self.length, self.collisions = *START, 0, 0.0, 0
            self.publish(False, False, False, False, False)

        def on_command(self, msg):
            if not self.awaiting or ns_of(msg.header.stamp) != self.k * PERIOD:
                return
            actions = [int(a) for a in msg.position]
            dx = sum(math.cos(PUSH[a]) for a in actions)
            dy = sum(math.sin(PUSH[a]) for a in actions)
            nx, ny = self.x + dx, self.y + dy
            collided = not (25.0 <= nx <= 775.0 and 25.0 <= ny <= 775.0)
            moved = not collided and (abs(dx) + abs(dy)) > 1e-9
            if moved:
                self.length += math.hypot(dx, dy)
                self.x, self.y = nx, ny
            self.collisions += collided
            self.t += 1
            reached = abs(self.x - GOAL[0]) <= HALF and abs(self.y - GOAL[1]) <= HALF
            self.publish(collided, moved, reached, reached, self.t >= MAX_STEPS and not reached)
            if (reached or self.t >= MAX_STEPS) and self.episode < EPISODES + EVAL - 1:
                self.reset()

        def publish(self, collided, moved, reached, terminated, truncated):
            self.k += 1
            ns = self.k * PERIOD
            final = terminated or truncated
            done = final and self.episode == EPISODES + EVAL - 1
            self.awaiting = not final
            c = Clock()
            set_ns(c.clock, ns)
            self.clock.publish(c)
            for i in range(4):
                s = LaserScan()
                s.header.frame_id = f"piano/corner{i}"
                set_ns(s.header.stamp, ns)
                s.angle_min, s.angle_max, s.angle_increment = -math.pi / 2, math.pi / 2, math.pi / 4
                s.range_min, s.range_max = 0.0, 30.0
                s.ranges = [math.inf] * 5
                self.scans[i].publish(s)
            p = PoseStamped()
            p.header.frame_id = "map"
            set_ns(p.header.stamp, ns)
            p.pose.position.x, p.pose.position.y, p.pose.orientation.w = self.x, self.y, 1.0
            self.pose.publish(p)
            r = JointState()
            r.header.frame_id = "map"
            set_ns(r.header.stamp, ns)
            r.name = FIELDS
            r.position = [float(v) for v in (self.episode, self.t, self.x, self.y, 0.0, collided, moved,
                                             reached, terminated, truncated, self.episode < EPISODES, done,
                                             self.length, self.collisions)]
            self.step_pub.publish(r)

    rclpy.init()
    spin(PointMassSim())
""")

CORNER_DRIVER = COMMON + textwrap.dedent("""\
    from rclpy.parameter import Parameter
    CORNER = int(sys.argv[1])

    class ScriptedPusher(Node):
        def __init__(self):
            # use_sim_time: like every node but the simulator, it follows /clock (docs/interfaces.md)
            super().__init__("pusher_driver", parameter_overrides=[Parameter("use_sim_time", value=True)])
            self.bit = self.create_publisher(JointState, f"/piano/corner{CORNER}/bit", STEP)
            self.proposal = self.create_publisher(JointState, f"/piano/corner{CORNER}/proposal", STEP)
            self.create_subscription(LaserScan, f"/piano/corner{CORNER}/scan", self.on_scan, STEP)
            for j in range(4):
                if j != CORNER:
                    self.create_subscription(JointState, f"/piano/corner{j}/bit", lambda m: None, STEP)
            self.create_subscription(JointState, "/piano/step", self.on_step, STEP)
            self.create_subscription(JointState, "/piano/command", lambda m: None, STEP)
            self.proposals = 0

        def on_scan(self, msg):
            b = JointState()
            b.header.stamp, b.header.frame_id = msg.header.stamp, f"piano/corner{CORNER}"
            b.name, b.position = ["obstacle_near"], [0.0]
            self.bit.publish(b)

        def on_step(self, msg):
            values = dict(zip(msg.name, msg.position))
            if values["terminated"] or values["truncated"] or values["done"]:
                return
            p = JointState()
            p.header.stamp, p.header.frame_id = msg.header.stamp, f"piano/corner{CORNER}"
            p.name, p.position = ["push_0", "push_1", "push_2", "push_3"], [2.0, 2.0, 2.0, 2.0]
            self.proposal.publish(p)
            self.proposals += 1

    rclpy.init()
    spin(ScriptedPusher())
""")


def _run_with_driver(tmp_path: Path, external: str, driver: str, driver_args: list[str], run_args: list[str]):
    script = tmp_path / "driver.py"
    script.write_text(driver)
    env = _graph_env()
    out = tmp_path / "run"
    err = tmp_path / "stderr.txt"

    command = _piano("run", *run_args, "--external", external, "--no-progress", "--no-pictures", "-o",
                     str(out), "--startup-timeout", "40", "--no-record")
    with open(err, "w") as err_file:
        run = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=err_file, text=True)
    driver_log = open(tmp_path / "driver.log", "w")
    drv = None
    try:
        _wait_for(lambda: "for the external" in err.read_text() or run.poll() is not None, 30,
                  "the bringup to wait for the external node")
        drv = subprocess.Popen([sys.executable, str(script), *driver_args], env=env, stdout=driver_log,
                               stderr=subprocess.STDOUT)
        stdout, _ = run.communicate(timeout=80)
    finally:
        if run.poll() is None:
            run.kill()
        if drv is not None:
            drv.terminate()
            try:
                drv.wait(timeout=5)
            except subprocess.TimeoutExpired:
                drv.kill()
        driver_log.close()
    text = err.read_text()
    assert run.returncode == 0, text[-3000:] + (tmp_path / "driver.log").read_text()[-2000:]
    return out, text


@needs_graph
def test_external_simulator_with_its_own_kinematics(tmp_path):
    out, text = _run_with_driver(tmp_path, "sim", SIM_DRIVER, ["3", "1", "150"],
                                 ["open", "--episodes", "3", "--eval-episodes", "1", "--max-steps", "150"])
    assert "waiting up to 40 s for the external piano_sim" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 3 and summary["eval_episodes"] == 1 and summary["external"] == "piano_sim"
    assert summary["total_steps"] > 0
    logs = sorted(p.stem for p in (out / "logs").iterdir())
    assert "piano_sim" not in logs and "intermediate_agent" in logs


@needs_graph
def test_external_corner_scripted_pusher(tmp_path):
    out, text = _run_with_driver(tmp_path, "corner1", CORNER_DRIVER, ["1"],
                                 ["open", "--episodes", "3", "--eval-episodes", "1", "--max-steps", "150"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 3 and summary["external"] == "corner1"
    from piano_bringup.tables import load_tables

    q_tables, _, _ = load_tables(out / "tables.npz")
    assert (q_tables[1] == 2.0).all()  # the external corner's table: its initial values
    assert any((q != 2.0).any() for q in q_tables[::2])  # the project's corners learned
    log = (out / "logs" / "intermediate_agent.log").read_text()
    assert "no proposal from" not in log  # the pusher kept up: nobody was declared silent


@pytest.mark.parametrize("value", ["corner4", "recorder", "Sim"])
def test_external_unknown_node_is_a_user_error(value, capsys):
    from piano_bringup.cli import main

    assert main(["run", "open", "--external", value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--external: unknown node {value!r}" in err[0]
