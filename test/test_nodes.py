"""The nodes of docs/interfaces.md, each alone with a test node playing the rest of the graph, and all
of them composed on one executor: against `piano train`'s InProcessRun (envs = 1: same poses, same
actions, same tables) and against piano_training.batch_run.BatchRun (envs = 4, `piano train --envs 4`)."""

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
from nav_msgs.msg import OccupancyGrid  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from piano_contract import codec, middleware, names, runtime  # noqa: E402
from piano_interfaces.msg import Command, Direction, Observation, Proposal  # noqa: E402

try:  # the graph's Fast DDS profile, as piano run gives every node (docs/interfaces.md, "Middleware")
    os.environ.update(middleware.with_profile(os.environ))
except middleware.ProfileError:
    pass

ROOT = Path(__file__).resolve().parents[1]
PERIOD = codec.period_ns(0.1)
P = Parameter


@pytest.fixture(scope="module", autouse=True)
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


class Harness:
    """A test node and an executor; the node(s) under test are added to the same executor."""

    def __init__(self, *nodes, executor=None):
        self.node = Node(f"test_harness_{random.randint(0, 10**9)}")
        self.executor = executor or SingleThreadedExecutor()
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

    def idle(self, seconds=0.3):
        self.spin_until(lambda: False, timeout=seconds)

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


def command(ns, copy, push, near=None, force=1.0):
    push = np.asarray(push).reshape(len(copy), 4)
    near = np.zeros_like(push) if near is None else np.asarray(near).reshape(len(copy), 4)
    return codec.CommandWriter(force).fill(ns, np.asarray(copy), push, near)


def observation(k, copy=(0,), step=None, x=100.0, y=100.0, theta=0.0, collided=0, moved=0, reached=0,
                terminated=0, truncated=0, learning=1, done=False, ranges=None, episode=0):
    """An Observation of the copies (scalars are every copy's), stamped k * PERIOD."""
    copy = np.asarray(copy, dtype=np.int64)
    n = len(copy)

    def col(v, dtype):
        return np.broadcast_to(np.asarray(v, dtype=dtype), (n,)).copy()

    step = k if step is None else step
    ranges = np.full((n, 4, 5), np.inf, np.float32) if ranges is None else \
        np.broadcast_to(np.asarray(ranges, np.float32), (n, 4, 5)).copy()
    return codec.ObservationWriter().fill(codec.ObservationBatch(
        k * PERIOD, done, copy, col(episode, np.int64), col(step, np.int64), col(x, float), col(y, float),
        col(theta, float), col(collided, bool), col(moved, bool), col(reached, bool), col(terminated, bool),
        col(truncated, bool), col(learning, bool), np.zeros(n), np.zeros(n, np.int64), ranges))


def assert_batches_equal(got: codec.ObservationBatch, want) -> None:
    for field in ("copy", "episode", "step", "x", "y", "theta", "collided", "moved", "reached", "terminated",
                  "truncated", "learning", "path_length", "collisions"):
        np.testing.assert_array_equal(getattr(got, field), getattr(want, field), err_msg=field)
    np.testing.assert_array_equal(got.ranges, np.asarray(want.ranges, dtype=np.float32))
    assert got.done == want.done


