"""The nodes of docs/interfaces.md, each alone with a test node playing the rest of the graph, and all
of them composed on one executor against `piano train`'s InProcessRun (same poses, same actions)."""

import math
import os
import random
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ["ROS_DOMAIN_ID"] = str(random.randint(100, 200))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

rclpy = pytest.importorskip("rclpy")
from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import OccupancyGrid  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState, LaserScan  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from piano_contract import codec, names  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PERIOD = codec.period_ns(0.1)


@pytest.fixture(scope="module", autouse=True)
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


class Harness:
    """A test node and an executor; the node(s) under test are added to the same executor."""

    def __init__(self, *nodes):
        self.node = Node(f"test_harness_{random.randint(0, 10**9)}")
        self.executor = SingleThreadedExecutor()
        self.nodes = list(nodes)
        for n in (self.node, *nodes):
            self.executor.add_node(n)
        self.got: dict[str, list] = {}

    def listen(self, msg_type, topic, qos=codec.STEP_QOS):
        box = self.got.setdefault(topic, [])
        self.node.create_subscription(msg_type, topic, box.append, qos)
        return box

    def publisher(self, msg_type, topic, qos=codec.STEP_QOS):
        return self.node.create_publisher(msg_type, topic, qos)

    def spin_until(self, predicate, timeout=10.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return predicate()

    def wait_matched(self, pubs, subs_count=1):
        assert self.spin_until(lambda: all(p.get_subscription_count() >= subs_count for p in pubs)), \
            "subscriptions never matched"

    def close(self):
        for n in (*self.nodes, self.node):
            self.executor.remove_node(n)
            n.destroy_node()


def start(h: Harness):
    client = h.node.create_client(Trigger, names.START_SERVICE)
    assert client.wait_for_service(timeout_sec=10.0)
    future = client.call_async(Trigger.Request())
    assert h.spin_until(future.done)
    return future.result()


def command(ns, actions):
    return codec.CommandWriter().fill(ns, actions)


# -- the simulator --------------------------------------------------------------------------------
def test_sim_node_lockstep_episodes_and_done():
    from piano_sim.sim_node import SimNode

    sim = SimNode(parameter_overrides=[Parameter("scenario", value="open"), Parameter("episodes", value=1),
                                       Parameter("eval_episodes", value=1), Parameter("max_steps", value=3)])
    h = Harness(sim)
    steps = h.listen(JointState, names.STEP_TOPIC)
    clocks = h.listen(Clock, names.CLOCK_TOPIC)
    scans = [h.listen(LaserScan, names.scan_topic(i)) for i in range(4)]
    poses = h.listen(PoseStamped, names.POSE_TOPIC)
    cmd = h.publisher(JointState, names.COMMAND_TOPIC)
    h.wait_matched([cmd])
    assert h.spin_until(lambda: sim.step_pub.get_subscription_count() >= 1)
    # nothing before /piano/start
    h.spin_until(lambda: False, timeout=0.3)
    assert steps == []
    assert start(h).success
    assert h.spin_until(lambda: len(steps) == 1 and all(scans) and poses and clocks)
    r0 = codec.decode_step(steps[0])
    assert (r0.episode, r0.step, r0.stamp, r0.learning, r0.done, r0.final) == (0, 0, 0, True, False, False)
    start_pose = sim.scenario.start
    assert (r0.x, r0.y, r0.theta) == (start_pose.x, start_pose.y, start_pose.theta)
    assert list(steps[0].name) == list(names.STEP_FIELDS)
    scan = scans[2][0]
    assert scan.header.frame_id == "piano/corner2" and len(scan.ranges) == 5 and scan.range_max == 30.0
    assert scan.angle_min == pytest.approx(-math.pi / 2)
    assert scan.angle_increment == pytest.approx(math.pi / 4)
    assert codec.stamp_ns(clocks[0].clock) == 0 and poses[0].header.frame_id == "map"
    # the map: transient local, a late subscriber still gets it
    maps = h.listen(OccupancyGrid, names.MAP_TOPIC, codec.MAP_QOS)
    assert h.spin_until(lambda: maps)
    assert maps[0].info.width == sim.scenario.map.cols
    # no step without a command; a wrong stamp is dropped
    cmd.publish(command(PERIOD * 5, (0, 0, 3, 3)))
    h.spin_until(lambda: False, timeout=0.3)
    assert len(steps) == 1 and sim.rejects.total == 1
    # three commands: episode 0 truncates at max_steps, episode 1 (evaluation) starts at once
    for k in range(3):
        cmd.publish(command(PERIOD * k, (0, 0, 3, 3)))
        assert h.spin_until(lambda k=k: len(steps) >= k + 2)
    assert h.spin_until(lambda: len(steps) == 5)
    records = [codec.decode_step(m) for m in steps]
    assert [r.stamp for r in records] == [PERIOD * k for k in range(5)]
    assert [(r.episode, r.step) for r in records] == [(0, 0), (0, 1), (0, 2), (0, 3), (1, 0)]
    assert records[1].moved and records[1].x > r0.x
    assert records[1].path_length == pytest.approx(2 * math.sqrt(2))
    assert records[3].truncated and not records[3].done and records[3].learning
    assert not records[4].learning
    for k in range(3):
        cmd.publish(command(PERIOD * (4 + k), (0, 0, 3, 3)))
        assert h.spin_until(lambda k=k: len(steps) >= 6 + k)
    last = codec.decode_step(steps[-1])
    assert last.done and last.truncated and last.episode == 1 and last.step == 3
    cmd.publish(command(PERIOD * 7, (0, 0, 3, 3)))  # after done: dropped
    h.spin_until(lambda: False, timeout=0.2)
    assert len(steps) == 8 and sim.rejects.total == 2
    h.close()


# -- a corner ---------------------------------------------------------------------------------------
def record(k, episode=0, step=0, x=100.0, y=100.0, theta=0.0, collided=0, moved=0, learning=1, final=0):
    return codec.StepRecordWriter().fill(PERIOD * k, episode, step, x, y, theta, collided, moved, 0, final, 0,
                                         learning, 0, 0.0, 0)


def test_corner_node_bit_proposal_and_q_update():
    from learning_agents.corner_node import CornerNode
    from learning_agents.params import LearnerParams
    from learning_agents.qlearning import CornerLearner

    node = CornerNode(parameter_overrides=[Parameter("corner", value=1), Parameter("max_steps", value=100)])
    h = Harness(node)
    bits = h.listen(JointState, names.bit_topic(1))
    proposals = h.listen(JointState, names.proposal_topic(1))
    scan_pub = h.publisher(LaserScan, names.scan_topic(1))
    peer_pubs = {j: h.publisher(JointState, names.bit_topic(j)) for j in (0, 2, 3)}
    step_pub = h.publisher(JointState, names.STEP_TOPIC)
    cmd_pub = h.publisher(JointState, names.COMMAND_TOPIC)
    h.wait_matched([scan_pub, step_pub, cmd_pub, *peer_pubs.values()])
    ref = CornerLearner(1, LearnerParams(penalty=-1.0 / 100))
    scans = [np.array([3.0, np.inf, 29.0, 7.5, np.inf], np.float32), np.full(5, np.inf, np.float32)]
    node.learner.q[:] = np.random.default_rng(0).random(node.learner.q.shape)
    ref.q[:] = node.learner.q
    states = []
    for k, ranges in enumerate(scans):
        scan_pub.publish(codec.ScanWriter(1).fill(PERIOD * k, ranges))
        assert h.spin_until(lambda k=k: len(bits) == k + 1)
        levels = ref.levels(ranges)
        assert codec.decode_bit(bits[k]) == (PERIOD * k, ref.own_bit(levels))
        for j, pub in peer_pubs.items():
            pub.publish(codec.bit_writer(j).fill(PERIOD * k, (1.0 if j == 3 and k == 0 else 0.0,)))
        step_pub.publish(record(k, step=k, moved=k > 0, x=100.0 + k))
        if k == 1:  # the update of step 0 waits for the command of t_0
            h.spin_until(lambda: False, timeout=0.2)
            assert len(proposals) == 1
            cmd_pub.publish(command(0, (0, 2, 1, 1)))
        assert h.spin_until(lambda k=k: len(proposals) == k + 1)
        states.append(ref.state(levels, 1 if k == 0 else 0))
        if k == 1:
            ref.update(states[0], 2, states[1], collided=False, moved=True)
        ns, values = codec.decode_proposal(proposals[k])
        assert ns == PERIOD * k
        np.testing.assert_array_equal(values, ref.action_values(states[k]))
    np.testing.assert_array_equal(node.learner.q, ref.q)
    assert node.learner.q[states[0], 2] != node.learner.q[states[0], 0]
    h.close()


def _feed_corner(node, k, step, done=0):
    """Observation k straight into the corner's callbacks: its scan, the peers' bits, its record."""
    node._on_scan(codec.ScanWriter(node.corner).fill(PERIOD * k, np.full(5, np.inf, np.float32)))
    for j in node.peers:
        node._bit_callback(j)(codec.bit_writer(j).fill(PERIOD * k, (0.0,)))
    node._on_step(codec.StepRecordWriter().fill(PERIOD * k, 0, step, 100.0 + k, 100.0, 0.0, 0, 1, 0, 0, 0,
                                                1, done, 0.0, 0))


def test_corner_that_missed_a_command_goes_on_without_learning_that_step(tmp_path):
    """A corner that joined late (its /piano/command subscription matched after the others) does not
    wait for the lost command: a later command proves it lost, and on the run's last record, where
    none follows, it gives up after bit_timeout and still saves its table."""
    from learning_agents.corner_node import CornerNode

    tables_out = tmp_path / "corner1_q.npy"
    node = CornerNode(parameter_overrides=[Parameter("corner", value=1), Parameter("max_steps", value=100),
                                           Parameter("bit_timeout", value=0.2),
                                           Parameter("tables_out", value=str(tables_out))])
    h = Harness(node)
    node.learner.q[:] = np.random.default_rng(0).random(node.learner.q.shape)
    start = node.learner.q.copy()
    _feed_corner(node, 0, 0)
    _feed_corner(node, 1, 1)  # the command of observation 0 was lost
    assert len(node.records) == 1  # waits for it: it may only be late
    node._on_command(command(PERIOD * 1, (0, 3, 0, 0)))
    assert node.records == [] and node.prev.stamp == PERIOD * 1
    np.testing.assert_array_equal(node.learner.q, start)  # nothing learned from step 0
    state_1 = node.prev_state
    _feed_corner(node, 2, 2)  # learns from step 1 with its command's action 3
    changed = np.argwhere(node.learner.q != start)
    assert changed.tolist() == [[state_1, 3]]
    _feed_corner(node, 3, 3, done=1)  # the done record; the command of observation 2 never comes
    assert len(node.records) == 1 and not tables_out.exists()
    assert h.spin_until(tables_out.exists, timeout=5.0)
    assert node.records == []
    np.testing.assert_array_equal(np.load(tables_out), node.learner.q)
    np.testing.assert_array_equal(np.argwhere(node.learner.q != start), changed)  # step 2 not learned
    h.close()


# -- the training agent and the intermediate agent --------------------------------------------------
def test_training_node_direction_equals_the_agent():
    from piano_sim.world import load
    from training_agent.params import TrainingParams
    from training_agent.registry import make_training_agent
    from training_agent.td import Grid
    from training_agent.training_node import TrainingNode

    scenario = load("open")
    node = TrainingNode(parameter_overrides=[Parameter("seed", value=3)])
    h = Harness(node)
    directions = h.listen(PoseStamped, names.DIRECTION_TOPIC)
    map_pub = h.publisher(OccupancyGrid, names.MAP_TOPIC, codec.MAP_QOS)
    step_pub = h.publisher(JointState, names.STEP_TOPIC)
    h.wait_matched([map_pub, step_pub])
    step_pub.publish(record(0, x=105.0, y=205.0))  # before the map: kept until the grid is known
    h.spin_until(lambda: False, timeout=0.2)
    map_pub.publish(codec.map_message(scenario.map))
    world = scenario.map
    ref = make_training_agent("paper", Grid(world.origin_x, world.origin_y, world.width, world.height, 10.0),
                              TrainingParams(), 3)
    ref.begin_episode()
    poses = [(105.0, 205.0), (115.0, 205.0), (115.0, 205.0)]
    for k, (x, y) in enumerate(poses):
        if k:
            step_pub.publish(record(k, step=k, x=x, y=y, moved=int(k == 1), collided=int(k == 2)))
            px, py = poses[k - 1]
            ref.update(px, py, x, y, reached=False, collided=k == 2, moved=k == 1)
        assert h.spin_until(lambda k=k: len(directions) == k + 1)
        ns, dx, dy, yaw = codec.decode_pose(directions[k])
        assert (ns, dx, dy) == (PERIOD * k, x, y)
        assert yaw == ref.direction(x, y)
    np.testing.assert_array_equal(node.agent.v, ref.v)
    h.close()


def test_intermediate_node_command_equals_the_agent():
    from intermediate_agent.intermediate_node import IntermediateNode
    from intermediate_agent.params import IntermediateParams
    from intermediate_agent.selector import IntermediateAgent
    from piano_sim.physics import PUSH_ANGLES, joint_action_table

    node = IntermediateNode(parameter_overrides=[Parameter("seed", value=5), Parameter("force", value=2.5)])
    h = Harness(node)
    commands = h.listen(JointState, names.COMMAND_TOPIC)
    prop_pubs = [h.publisher(JointState, names.proposal_topic(i)) for i in range(4)]
    dir_pub = h.publisher(PoseStamped, names.DIRECTION_TOPIC)
    step_pub = h.publisher(JointState, names.STEP_TOPIC)
    h.wait_matched([*prop_pubs, dir_pub, step_pub])
    table = joint_action_table()
    ref = IntermediateAgent.for_table(table, IntermediateParams(), 5)
    ref.begin_episode()
    rng = np.random.default_rng(1)
    joint = None
    for k in range(3):
        proposals = np.round(rng.random((4, 4)), 1)
        theta, direction = 0.3 * k, (k * math.pi / 4)
        step_pub.publish(record(k, step=k, theta=theta, moved=0))
        dir_pub.publish(codec.PoseWriter().fill(PERIOD * k, 1.0, 2.0, direction))
        for i in range(4):
            prop_pubs[i].publish(codec.proposal_writer(i).fill(PERIOD * k, proposals[i]))
        if k:
            ref.observe(joint, False)
        joint = ref.choose(proposals, direction, theta)
        assert h.spin_until(lambda k=k: len(commands) == k + 1)
        ns, actions = codec.decode_command(commands[k])
        assert ns == PERIOD * k and actions == tuple(table.corner_actions[joint])
        assert list(commands[k].velocity) == [PUSH_ANGLES[a] for a in actions]
        assert list(commands[k].effort) == [2.5] * 4
    h.close()


# -- all of them composed, against piano train ------------------------------------------------------
def run_graph(scenario, episodes, eval_episodes, max_steps, seed, training_mode="paper",
              intermediate_mode="paper"):
    from intermediate_agent.intermediate_node import IntermediateNode
    from learning_agents.corner_node import CornerNode
    from piano_sim.sim_node import SimNode
    from training_agent.training_node import TrainingNode

    p = Parameter
    run = [p("seed", value=seed), p("max_steps", value=max_steps)]
    nodes = [SimNode(parameter_overrides=[p("scenario", value=scenario), p("episodes", value=episodes),
                                          p("eval_episodes", value=eval_episodes), *run]),
             *[CornerNode(parameter_overrides=[p("corner", value=i), p("max_steps", value=max_steps)])
               for i in range(4)],
             TrainingNode(parameter_overrides=[*run, p("mode", value=training_mode)]),
             IntermediateNode(parameter_overrides=[p("seed", value=seed),
                                                   p("mode", value=intermediate_mode)])]
    h = Harness(*nodes)
    steps = h.listen(JointState, names.STEP_TOPIC)
    commands = h.listen(JointState, names.COMMAND_TOPIC)
    sim = nodes[0]
    pubs = [sim.step_pub, *sim.scan_pubs, nodes[1].bit_pub, nodes[1].proposal_pub, nodes[5].direction_pub,
            nodes[6].command_pub]
    assert h.spin_until(lambda: all(pub.get_subscription_count() >= 1 for pub in pubs)
                        and nodes[5].agent is not None)
    started = time.perf_counter()
    assert start(h).success
    assert h.spin_until(lambda: steps and codec.decode_step(steps[-1]).done, timeout=120)
    wall = time.perf_counter() - started
    records = [codec.decode_step(m) for m in steps]
    joints = [codec.decode_command(m)[1] for m in commands]
    q = [n.learner.q.copy() for n in nodes[1:5]]
    v = {k: t.copy() for k, t in nodes[5].agent.tables().items()}
    v.update({f"intermediate_{k}": t.copy() for k, t in nodes[6].agent.tables().items()})
    h.close()
    return records, joints, q, v, wall


@pytest.mark.parametrize("training_mode, intermediate_mode",
                         [("paper", "paper"), ("planner", "tabu"), ("planner", "heading")])
def test_composed_graph_equals_piano_train(training_mode, intermediate_mode):
    from learning_agents.params import LearnerParams
    from piano_bringup.trainer import InProcessRun, RunConfig
    from piano_sim.physics import decode_joint_action
    from piano_sim.world import load
    from training_agent.params import TrainingParams

    episodes, evals, max_steps, seed = 3, 1, 150, 1
    records, joints, q, v, wall = run_graph("open", episodes, evals, max_steps, seed, training_mode,
                                            intermediate_mode)
    penalty = -1.0 / max_steps
    config = RunConfig(episodes=episodes, eval_episodes=evals, max_steps=max_steps, seed=seed,
                       training_agent=training_mode, intermediate_agent=intermediate_mode,
                       learner=LearnerParams(penalty=penalty),
                       training=TrainingParams(blocked_penalty=penalty))
    run = InProcessRun(load("open"), config)
    trace = []
    on_step = lambda e, k, pose, joint: trace.append((e, k, *pose, joint))  # noqa: E731
    for e in range(episodes + evals):
        run.run_episode(e, learning=e < episodes, on_step=on_step)
    graph = [(r.episode, r.step, r.x, r.y, r.theta) for r in records if r.step > 0]
    assert graph == [t[:5] for t in trace]
    assert [decode_joint_action(t[5]) for t in trace] == joints
    for mine, theirs in zip(q, run.agents.q_tables(), strict=True):
        np.testing.assert_array_equal(mine, theirs)
    theirs = run.agents.training.tables()
    theirs.update({f"intermediate_{k}": t for k, t in run.agents.intermediate.tables().items()})
    assert set(v) == set(theirs)
    for name, table in v.items():
        np.testing.assert_array_equal(table, theirs[name])
    print(f"composed graph: {len(trace)} steps in {wall:.2f} s = {len(trace) / wall:.0f} steps/s")


# -- bad parameters ----------------------------------------------------------------------------------
@pytest.mark.parametrize("module, args, word", [
    ("learning_agents.corner_node", ["-p", "corner:=7"], "corner"),
    ("piano_sim.sim_node", ["-p", "scenario:=open", "-p", "episodes:=-1"], "episodes"),
    ("piano_sim.sim_node", ["-p", "scenario:=/nonexistent/world.yaml"], "scenario"),
    ("training_agent.training_node", ["-p", "mode:=nope"], "mode"),
    ("intermediate_agent.intermediate_node", ["-p", "force:=-1.0"], "force"),
    ("learning_agents.corner_node", ["-p", "tables_in:=/nonexistent.npy"], "tables_in"),
    ("intermediate_agent.intermediate_node", ["-p", "mode:=heading", "-p", "tables_in:=/nonexistent.npz"],
     "tables_in"),
])
def test_bad_parameter_is_refused_in_one_line(module, args, word):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([*sys.path]))
    proc = subprocess.run([sys.executable, "-m", module, "--ros-args", *args], capture_output=True, text=True,
                          timeout=60, env=env)
    out = (proc.stdout + proc.stderr).strip()
    assert proc.returncode != 0, out
    assert "Traceback" not in out, out
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) == 1 and f"parameter {word}" in lines[0], out


def test_parameters_refuse_changes_at_run_time():
    from learning_agents.corner_node import CornerNode

    node = CornerNode(parameter_overrides=[Parameter("corner", value=2)])
    result = node.set_parameters([Parameter("corner", value=3)])[0]
    assert not result.successful and "corner" in result.reason
    assert node.get_parameter("corner").value == 2
    assert node.describe_parameter("corner").integer_range[0].to_value == 3
    node.destroy_node()
