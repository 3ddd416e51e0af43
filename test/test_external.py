"""`piano run --external NODE` with stand-in drivers written here, not the project's nodes: they follow
docs/interfaces.md ("Driving a real robot") with plain rclpy and the piano_interfaces messages.

- SIM_DRIVER replaces the simulator: its own point-mass kinematics (the pushes' resultant moves the
  centre, no rotation), an empty 800 x 800 world whose walls are its only collision, sensors that
  see nothing; one copy of the world (N = 1).
- CORNER_DRIVER replaces corner1: a scripted pusher that answers every observation with the same
  Q-values in both states and bit 0.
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
    from piano_interfaces.msg import Command, Observation, Proposal
    STEP = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
    LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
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
            self.observation = self.create_publisher(Observation, "/piano/observation", STEP)
            self.create_subscription(Command, "/piano/command", self.on_command, STEP)
            self.create_service(Trigger, "/piano/start", self.on_start)
            self.k, self.episode, self.started, self.finished = -1, -1, False, False
            self.final = self.done = False
            self.commands = 0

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
            # Only the command answering the current observation, of its one copy; every observation is
            # answered, a final one too (its pushes are ignored).
            if not self.started or self.finished or ns_of(msg.header.stamp) != self.k * PERIOD \\
                    or list(msg.copy) != [0] or len(msg.push) != 4:
                return
            self.commands += 1
            if self.done:
                self.finished = True  # the command answering the done observation ends the run
                self.get_logger().info(f"run done: {self.k + 1} observations, {self.commands} commands")
                return
            if self.final:
                self.reset()  # the next episode's step 0
                return
            pushes = [int(a) for a in msg.push]
            dx = sum(math.cos(PUSH[a]) for a in pushes)
            dy = sum(math.sin(PUSH[a]) for a in pushes)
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

        def publish(self, collided, moved, reached, terminated, truncated):
            self.k += 1
            ns = self.k * PERIOD
            self.final = terminated or truncated
            self.done = self.final and self.episode == EPISODES + EVAL - 1
            c = Clock()  # every observation here; the contract needs only every clock_period
            set_ns(c.clock, ns)
            self.clock.publish(c)
            o = Observation()
            o.header.frame_id = "map"
            set_ns(o.header.stamp, ns)
            o.done = self.done
            o.copy = [0]  # N = 1: every per-copy array has one value (ranges: 20)
            o.episode, o.step = [self.episode], [self.t]
            o.x, o.y, o.theta = [self.x], [self.y], [0.0]
            o.collided, o.moved, o.reached = [int(collided)], [int(moved)], [int(reached)]
            o.terminated, o.truncated = [int(terminated)], [int(truncated)]
            o.learning = [int(self.episode < EPISODES)]
            o.path_length, o.collisions = [self.length], [self.collisions]
            o.range_max = 30.0
            o.ranges = [math.inf] * 20  # corner 0..3, ray 0..4: nothing within range_max
            self.observation.publish(o)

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
            self.proposal = self.create_publisher(Proposal, f"/piano/corner{CORNER}/proposal", STEP)
            self.create_subscription(Observation, "/piano/observation", self.on_observation, STEP)
            self.create_subscription(Command, "/piano/command", self.on_command, STEP)
            self.proposals = self.commands = 0

        def on_observation(self, msg):
            # Every observation is answered (a final one too), for every copy it holds, in its order.
            n = len(msg.copy)
            p = Proposal()
            p.header.stamp, p.header.frame_id = msg.header.stamp, f"piano/corner{CORNER}"
            p.corner = CORNER
            p.copy = msg.copy
            p.obstacle_near = [0] * n
            p.q_clear = [2.0] * (4 * n)  # pushes 0..3 when no peer senses an obstacle
            p.q_near = [2.0] * (4 * n)  # and when one does
            self.proposal.publish(p)
            self.proposals += 1

        def on_command(self, msg):
            self.commands += 1  # a learner would learn here: its push msg.push[4 c + CORNER], the bits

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
                     str(out), "--startup-timeout", "60", "--no-record")
    with open(err, "w") as err_file:
        run = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=err_file, text=True)
    driver_log = open(tmp_path / "driver.log", "w")
    drv = None
    try:
        _wait_for(lambda: "for the external" in err.read_text() or run.poll() is not None, 30,
                  "the bringup to wait for the external node")
        drv = subprocess.Popen([sys.executable, str(script), *driver_args], env=env, stdout=driver_log,
                               stderr=subprocess.STDOUT)
        stdout, _ = run.communicate(timeout=150)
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
    return out, text, (tmp_path / "driver.log").read_text()


@needs_graph
def test_external_simulator_with_its_own_kinematics(tmp_path):
    run_args = ["open", "--episodes", "3", "--eval-episodes", "1", "--max-steps", "150"]
    out, text, driver_log = _run_with_driver(tmp_path, "sim", SIM_DRIVER, ["3", "1", "150"], run_args)
    assert "waiting up to 60 s for the external piano_sim" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 3 and summary["eval_episodes"] == 1 and summary["external"] == "piano_sim"
    assert summary["total_steps"] > 0
    # Every observation was answered by one command, the done observation's too (it ended the driver's run).
    observations = summary["total_steps"] + 4
    assert f"run done: {observations} observations, {observations} commands" in driver_log
    logs = sorted(p.stem for p in (out / "logs").iterdir())
    assert "piano_sim" not in logs and "intermediate_agent" in logs


@needs_graph
def test_external_corner_scripted_pusher(tmp_path):
    out, _, _ = _run_with_driver(tmp_path, "corner1", CORNER_DRIVER, ["1"],
                                 ["open", "--episodes", "3", "--eval-episodes", "1", "--max-steps", "150"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 3 and summary["external"] == "corner1"
    from piano_training.tables import load_tables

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


# ---------------------------------------------------------------------------------------
# Joining a run from outside: the waiting line says where, params.yaml has the external node's section


def _plan(tmp_path: Path):
    from piano_bringup.cli import build_parser, run_config
    from piano_bringup.graph_plan import plan_graph
    from piano_sim.world import load

    config = run_config(build_parser().parse_args(["train", "open", "--episodes", "3", "--max-steps", "150"]))
    return plan_graph(load("open"), config, tmp_path)


@pytest.mark.parametrize("env, words", [
    ({}, "SUBNET (ROS_AUTOMATIC_DISCOVERY_RANGE not set)"),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}, "LOCALHOST"),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_STATIC_PEERS": "10.0.0.2"},
     "SUBNET, static peers 10.0.0.2"),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF", "ROS_STATIC_PEERS": "10.0.0.2"}, "OFF"),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_LOCALHOST_ONLY": "1"},
     "LOCALHOST (ROS_LOCALHOST_ONLY=1)"),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "lan"},
     "LOCALHOST (ROS_AUTOMATIC_DISCOVERY_RANGE='lan' is not a range)"),
])
def test_discovery_range_follows_rcl(env, words):
    from piano_bringup.launcher import discovery_range

    assert discovery_range(env) == words


def test_waiting_lines_name_domain_range_and_the_exact_join_command(tmp_path):
    from piano_bringup.launcher import external_waiting_lines

    sim = _plan(tmp_path).nodes[0]
    env = {"ROS_DOMAIN_ID": "57", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
           "FASTRTPS_DEFAULT_PROFILES_FILE": "/opt/profile dir/fastdds.xml", "HOME": "/home/x"}
    params = tmp_path / "run" / "params.yaml"
    waiting, join = external_waiting_lines(sim, params, env, 60.0)
    assert waiting == (f"waiting up to 60 s for the external piano_sim in ROS_DOMAIN_ID 57, discovery range "
                       f"LOCALHOST; its parameters are in {params}")
    assert join == ("join with: ROS_DOMAIN_ID=57 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST "
                    "FASTRTPS_DEFAULT_PROFILES_FILE='/opt/profile dir/fastdds.xml' "
                    f"ros2 run piano_sim sim_node --ros-args -r __node:=piano_sim --params-file {params}")
    waiting, _ = external_waiting_lines(sim, params, {}, 5.0)
    assert "in ROS_DOMAIN_ID 0, discovery range SUBNET" in waiting  # ROS 2's defaults


def test_external_nodes_run_real_executables(tmp_path):
    """The join command's package and executable are each package's console script, installed."""
    import re

    from piano_bringup import launcher

    root = Path(__file__).resolve().parents[1]
    for spec in _plan(tmp_path).nodes:
        setup = (root / "src" / spec.package / "setup.py").read_text()
        assert re.search(rf"'{spec.executable} = {spec.package}\.\w+:main'", setup), spec
        assert launcher.executable_path(spec.package, spec.executable).is_file()


def test_params_file_has_the_external_nodes_section(tmp_path):
    from dataclasses import replace

    import yaml

    from piano_bringup.launcher import Launcher

    plan = _plan(tmp_path)
    corner1 = next(spec for spec in plan.nodes if spec.name.endswith("1"))
    # the other nodes: stand-ins that exit at once (their sections are written all the same)
    others = [replace(spec, command=[sys.executable, "-c", "pass"])
              for spec in plan.nodes if spec is not corner1]
    with Launcher(others, tmp_path / "run", common={"clock_period": 0.1}, external=[corner1]) as launch:
        assert sorted(launch.pids) == sorted(spec.name for spec in others)  # the external one is not started
    doc = yaml.safe_load((tmp_path / "run" / "params.yaml").read_text())
    assert doc["/**"] == {"ros__parameters": {"clock_period": 0.1}}
    assert doc[f"/{corner1.name}"]["ros__parameters"] == corner1.parameters
    assert corner1.parameters["corner"] == 1 and corner1.parameters["use_sim_time"] is True
    assert list(doc) == ["/**", *(f"/{s.name}" for s in plan.nodes if s is not corner1), f"/{corner1.name}"]


@needs_graph
@pytest.mark.parametrize("composed", [False, True], ids=["graph", "composed"])
def test_the_printed_command_joins_the_run(tmp_path, composed):
    """ROS_DOMAIN_ID and the discovery range unset, as a new user has them: the bringup picks its domain;
    the project's own simulator, started with nothing but the printed line (in a shell that has neither
    variable), joins, takes its parameters from params.yaml, and the run completes."""
    import os
    import re
    import time

    from piano_bringup import launcher

    env = {k: v for k, v in os.environ.items()
           if k not in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOCALHOST_ONLY")}
    out, err = tmp_path / "run", tmp_path / "stderr.txt"
    command = _piano("run", "open", "--episodes", "2", "--eval-episodes", "1", "--max-steps", "100",
                     "--external", "sim", "--no-progress", "--no-pictures", "--no-record", "-o", str(out),
                     "--startup-timeout", "60", *(["--composed"] if composed else []))
    with open(err, "w") as err_file:
        run = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=err_file, text=True)
    joined = None
    try:
        line = _wait_for(lambda: re.search(r"join with: (.*)", err.read_text()) or run.poll() is not None, 30,
                         "the join line")
        assert run.poll() is None, err.read_text()
        text = err.read_text()
        assert re.search(r"for the external piano_sim in ROS_DOMAIN_ID \d+, discovery range LOCALHOST; "
                         rf"its parameters are in {re.escape(str(out / 'params.yaml'))}", text), text
        join = line.group(1)
        assert " ros2 run piano_sim sim_node --ros-args -r __node:=piano_sim --params-file " in join
        # without a `ros2` command here, a shell function stands in for it, as `ros2 run` finds the executable
        prefix = launcher.executable_path("piano_sim", "sim_node").parents[2]
        script = f'ros2() {{ shift; p=$1; e=$2; shift 2; exec "{prefix}/lib/$p/$e" "$@"; }}\n{join}\n'
        (tmp_path / "join.sh").write_text(script)
        time.sleep(0.5)
        with open(tmp_path / "joined.log", "w") as log:
            joined = subprocess.Popen(["bash", str(tmp_path / "join.sh")], env=env, stdout=log,
                                      stderr=subprocess.STDOUT)
        run.communicate(timeout=150)
    finally:
        if run.poll() is None:
            run.kill()
        if joined is not None:
            joined.terminate()
            try:
                joined.wait(timeout=10)
            except subprocess.TimeoutExpired:
                joined.kill()
    assert run.returncode == 0, err.read_text()[-3000:] + (tmp_path / "joined.log").read_text()[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 2 and summary["eval_episodes"] == 1 and summary["external"] == "piano_sim"