# -- the simulator --------------------------------------------------------------------------------
def test_sim_node_lockstep_episodes_clock_and_done():
    from piano_sim.params import SimParams
    from piano_sim.sim_node import SimNode
    from piano_sim.vec_env import VecPianoEnv

    sim = SimNode(parameter_overrides=[P("scenario", value="open"), P("episodes", value=1),
                                       P("eval_episodes", value=1), P("max_steps", value=3),
                                       P("clock_period", value=0.2)])
    h = Harness(sim)
    observations = h.listen(Observation, names.OBSERVATION_TOPIC)
    clocks = h.listen(Clock, names.CLOCK_TOPIC)
    cmd = h.publisher(Command, names.COMMAND_TOPIC)
    h.wait_matched([cmd])
    assert h.spin_until(lambda: sim.observation_pub.get_subscription_count() >= 1
                        and sim.clock_pub.get_subscription_count() >= 1)
    h.idle()
    assert observations == [] and clocks == []  # nothing before /piano/start
    assert start(h).success
    assert not start(h).success  # once only
    assert h.spin_until(lambda: len(observations) == 1 and clocks)
    msg = observations[0]
    assert msg.header.frame_id == "map" and msg.range_max == 30.0 and len(msg.ranges) == 20
    r0 = codec.decode_observation(msg)
    assert r0.copy.tolist() == [0] and (r0.stamp, r0.done) == (0, False)
    assert (r0.episode[0], r0.step[0], r0.learning[0], r0.final[0]) == (0, 0, True, False)
    start_pose = sim.scenario.start
    assert (r0.x[0], r0.y[0], r0.theta[0]) == (start_pose.x, start_pose.y, start_pose.theta)
    # the map: transient local, a late subscriber still gets it
    maps = h.listen(OccupancyGrid, names.MAP_TOPIC, codec.MAP_QOS)
    assert h.spin_until(lambda: maps)
    assert maps[0].info.width == sim.scenario.map.cols
    # no step without a command; a wrong stamp is dropped
    cmd.publish(command(PERIOD * 5, [0], (0, 0, 3, 3)))
    h.idle()
    assert len(observations) == 1 and sim.rejects.total == 1
    # a command answers every observation, the final ones too: episode 0 truncates at max_steps (k = 3),
    # its command's pushes are ignored and episode 1 (evaluation) starts; done at k = 7
    for k in range(7):
        cmd.publish(command(PERIOD * k, [0], (0, 0, 3, 3)))
        assert h.spin_until(lambda k=k: len(observations) >= k + 2), (k, sim.k, sim.rejects.by_topic)
    batches = [codec.decode_observation(m) for m in observations]
    assert [b.stamp for b in batches] == [PERIOD * k for k in range(8)]
    assert [(int(b.episode[0]), int(b.step[0])) for b in batches] == [(0, 0), (0, 1), (0, 2), (0, 3), (1, 0),
                                                                     (1, 1), (1, 2), (1, 3)]
    assert batches[1].moved[0] and batches[1].x[0] > r0.x[0]
    assert batches[1].path_length[0] == pytest.approx(2 * math.sqrt(2))
    assert batches[3].truncated[0] and not batches[3].done and batches[3].learning[0]
    assert not batches[4].learning[0] and batches[4].path_length[0] == 0.0
    assert batches[7].done and batches[7].truncated[0] and not any(b.done for b in batches[:7])
    # /clock every clock_period (2 steps), and with the run's last observation
    assert h.spin_until(lambda: len(clocks) == 5)
    assert [codec.stamp_ns(c.clock) for c in clocks] == [PERIOD * k for k in (0, 2, 4, 6, 7)]
    # the simulator's core, stepped with the same pushes, gives the same observations
    vec = VecPianoEnv(sim.scenario, SimParams(max_steps=3), 1, 1, 1, 0)
    want = [vec.start()]
    for _ in range(7):
        want.append(vec.step(codec.joint_actions(np.array([[0, 0, 3, 3]]))))
    for got, w in zip(batches, want, strict=True):
        assert_batches_equal(got, w)
    # the done observation's command finishes the run: nothing follows, a later command is dropped
    assert not sim.finished
    cmd.publish(command(PERIOD * 7, [0], (0, 0, 3, 3)))
    assert h.spin_until(lambda: sim.finished)
    cmd.publish(command(PERIOD * 7, [0], (0, 0, 3, 3)))
    h.idle()
    assert len(observations) == 8 and sim.rejects.total == 2
    h.close()


def test_sim_node_steps_a_batch_of_copies():
    """envs = 3: one observation holds every copy; copies leave the batch when their training episodes are
    done; copy 0 then evaluates alone. Each step equals VecPianoEnv's with the same pushes."""
    from piano_sim.params import SimParams
    from piano_sim.sim_node import SimNode
    from piano_sim.vec_env import VecPianoEnv

    episodes, evals, max_steps, seed = 2, 1, 3, 4
    sim = SimNode(parameter_overrides=[P("scenario", value="room"), P("episodes", value=episodes),
                                       P("eval_episodes", value=evals), P("max_steps", value=max_steps),
                                       P("envs", value=3), P("seed", value=seed)])
    h = Harness(sim)
    observations = h.listen(Observation, names.OBSERVATION_TOPIC)
    cmd = h.publisher(Command, names.COMMAND_TOPIC)
    h.wait_matched([cmd])
    assert h.spin_until(lambda: sim.observation_pub.get_subscription_count() >= 1)
    assert start(h).success
    assert h.spin_until(lambda: observations)
    vec = VecPianoEnv(sim.scenario, SimParams(max_steps=max_steps), 3, episodes, evals, seed)
    want = vec.start()
    rng = np.random.default_rng(0)
    k = 0
    while True:
        got = codec.decode_observation(observations[k])
        assert got.stamp == k * PERIOD
        assert_batches_equal(got, want)
        if got.done:
            break
        push = rng.integers(0, 4, (len(got), 4))
        if len(got) > 1:  # copies not the observation's: dropped, the simulator waits
            before = sim.rejects.total
            cmd.publish(command(k * PERIOD, got.copy[:-1], push[:-1]))
            h.idle(0.2)
            assert sim.rejects.total == before + 1 and len(observations) == k + 1
        cmd.publish(command(k * PERIOD, got.copy, push))
        want = vec.step(codec.joint_actions(push))
        k += 1
        assert h.spin_until(lambda k=k: len(observations) > k), k
    batches = [codec.decode_observation(m) for m in observations]
    assert batches[0].copy.tolist() == [0, 1, 2]
    assert batches[-1].copy.tolist() == [0] and not batches[-1].learning.any()
    assert len(batches) == episodes * (max_steps + 1) + evals * (max_steps + 1)  # truncated every time
    assert [b.copy.tolist() for b in batches].count([0, 1, 2]) == episodes * (max_steps + 1)
    h.close()


