"""The recorder and the viz node in one process (piano_bringup recorder_with_viz), on a private ROS
domain: both nodes run under their own names and read their own sections of one params file, the
recorder records the viz node's drawings made in the same process, SIGINT finishes the bag with every
observation drawn, and a bad parameter of either node is one line and exit status 2."""

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

if sys.prefix not in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
    os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join(
        p for p in (os.environ.get("AMENT_PREFIX_PATH", ""), sys.prefix) if p)

import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from piano_contract import codec, names  # noqa: E402
from piano_interfaces.msg import Observation  # noqa: E402
from piano_recorder.recorder_node import wait_until_recording  # noqa: E402

GRAPH_ENV = {"ROS_DOMAIN_ID": str(random.randint(100, 200)), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
COUNT = 25


@pytest.fixture(scope="module")
def node():
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(GRAPH_ENV["ROS_DOMAIN_ID"]))
    test_node = rclpy.create_node("recording_process_test", context=context)
    yield test_node
    test_node.destroy_node()
    rclpy.try_shutdown(context=context)


def params_file(tmp_path: Path, viz: dict) -> Path:
    path = tmp_path / "recorder_params.yaml"
    path.write_text(yaml.safe_dump({
        f"/{names.RECORDER_NODE}": {"ros__parameters": {"output": str(tmp_path / "bag"), "flush_period": 0.2,
                                                        "copies": [0]}},
        f"/{names.VIZ_NODE}": {"ros__parameters": {"use_sim_time": False, "copy": 0, **viz}}}))
    return path


def start(params: Path) -> subprocess.Popen:
    # as the bringup's launcher starts it: the process's node name is the recorder's
    return subprocess.Popen([sys.executable, "-m", "piano_bringup.recording_process", "--ros-args", "-r",
                             f"__node:={names.RECORDER_NODE}", "--params-file", str(params)],
                            env=dict(os.environ, **GRAPH_ENV), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def observation(k: int) -> bytes:
    z = np.zeros
    return codec.ObservationWriter().encode(codec.ObservationBatch(
        (k + 1) * 100_000_000, False, np.arange(1), z(1, np.int64), np.full(1, k), np.full(1, 100.0 + k),
        np.full(1, 60.0), z(1), *(z(1, bool) for _ in range(5)), np.ones(1, bool), z(1), z(1, np.int64),
        np.full((1, 4, 5), 10.0, dtype=np.float32)))


def message_counts(folder: Path) -> dict[str, int]:
    info = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}


def test_both_nodes_record_the_drawings_and_sigint_finishes_the_bag(node, tmp_path):
    process = start(params_file(tmp_path, {"scenario": "mouse"}))
    try:
        publisher = node.create_publisher(Observation, names.OBSERVATION_TOPIC, codec.STEP_QOS)
        drawn = [names.POSE_TOPIC, names.FOOTPRINT_TOPIC, names.RAYS_TOPIC]
        assert wait_until_recording(node, [names.OBSERVATION_TOPIC, *drawn], timeout=30.0,
                                    recorder_name=names.RECORDER_NODE), "the recorder did not subscribe"
        assert {names.RECORDER_NODE, names.VIZ_NODE} <= set(node.get_node_names())
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        for k in range(COUNT):
            publisher.publish(observation(k))
            executor.spin_once(timeout_sec=0.002)
        executor.remove_node(node)
        time.sleep(0.5)
        process.send_signal(signal.SIGINT)
        log, _ = process.communicate(timeout=20)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 0, log
    counts = message_counts(tmp_path / "bag")
    assert counts[names.OBSERVATION_TOPIC] == COUNT
    for topic in drawn:
        assert counts[topic] == COUNT, (topic, counts)


@pytest.mark.parametrize("viz, refusal", [
    ({"scenario": "no_such_world"}, f"{names.VIZ_NODE}: parameter scenario = 'no_such_world' refused"),
    ({"scenario": "mouse", "copy": -1}, f"{names.VIZ_NODE}: parameter copy = -1 refused")])
def test_a_bad_viz_parameter_is_one_line_and_status_2(tmp_path, viz, refusal):
    process = start(params_file(tmp_path, viz))
    log, _ = process.communicate(timeout=60)
    assert process.returncode == 2, log
    assert refusal in log, log
    assert "Traceback" not in log
