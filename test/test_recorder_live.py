"""The recorder node as a process on a private ROS domain: SIGINT/SIGTERM finish the bag, SIGKILL
leaves one that repair makes whole; decoded messages equal what was published; batches of three
copies recorded for two copies and every other episode, a malformed one whole."""

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if sys.prefix not in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
    os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join(
        p for p in (os.environ.get("AMENT_PREFIX_PATH", ""), sys.prefix) if p)

import rclpy  # noqa: E402
import yaml  # noqa: E402
from mcap_ros2.reader import read_ros2_messages  # noqa: E402
from nav_msgs.msg import OccupancyGrid  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from piano_recorder.recorder_node import wait_until_recording  # noqa: E402
from piano_recorder.repair import repair_bag  # noqa: E402

COUNT = 30
# A private domain, local discovery only, for this module's processes (not the whole session's).
GRAPH_ENV = {"ROS_DOMAIN_ID": str(random.randint(100, 200)), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


@pytest.fixture(scope="module")
def publisher_node():
    saved = {key: os.environ.get(key) for key in GRAPH_ENV}
    os.environ.update(GRAPH_ENV)
    context = rclpy.Context()
    try:
        rclpy.init(context=context, domain_id=int(GRAPH_ENV["ROS_DOMAIN_ID"]))
        node = rclpy.create_node("live_test_publisher", context=context)
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    chat = node.create_publisher(String, "/chat", 10)
    grid_pub = node.create_publisher(OccupancyGrid, "/map", QoSProfile(
        depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    grid = OccupancyGrid()
    grid.header.frame_id = "map"
    grid.header.stamp.sec = 42
    grid.info.width, grid.info.height = 3, 1
    grid.data = [0, 100, -1]
    grid_pub.publish(grid)  # latched before the recorder exists
    yield node, chat
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def start_recorder(output: Path, *params: str) -> subprocess.Popen:
    env = dict(os.environ, **GRAPH_ENV)
    env["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(ROOT / "src" / "piano_recorder"), env.get("PYTHONPATH", "")) if p)
    extra = [arg for param in params for arg in ("-p", param)]
    return subprocess.Popen(
        [sys.executable, "-m", "piano_recorder.recorder_node", "--ros-args",
         "-p", f"output:={output}", "-p", "topics:=[/chat, /map]", "-p", "flush_period:=0.2", *extra],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def record_some(node, chat, output: Path, tag: str) -> subprocess.Popen:
    process = start_recorder(output)
    assert wait_until_recording(node, ["/chat", "/map"], timeout=20.0), "recorder did not subscribe"
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    for i in range(COUNT):
        chat.publish(String(data=f"{tag} {i}"))
        executor.spin_once(timeout_sec=0.005)
    time.sleep(0.6)  # delivery, then at least one flush period
    executor.remove_node(node)
    return process


def read_back(folder: Path):
    with AnyReader([folder], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        chats = [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages()
                 if c.topic == "/chat"]
    files = sorted(folder.glob("*.mcap"))
    maps = [m.ros_msg for f in files for m in read_ros2_messages(str(f)) if m.channel.topic == "/map"]
    return counts, chats, maps


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM])
def test_stop_signal_gives_complete_bag(publisher_node, tmp_path, stop):
    node, chat = publisher_node
    output = tmp_path / f"bag_{stop.name.lower()}"
    process = record_some(node, chat, output, stop.name)
    process.send_signal(stop)
    log, _ = process.communicate(timeout=20)
    assert process.returncode == 0, log
    assert "recording /chat [std_msgs/msg/String]" in log
    info = yaml.safe_load((output / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    listed = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    counts, chats, maps = read_back(output)
    assert listed == counts == {"/chat": COUNT, "/map": 1}
    assert chats == [f"{stop.name} {i}" for i in range(COUNT)]
    assert maps[0].header.stamp.sec == 42 and list(maps[0].data) == [0, 100, -1]
    map_qos = next(t for t in info["topics_with_message_count"] if t["topic_metadata"]["name"] == "/map")
    assert map_qos["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"


def test_sigkill_then_repair(publisher_node, tmp_path):
    node, chat = publisher_node
    output = tmp_path / "bag_killed"
    process = record_some(node, chat, output, "kill")
    process.kill()
    process.communicate(timeout=20)
    assert not (output / "metadata.yaml").exists()
    report = repair_bag(output)
    assert report.files[0].rewritten
    counts, chats, maps = read_back(output)
    assert counts == {"/chat": COUNT, "/map": 1}  # flushed every 0.2 s, so nothing was lost
    assert chats == [f"kill {i}" for i in range(COUNT)]
    assert maps[0].header.stamp.sec == 42


def test_messages_taken_in_batches_keep_their_receive_times(publisher_node, tmp_path):
    """With take_period 1 s, five messages 0.15 s apart are taken together, yet each keeps the
    middleware's receive time as its log time (not the time of the take)."""
    import json

    from std_srvs.srv import Trigger

    node, _ = publisher_node
    chat = node.create_publisher(String, "/chat_batched", 10)  # no stale subscription of an earlier test
    status = node.create_client(Trigger, "/piano_recorder/status")
    output = tmp_path / "bag_batched"
    process = start_recorder(output, "take_period:=1.0", "topics:=[/chat_batched]")
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)

    def taken() -> int:  # what the recorder has taken so far (its ~/status)
        if not status.wait_for_service(timeout_sec=0.1):
            return 0
        future = status.call_async(Trigger.Request())
        executor.spin_until_future_complete(future, timeout_sec=2.0)
        return json.loads(future.result().message).get("/chat_batched", 0) if future.done() else 0

    deadline = time.monotonic() + 20.0
    while taken() < 1 and time.monotonic() < deadline:  # matched both ways once one was taken
        chat.publish(String(data="warm-up"))
        time.sleep(0.5)
    for i in range(5):
        chat.publish(String(data=f"batch {i}"))
        time.sleep(0.15)
    time.sleep(1.2)
    executor.remove_node(node)
    node.destroy_client(status)
    node.destroy_publisher(chat)
    process.send_signal(signal.SIGINT)
    log, _ = process.communicate(timeout=20)
    assert process.returncode == 0, log
    with AnyReader([output], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        chats = [(t, reader.deserialize(raw, c.msgtype).data) for c, t, raw in reader.messages()
                 if c.topic == "/chat_batched"]
    chats = [(t, text) for t, text in chats if text != "warm-up"]
    assert [text for _, text in chats] == [f"batch {i}" for i in range(5)], log
    gaps = [(b - a) * 1e-9 for (a, _), (b, _) in zip(chats, chats[1:], strict=False)]
    assert all(0.1 < gap < 0.5 for gap in gaps), gaps


def test_bad_take_period_is_refused(tmp_path):
    process = start_recorder(tmp_path / "bag_bad", "take_period:=0.0")
    log, _ = process.communicate(timeout=30)
    assert process.returncode == 2
    assert "recorder_node: error: parameter 'take_period' must be > 0" in log


def test_batches_recorded_for_some_copies_and_episodes(publisher_node, tmp_path):
    """copies [0, 2] and record_every 2 on a graph of 3 copies: each Observation and Command in the
    bag holds the chosen copies whose episode is even at its stamp; the pose (one copy, the viz
    node's) follows copy 0's episodes; a malformed Observation (published as bytes) is recorded as
    received, with one warning."""
    import array

    import numpy as np
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message

    from piano_contract import codec
    from piano_interfaces.msg import Command, Observation

    node, _ = publisher_node
    topics = ["/piano/observation", "/piano/command", "/piano/pose"]
    pubs = {"/piano/observation": node.create_publisher(Observation, topics[0], codec.STEP_QOS),
            "/piano/command": node.create_publisher(Command, topics[1], codec.STEP_QOS),
            "/piano/pose": node.create_publisher(PoseStamped, topics[2], codec.STEP_QOS)}
    output = tmp_path / "bag_copies"
    process = start_recorder(output, "copies:=[2, 0]", "record_every:=2",
                             f"topics:=[{', '.join(topics)}]")
    assert wait_until_recording(node, topics, timeout=20.0), "recorder did not subscribe"
    time.sleep(0.5)
    copies = np.array([0, 1, 2])
    observation, command = codec.ObservationWriter(), codec.CommandWriter()
    episodes = {}
    for k in range(12):
        stamp = k * 100_000_000
        episodes[stamp] = (k + copies * 2) // 3  # copy 0: 0 0 0 1 1 1 ..., copy 2: 1 2 2 2 3 ...
        zero = np.zeros(3, dtype=bool)
        batch = codec.ObservationBatch(
            stamp, False, copies, episodes[stamp], np.full(3, k), 1.0 * copies + k, 2.0 * copies,
            0.0 * copies, zero, zero, zero, zero, zero, ~zero, 0.0 * copies, 0 * copies,
            np.ones((3, 4, 5), dtype=np.float32))
        pubs["/piano/observation"].publish(observation.fill(batch))
        pubs["/piano/command"].publish(command.fill(stamp, copies, np.zeros((3, 4), dtype=np.int64),
                                                    np.zeros((3, 4), dtype=bool)))
        pose = PoseStamped()
        pose.header.stamp.sec, pose.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        pubs["/piano/pose"].publish(pose)
        time.sleep(0.01)
    bad = observation.fill(batch)
    bad.header.stamp.sec, bad.header.stamp.nanosec = 5, 0
    bad.ranges = array.array("f", [1.0] * 59)
    pubs["/piano/observation"].publish(serialize_message(bad))
    time.sleep(1.0)
    process.send_signal(signal.SIGINT)
    log, _ = process.communicate(timeout=20)
    assert process.returncode == 0, log
    for pub in pubs.values():
        node.destroy_publisher(pub)
    got: dict[str, list] = {}
    for path in sorted(output.glob("*.mcap")):
        for item in read_ros2_messages(str(path)):
            got.setdefault(item.channel.topic, []).append(item.ros_msg)

    def stamp_of(msg) -> int:
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    expected = {s: [c for c in (0, 2) if e[c] % 2 == 0] for s, e in episodes.items()}
    expected = {s: c for s, c in expected.items() if c}
    observations = {stamp_of(m): m for m in got["/piano/observation"]}
    assert 5_000_000_000 in observations, (sorted(observations), log)
    malformed = observations.pop(5_000_000_000)
    assert list(malformed.copy) == [0, 1, 2] and len(malformed.ranges) == 59
    for topic, by_stamp in (("/piano/observation", observations),
                            ("/piano/command", {stamp_of(m): m for m in got["/piano/command"]})):
        assert {s: list(m.copy) for s, m in by_stamp.items()} == expected, topic
    for s, m in observations.items():
        assert list(m.episode) == [int(episodes[s][c]) for c in expected[s]]
        assert list(m.x) == [float(c + s // 100_000_000) for c in expected[s]]
        assert len(m.ranges) == 20 * len(expected[s])
    lead = [s for s, e in episodes.items() if e[0] % 2 == 0]  # copy 0's even episodes
    assert sorted(stamp_of(m) for m in got["/piano/pose"]) == lead
    assert "copies 0, 2; record_every 2" in log
    assert log.count("recorded a batch message whole") == 1 and "not a multiple of the 3 copies" in log