# -- a corner ---------------------------------------------------------------------------------------
RANGES = [np.array([[3.0, np.inf, 29.0, 7.5, np.inf]] * 4, np.float32),
          np.array([[3.0, np.inf, 29.0, 7.5, np.inf]] * 4, np.float32),  # the same state: its own update
          np.full((4, 5), np.inf, np.float32),
          np.array([[np.inf, 12.0, np.inf, np.inf, 0.5]] * 4, np.float32)]


def test_corner_node_proposal_and_q_update_are_the_papers():
    """envs = 1 against the paper's corner (CornerLearner): on each observation the corner proposes its bit
    and the rows of both states it can be in; the one the command's bits select is what the paper's corner,
    having learned from the previous step, proposes; its table ends the same."""
    from learning_agents.corner_node import CornerNode
    from learning_agents.params import LearnerParams
    from learning_agents.qlearning import CornerLearner

    node = CornerNode(parameter_overrides=[P("corner", value=1), P("max_steps", value=100)])
    h = Harness(node)
    proposals = h.listen(Proposal, names.proposal_topic(1))
    obs_pub = h.publisher(Observation, names.OBSERVATION_TOPIC)
    cmd_pub = h.publisher(Command, names.COMMAND_TOPIC)
    h.wait_matched([obs_pub, cmd_pub])
    assert h.spin_until(lambda: node.proposal_pub.get_subscription_count() >= 1)
    ref = CornerLearner(1, LearnerParams(penalty=-1.0 / 100))
    node.learner.q[:] = np.random.default_rng(0).random(node.learner.q.shape)
    ref.q[:] = node.learner.q
    outcomes = [(0, 0), (0, 1), (1, 0), (0, 1)]  # (collided, moved) of the step that led to observation k
    peers = [(0, 0, 0, 1), (1, 0, 0, 0), (0, 0, 0, 0), (0, 0, 1, 0)]  # the other corners' bits
    pushes = [(0, 2, 1, 1), (3, 1, 0, 0), (2, 3, 2, 3), (1, 0, 1, 0)]
    prev = None
    for k, ranges in enumerate(RANGES):
        collided, moved = outcomes[k]
        obs_pub.publish(observation(k, collided=collided, moved=moved, ranges=ranges))
        if k == 2:  # the next observation before this one's command: held until the command comes
            obs_pub.publish(observation(3, collided=outcomes[3][0], moved=outcomes[3][1], ranges=RANGES[3]))
        assert h.spin_until(lambda k=k: len(proposals) == k + 1)
        h.idle(0.1)
        assert len(proposals) == k + 1
        got = codec.decode_proposal(proposals[k])
        assert (got.stamp, got.corner, got.copy.tolist()) == (PERIOD * k, 1, [0])
        assert proposals[k].header.frame_id == "piano/corner1"
        levels = ref.levels(ranges[1])
        bit = ref.own_bit(levels)
        assert got.obstacle_near.tolist() == [bool(bit)]
        heard = int(any(peers[k]))
        state = ref.state(levels, heard)
        if prev is not None:  # the paper: learn from the previous step, then propose
            ref.update(prev[0], prev[1], state, collided=bool(collided), moved=bool(moved))
        np.testing.assert_array_equal(got.rows(np.array([heard]))[0], ref.action_values(state))
        near = list(peers[k])
        near[1] = bit
        cmd_pub.publish(command(PERIOD * k, [0], pushes[k], near))
        prev = (state, pushes[k][1])
    assert h.spin_until(lambda: node.proposed is None and not node.queue)
    np.testing.assert_array_equal(node.learner.q, ref.q)
    assert (node.learner.q != np.random.default_rng(0).random(node.learner.q.shape)).sum() == 3
    h.close()


def test_corner_node_batch_equals_corner_batch():
    """envs = 3, copies leaving the batch: proposals and table as learning_agents.batch.CornerBatch's."""
    from learning_agents.batch import CornerBatch, corner_inputs
    from learning_agents.corner_node import CornerNode
    from learning_agents.params import LearnerParams
    from learning_agents.qlearning import CornerLearner

    node = CornerNode(parameter_overrides=[P("corner", value=2), P("max_steps", value=50),
                                           P("envs", value=3)])
    h = Harness(node)
    proposals = h.listen(Proposal, names.proposal_topic(2))
    obs_pub = h.publisher(Observation, names.OBSERVATION_TOPIC)
    cmd_pub = h.publisher(Command, names.COMMAND_TOPIC)
    h.wait_matched([obs_pub, cmd_pub])
    assert h.spin_until(lambda: node.proposal_pub.get_subscription_count() >= 1)
    learner = CornerLearner(2, LearnerParams(penalty=-1.0 / 50))
    q0 = np.random.default_rng(1).choice([2.0, 1.5, 0.25], node.learner.q.shape)
    node.learner.q[:] = q0
    learner.q[:] = q0
    ref = CornerBatch(learner, 3)
    rng = np.random.default_rng(2)
    copies = [(0, 1, 2)] * 4 + [(0, 2)] * 2 + [(0,)] * 2
    for k, copy in enumerate(copies):
        n = len(copy)
        ranges = rng.choice([1.0, 7.0, 13.0, 29.0, np.inf], (n, 4, 5)).astype(np.float32)
        collided, moved = rng.random(n) < 0.3, rng.random(n) < 0.7
        final = np.zeros(n, bool) if k in (0, 4, 6) else rng.random(n) < 0.2
        step = np.where(k in (0, 4, 6), 0, k)
        obs_pub.publish(observation(k, copy, step=step, collided=collided, moved=moved, terminated=final,
                                    learning=k < 6, done=k == len(copies) - 1, ranges=ranges))
        assert h.spin_until(lambda k=k: len(proposals) == k + 1)
        got = codec.decode_proposal(proposals[k])
        _, bits = corner_inputs(ranges, 30.0, 6)
        own, clear, near = ref.observe(np.array(copy), ranges, 30.0, np.full(n, step), collided, moved)
        np.testing.assert_array_equal(own, bits[:, 2])
        assert got.copy.tolist() == list(copy)
        np.testing.assert_array_equal(got.obstacle_near, bits[:, 2].astype(bool))
        np.testing.assert_array_equal(got.q_clear, clear)
        np.testing.assert_array_equal(got.q_near, near)
        push = rng.integers(0, 4, (n, 4))
        told = rng.integers(0, 2, (n, 4))
        told[:, 2] = bits[:, 2]
        cmd_pub.publish(command(k * PERIOD, copy, push, told))
        ref.command(push, told, np.full(n, k < 6), final)
        assert h.spin_until(lambda: node.proposed is None)
    np.testing.assert_array_equal(node.learner.q, learner.q)
    assert (node.learner.q != q0).any()
    h.close()


def _feed_corner(node, k, step, done=False):
    """Observation k straight into the corner's callback (all clear, moved)."""
    node._on_observation(observation(k, step=step, x=100.0 + k, moved=1, done=done))


def _command_to(node, k, push):
    node._on_command(command(PERIOD * k, [0], (0, push, 0, 0)))


def test_corner_that_missed_a_command_goes_on_without_learning_that_step(tmp_path):
    """A corner that joined late (its /piano/command subscription matched after the others) waits for the
    lost command only command_timeout once a later observation is in, and learns nothing from that step;
    on the run's last observation, where no command may come, it gives up after command_timeout and
    still saves its table."""
    from learning_agents.batch import corner_inputs
    from learning_agents.corner_node import CornerNode

    tables_out = tmp_path / "corner1_q.npy"
    node = CornerNode(parameter_overrides=[P("corner", value=1), P("max_steps", value=100),
                                           P("command_timeout", value=0.2),
                                           P("tables_out", value=str(tables_out))])
    h = Harness(node)
    node.learner.q[:] = np.random.default_rng(0).random(node.learner.q.shape)
    start_q = node.learner.q.copy()
    _feed_corner(node, 0, 0)
    _feed_corner(node, 1, 1)  # the command of observation 0 was lost
    assert node.proposed.stamp == 0 and len(node.queue) == 1  # waits for it: it may only be late
    h.idle(0.05)
    assert node.proposed.stamp == 0
    assert h.spin_until(lambda: node.proposed is not None and node.proposed.stamp == PERIOD, timeout=5.0)
    assert node.queue == []
    _command_to(node, 1, 3)
    np.testing.assert_array_equal(node.learner.q, start_q)  # nothing learned from step 0
    index, _ = corner_inputs(np.full((1, 4, 5), np.inf, np.float32), 30.0, 6)
    state_1 = int(index[0, 1])  # all clear, no peer's bit
    _feed_corner(node, 2, 2)
    _command_to(node, 2, 0)  # learns from step 1 with its command's push 3
    changed = np.argwhere(node.learner.q != start_q)
    assert changed.tolist() == [[state_1, 3]]
    _feed_corner(node, 3, 3, done=True)  # the done observation; its command never comes
    assert node.proposed is not None and not tables_out.exists()
    assert h.spin_until(tables_out.exists, timeout=5.0)
    assert node.proposed is None
    np.testing.assert_array_equal(np.load(tables_out), node.learner.q)
    np.testing.assert_array_equal(np.argwhere(node.learner.q != start_q), changed)  # step 2 not learned
    h.close()


# -- the training agent and the intermediate agent --------------------------------------------------
def test_training_node_direction_equals_the_agent():
    from piano_sim.world import load
    from training_agent.params import TrainingParams
    from training_agent.registry import make_training_agent
    from training_agent.td import Grid
    from training_agent.training_node import TrainingNode

    scenario = load("open")
    node = TrainingNode(parameter_overrides=[P("seed", value=3)])
    h = Harness(node)
    directions = h.listen(Direction, names.DIRECTION_TOPIC)
    values = h.listen(OccupancyGrid, names.VALUE_TOPIC, codec.MAP_QOS)
    map_pub = h.publisher(OccupancyGrid, names.MAP_TOPIC, codec.MAP_QOS)
    obs_pub = h.publisher(Observation, names.OBSERVATION_TOPIC)
    h.wait_matched([map_pub, obs_pub])
    assert h.spin_until(lambda: node.direction_pub.get_subscription_count() >= 1)
    obs_pub.publish(observation(0, x=105.0, y=205.0))  # before the map: kept until the grid is known
    h.idle(0.2)
    assert directions == []
    map_pub.publish(codec.map_message(scenario.map))
    world = scenario.map
    ref = make_training_agent("paper", Grid(world.origin_x, world.origin_y, world.width, world.height, 10.0),
                              TrainingParams(blocked_penalty=-1.0 / 5000), 3)
    ref.begin_episode()
    poses = [(105.0, 205.0), (115.0, 205.0), (115.0, 205.0), (125.0, 205.0)]
    for k, (x, y) in enumerate(poses):
        final = k == 3
        if k:
            obs_pub.publish(observation(k, x=x, y=y, moved=int(k in (1, 3)), collided=int(k == 2),
                                        terminated=int(final), reached=int(final)))
            px, py = poses[k - 1]
            ref.update(px, py, x, y, reached=final, collided=k == 2, moved=k in (1, 3))
        assert h.spin_until(lambda k=k: len(directions) == k + 1)
        got = codec.decode_direction(directions[k])
        assert (got.stamp, got.copy.tolist()) == (PERIOD * k, [0])
        if final:  # the episode ended here: no direction
            ref.end_episode(True)
            assert math.isnan(got.direction[0])
        else:
            assert got.direction[0] == ref.direction(x, y)
    np.testing.assert_array_equal(node.agent.v, ref.v)
    assert h.spin_until(lambda: values)  # what it learned, on the episode's end
    assert codec.stamp_ns(values[-1].header.stamp) == 3 * PERIOD
    h.close()


def test_training_node_batch_equals_training_batch():
    from piano_sim.world import load
    from training_agent.batch import TrainingBatch
    from training_agent.params import TrainingParams
    from training_agent.td import Grid
    from training_agent.training_node import TrainingNode

    scenario = load("room")
    node = TrainingNode(parameter_overrides=[P("seed", value=5), P("envs", value=3),
                                             P("mode", value="planner"), P("max_steps", value=40)])
    h = Harness(node)
    directions = h.listen(Direction, names.DIRECTION_TOPIC)
    map_pub = h.publisher(OccupancyGrid, names.MAP_TOPIC, codec.MAP_QOS)
    obs_pub = h.publisher(Observation, names.OBSERVATION_TOPIC)
    h.wait_matched([map_pub, obs_pub])
    map_pub.publish(codec.map_message(scenario.map))
    assert h.spin_until(lambda: node.agent is not None and node.direction_pub.get_subscription_count() >= 1)
    world = scenario.map
    ref = TrainingBatch("planner", Grid(world.origin_x, world.origin_y, world.width, world.height, 10.0),
                        TrainingParams(blocked_penalty=-1.0 / 40), 5, 3)
    rng = np.random.default_rng(3)
    copy = np.arange(3)
    steps = np.zeros(3, np.int64)
    x, y = np.full(3, scenario.start.x), np.full(3, scenario.start.y)
    for k in range(12):
        collided = rng.random(3) < 0.3
        if k:
            moved = ~collided
            x, y = x + np.where(moved, rng.normal(0, 6, 3), 0), y + np.where(moved, rng.normal(0, 6, 3), 0)
        else:
            moved = np.zeros(3, bool)
        final = (steps > 0) & (rng.random(3) < 0.15)
        obs_pub.publish(observation(k, copy, step=steps, x=x, y=y, collided=collided & (steps > 0),
                                    moved=moved & (steps > 0), terminated=final))
        want = ref.step(copy, steps, x, y, np.zeros(3, bool), collided & (steps > 0), moved & (steps > 0),
                        final, np.ones(3, bool))
        assert h.spin_until(lambda k=k: len(directions) == k + 1)
        got = codec.decode_direction(directions[k])
        np.testing.assert_array_equal(got.direction, want)  # NaN for the copies whose episode ended
        assert np.isnan(got.direction[final]).all() and not np.isnan(got.direction[~final]).any()
        steps = np.where(final, 0, steps + 1)
    for name, table in ref.tables().items():
        np.testing.assert_array_equal(node.agent.tables()[name], table)
    h.close()


def _proposal_messages(k, rng, copy=(0,)):
    n = len(copy)
    bits = rng.random((n, 4)) < 0.3
    clear, near = np.round(rng.random((4, n, 4)), 1), np.round(rng.random((4, n, 4)), 1)
    msgs = [codec.ProposalWriter(i).fill(PERIOD * k, np.asarray(copy), bits[:, i], clear[i], near[i])
            for i in range(4)]
    heard = (bits.sum(axis=1, keepdims=True) - bits) > 0
    rows = np.where(heard[:, :, None], near.transpose(1, 0, 2), clear.transpose(1, 0, 2))  # (n, corner, 4)
    return msgs, bits, rows


def test_intermediate_node_command_equals_the_agent():
    """envs = 1 against the paper's intermediate agent: it waits for the observation, the four proposals
    and the direction; it sums each corner's row of the state the bits put it in; the command carries
    each corner's push, the bits and the force."""
    from intermediate_agent.intermediate_node import IntermediateNode
    from intermediate_agent.params import IntermediateParams
    from intermediate_agent.selector import IntermediateAgent
    from piano_sim.physics import joint_action_table

    node = IntermediateNode(parameter_overrides=[P("seed", value=5), P("force", value=2.5)])
    h = Harness(node)
    commands = h.listen(Command, names.COMMAND_TOPIC)
    prop_pubs = [h.publisher(Proposal, names.proposal_topic(i)) for i in range(4)]
    dir_pub = h.publisher(Direction, names.DIRECTION_TOPIC)
    obs_pub = h.publisher(Observation, names.OBSERVATION_TOPIC)
    h.wait_matched([*prop_pubs, dir_pub, obs_pub])
    assert h.spin_until(lambda: node.command_pub.get_subscription_count() >= 1)
    table = joint_action_table()
    ref = IntermediateAgent.for_table(table, IntermediateParams(), 5)
    ref.begin_episode()
    rng = np.random.default_rng(1)
    joint = None
    for k in range(4):
        theta, direction = 0.3 * k, k * math.pi / 4
        moved = k % 2
        msgs, bits, rows = _proposal_messages(k, rng)
        # in any order; nothing is decided until all six are in
        dir_pub.publish(codec.DirectionWriter().fill(PERIOD * k, np.array([0]), np.array([direction])))
        for i in (2, 0, 3):
            prop_pubs[i].publish(msgs[i])
        obs_pub.publish(observation(k, theta=theta, moved=moved))
        h.idle(0.15)
        assert len(commands) == k
        prop_pubs[1].publish(msgs[1])
        if k:
            ref.observe(joint, bool(moved))
        ref.set_pose(100.0, 100.0, theta)
        joint = ref.choose(rows[0], direction, theta)
        assert h.spin_until(lambda k=k: len(commands) == k + 1)
        got = codec.decode_command(commands[k])
        assert (got.stamp, got.copy.tolist(), got.force) == (PERIOD * k, [0], 2.5)
        assert got.push[0].tolist() == list(table.corner_actions[joint])
        np.testing.assert_array_equal(got.obstacle_near, bits)
    h.close()


@pytest.mark.parametrize("mode", ["tabu", "paper"])  # paper: IntermediateBatch.decide's one kernel
def test_intermediate_node_batch_equals_intermediate_batch(mode):
    from intermediate_agent.batch import IntermediateBatch
    from intermediate_agent.intermediate_node import IntermediateNode
    from intermediate_agent.params import IntermediateParams
    from piano_sim.physics import joint_action_table

    node = IntermediateNode(parameter_overrides=[P("seed", value=2), P("envs", value=3),
                                                 P("mode", value=mode)])
    h = Harness(node)
    commands = h.listen(Command, names.COMMAND_TOPIC)
    prop_pubs = [h.publisher(Proposal, names.proposal_topic(i)) for i in range(4)]
    dir_pub = h.publisher(Direction, names.DIRECTION_TOPIC)
    obs_pub = h.publisher(Observation, names.OBSERVATION_TOPIC)
    h.wait_matched([*prop_pubs, dir_pub, obs_pub])
    assert h.spin_until(lambda: node.command_pub.get_subscription_count() >= 1)
    ref = IntermediateBatch(mode, joint_action_table(), IntermediateParams(), 2, 3)
    rng = np.random.default_rng(4)
    steps = np.zeros(3, np.int64)
    copy = np.arange(3)
    for k in range(8):
        final = (steps > 0) & (rng.random(3) < 0.2)
        moved = (steps > 0) & (rng.random(3) < 0.5)
        theta, x, y = rng.uniform(-3, 3, 3), rng.uniform(50, 150, 3), rng.uniform(50, 150, 3)
        direction = np.where(final, np.nan, rng.uniform(-3, 3, 3))
        msgs, bits, rows = _proposal_messages(k, rng, copy)
        obs_pub.publish(observation(k, copy, step=steps, x=x, y=y, theta=theta, moved=moved,
                                    terminated=final))
        dir_pub.publish(codec.DirectionWriter().fill(PERIOD * k, copy, direction))
        for i in range(4):
            prop_pubs[i].publish(msgs[i])
        ref.observe(copy, steps, moved, x, y, theta, final, np.ones(3, bool))
        pushes = ref.pushes(ref.choose(copy, rows, direction, theta, final))
        pushes[final] = 0
        assert h.spin_until(lambda k=k: len(commands) == k + 1)
        got = codec.decode_command(commands[k])
        np.testing.assert_array_equal(got.push, pushes)
        assert (got.push[final] == 0).all()
        steps = np.where(final, 0, steps + 1)
    h.close()


# -- all of them composed, against piano train ------------------------------------------------------
def run_graph(scenario, episodes, eval_episodes, max_steps, seed, training_mode="paper",
              intermediate_mode="paper", envs=1):
    """Every node of the graph on one executor; the run's observations and commands followed by
    RunFollower as the bringup does -> (results, trace rows, Q tables, other tables, wall seconds)."""
    from intermediate_agent.intermediate_node import IntermediateNode
    from learning_agents.corner_node import CornerNode
    from piano_sim.sim_node import SimNode
    from piano_training.follower import RunFollower
    from piano_training.trainer import RunConfig
    from training_agent.training_node import TrainingNode

    run = [P("seed", value=seed), P("max_steps", value=max_steps), P("envs", value=envs)]
    nodes = [SimNode(parameter_overrides=[P("scenario", value=scenario), P("episodes", value=episodes),
                                          P("eval_episodes", value=eval_episodes), *run]),
             *[CornerNode(parameter_overrides=[P("corner", value=i), P("max_steps", value=max_steps),
                                               P("envs", value=envs)]) for i in range(4)],
             TrainingNode(parameter_overrides=[*run, P("mode", value=training_mode)]),
             IntermediateNode(parameter_overrides=[P("seed", value=seed), P("envs", value=envs),
                                                   P("mode", value=intermediate_mode),
                                                   P("scenario", value=scenario),
                                                   P("proposal_timeout", value=60.0)])]
    h = Harness(*nodes, executor=runtime.make_executor())  # the EventsExecutor, as piano run --composed
    observations = h.listen(Observation, names.OBSERVATION_TOPIC)
    commands = h.listen(Command, names.COMMAND_TOPIC)
    sim, corners, training, intermediate = nodes[0], nodes[1:5], nodes[5], nodes[6]
    # every reader of every topic matched (none misses the first message of the run)
    readers = [(sim.observation_pub, 7), *[(c.proposal_pub, 1) for c in corners], (training.direction_pub, 1),
               (intermediate.command_pub, 6)]
    assert h.spin_until(lambda: all(pub.get_subscription_count() >= count for pub, count in readers)
                        and training.agent is not None, timeout=20)
    started = time.perf_counter()
    assert start(h).success
    assert h.spin_until(lambda: sim.finished, timeout=300)
    assert h.spin_until(lambda: codec.decode_command(commands[-1]).stamp == sim.current_stamp)
    wall = time.perf_counter() - started
    follower = RunFollower(RunConfig(episodes=episodes, eval_episodes=eval_episodes, max_steps=max_steps,
                                     seed=seed, envs=envs), envs, trace=True)
    for msg in observations:
        obs = codec.decode_observation(msg)
        follower.on_observation(obs, obs.stamp)
    for msg in commands:
        c = codec.decode_command(msg)
        follower.on_command(c.stamp, c.copy, codec.joint_actions(c.push))
    assert follower.done
    rows = follower.finish()
    q = [c.learner.q.copy() for c in corners]
    v = {k: t.copy() for k, t in training.agent.tables().items()}
    v.update({f"intermediate_{k}": t.copy() for k, t in intermediate.agent.tables().items()})
    assert sum(n.rejects.total for n in nodes) == 0
    h.close()
    return follower.results, rows, q, v, wall


def _config(episodes, evals, max_steps, seed, training_mode, intermediate_mode, envs=1):
    from learning_agents.params import LearnerParams
    from piano_training.trainer import RunConfig
    from training_agent.params import TrainingParams

    penalty = -1.0 / max_steps
    return RunConfig(episodes=episodes, eval_episodes=evals, max_steps=max_steps, seed=seed, envs=envs,
                     training_agent=training_mode, intermediate_agent=intermediate_mode,
                     learner=LearnerParams(penalty=penalty), training=TrainingParams(blocked_penalty=penalty))


def _same_results(graph, theirs):
    def key(r):
        return r.copy, r.phase, r.episode, r.steps, r.collisions, r.reached, r.path_length

    assert [key(r) for r in graph] == [key(r) for r in theirs]
    for mine, other in zip(graph, theirs, strict=True):
        for kept in ("path", "actions"):  # the kept episodes' poses and joint actions
            if getattr(other, kept) is not None:
                np.testing.assert_array_equal(getattr(mine, kept), getattr(other, kept))


def _same_tables(q, v, q_theirs, v_theirs):
    for mine, theirs in zip(q, q_theirs, strict=True):
        np.testing.assert_array_equal(mine, theirs)
    assert set(v) == set(v_theirs)
    for name, table in v.items():
        np.testing.assert_array_equal(table, v_theirs[name], err_msg=name)


@pytest.mark.parametrize("training_mode, intermediate_mode",
                         [("paper", "paper"), ("planner", "tabu"), ("planner", "heading")])
def test_composed_graph_equals_piano_train(training_mode, intermediate_mode):
    from piano_sim.physics import decode_joint_action
    from piano_sim.world import load
    from piano_training.trainer import InProcessRun

    episodes, evals, max_steps, seed = 3, 1, 80, 1
    results, rows, q, v, wall = run_graph("open", episodes, evals, max_steps, seed, training_mode,
                                          intermediate_mode)
    config = _config(episodes, evals, max_steps, seed, training_mode, intermediate_mode)
    run = InProcessRun(load("open"), config)
    trace, theirs = [], []
    on_step = lambda e, k, pose, joint: trace.append((0, e, k, *pose, joint))  # noqa: E731
    for e in range(episodes + evals):
        theirs.append(run.run_episode(e, learning=e < episodes, on_step=on_step))
    assert rows == trace  # every step: copy, episode, step, pose after it, the joint action taken
    assert all(decode_joint_action(t[6]) is not None for t in trace)
    _same_results(results, [r for r in theirs])
    other = run.agents.training.tables()
    other.update({f"intermediate_{k}": t for k, t in run.agents.intermediate.tables().items()})
    _same_tables(q, v, run.agents.q_tables(), other)
    print(f"composed graph: {len(trace)} steps in {wall:.2f} s = {len(trace) / wall:.0f} steps/s")


@pytest.mark.parametrize("training_mode, intermediate_mode", [("paper", "paper"), ("planner", "heading")])
def test_composed_graph_of_4_copies_equals_piano_train_envs_4(training_mode, intermediate_mode):
    """envs = 4: the graph's batches equal piano_training.batch_run.BatchRun's (`piano train --envs 4`)."""
    from piano_sim.world import load
    from piano_training.batch_run import BatchRun
    from piano_training.follower import RunFollower

    episodes, evals, max_steps, seed, envs = 2, 1, 60, 3, 4
    results, rows, q, v, wall = run_graph("room", episodes, evals, max_steps, seed, training_mode,
                                          intermediate_mode, envs=envs)
    config = _config(episodes, evals, max_steps, seed, training_mode, intermediate_mode, envs=envs)
    run = BatchRun(load("room"), config)
    follower = RunFollower(config, envs, trace=True)
    run.run(follower)
    assert rows == follower.finish()
    assert {r[0] for r in rows} == set(range(envs))
    _same_results(results, follower.results)
    other = run.training.tables()
    other.update({f"intermediate_{k}": t for k, t in run.intermediate.tables().items()})
    _same_tables(q, v, [learner.q for learner in run.learners], other)
    print(f"composed graph, {envs} copies: {len(rows)} env-steps in {wall:.2f} s")


# -- parameters --------------------------------------------------------------------------------------
@pytest.mark.parametrize("module, args, word", [
    ("learning_agents.corner_node", ["-p", "corner:=7"], "corner"),
    ("piano_sim.sim_node", ["-p", "scenario:=open", "-p", "episodes:=-1"], "episodes"),
    ("piano_sim.sim_node", ["-p", "scenario:=/nonexistent/world.yaml"], "scenario"),
    ("piano_sim.sim_node", ["-p", "scenario:=open", "-p", "clock_period:=-1.0"], "clock_period"),
    ("training_agent.training_node", ["-p", "mode:=nope"], "mode"),
    ("intermediate_agent.intermediate_node", ["-p", "force:=-1.0"], "force"),
    ("learning_agents.corner_node", ["-p", "tables_in:=/nonexistent.npy"], "tables_in"),
    ("learning_agents.corner_node", ["-p", "command_timeout:=0.0"], "command_timeout"),
    ("intermediate_agent.intermediate_node", ["-p", "mode:=heading", "-p", "tables_in:=/nonexistent.npz"],
     "tables_in"),
])
def test_bad_parameter_is_refused_in_one_line(module, args, word):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([*sys.path]))
    proc = subprocess.run([sys.executable, "-m", module, "--ros-args", *args], capture_output=True, text=True,
                          timeout=60, env=env)
    out = (proc.stdout + proc.stderr).strip()
    assert proc.returncode == 2, out
    assert "Traceback" not in out, out
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) == 1 and f"parameter {word}" in lines[0], out


def test_parameters_refuse_changes_at_run_time():
    from learning_agents.corner_node import CornerNode

    node = CornerNode(parameter_overrides=[P("corner", value=2)])
    for name, value in (("corner", 3), ("envs", 2), ("command_timeout", 5.0), ("use_sim_time", True)):
        result = node.set_parameters([P(name, value=value)])[0]
        assert not result.successful and name in result.reason, name
    assert node.get_parameter("corner").value == 2 and node.get_parameter("use_sim_time").value is False
    assert node.describe_parameter("corner").integer_range[0].to_value == 3
    node.destroy_node()
