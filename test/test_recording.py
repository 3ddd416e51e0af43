"""Recorded runs of the node graph (`piano run --record`): the bag holds every message of the run, as
the run's trace says, readable without ROS by rosbags (empty typestore: only the bag's schemas) and
mcap_ros2; SIGINT mid-run gives a complete bag; a recorder killed mid-run leaves a bag that
`piano bag repair` makes whole; the shipped Foxglove layout names only topics the bags contain.

Starts the real nodes: run `. scripts/setup.sh` first.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PIANO = ROOT / "install" / "piano_bringup" / "lib" / "piano_bringup" / "piano"
LAYOUT = ROOT / "docs" / "foxglove" / "piano.json"

pytestmark = pytest.mark.skipif(not PIANO.exists(), reason="run `. scripts/setup.sh` first (colcon install)")


def _env() -> dict[str, str]:
    env = dict(os.environ)
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
        env.pop(key, None)  # the bringup picks a free private domain and localhost discovery itself
    return env


def _piano(*args: str) -> list[str]:
    return [str(PIANO), *args]


def _graph_topics() -> list[str]:
    from piano_bringup.recording import graph_topics

    return graph_topics()


def _metadata(bag: Path) -> dict:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def _meta_counts(bag: Path) -> dict[str, int]:
    """Topic -> message count, of the topics with messages (a run cut short has some without)."""
    topics = _metadata(bag)["topics_with_message_count"]
    return {t["topic_metadata"]["name"]: t["message_count"] for t in topics if t["message_count"]}


def _rosbags_messages(bag: Path) -> dict[str, list]:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out: dict[str, list] = {}
    typestore = get_typestore(Stores.EMPTY)  # only the schemas in the file
    with AnyReader([bag], default_typestore=typestore) as reader:
        for connection, _t, raw in reader.messages():
            out.setdefault(connection.topic, []).append(reader.deserialize(raw, connection.msgtype))
    return out


def _mcap_messages(bag: Path) -> dict[str, list]:
    from mcap_ros2.reader import read_ros2_messages

    out: dict[str, list] = {}
    for path in sorted(bag.glob("*.mcap")):
        for item in read_ros2_messages(str(path)):
            out.setdefault(item.channel.topic, []).append(item.ros_msg)
    return out


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _records(messages: dict[str, list]) -> list[tuple[int, ...]]:
    """(episode, step) of every /piano/step record, in stamp order."""
    return [(int(m.position[0]), int(m.position[1])) for m in sorted(messages["/piano/step"], key=_stamp)]


def _contiguous(records: list[tuple[int, int]]) -> None:
    """Records from the run's first one on, none missing: each follows the one before."""
    assert records[0] == (0, 0)
    for (e0, s0), (e1, s1) in zip(records, records[1:], strict=False):
        assert (e1, s1) in ((e0, s0 + 1), (e0 + 1, 0)), f"record ({e1}, {s1}) after ({e0}, {s0})"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("recorded") / "run"
    result = subprocess.run(_piano("run", "open", "--episodes", "2", "--max-steps", "300", "--trace",
                                   "--no-progress", "--no-pictures", "-o", str(out)),
                            env=_env(), capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stderr[-3000:]
    return out


def test_bag_holds_every_message_of_the_run(recorded):
    bag = recorded / "bag"
    meta = _metadata(bag)
    assert meta["storage_identifier"] == "mcap"
    counts = _meta_counts(bag)
    assert set(_graph_topics()) <= set(counts), set(_graph_topics()) - set(counts)
    by_rosbags, by_mcap = _rosbags_messages(bag), _mcap_messages(bag)
    for name, count in counts.items():
        assert len(by_rosbags.get(name, [])) == count, name
        assert len(by_mcap.get(name, [])) == count, name
    assert meta["message_count"] == sum(counts.values())

    # no message missing: one record per observation, i.e. steps + one reset observation per episode
    with open(recorded / "metrics.csv", newline="") as f:
        episodes = list(csv.DictReader(f))
    observations = sum(int(r["steps"]) for r in episodes) + len(episodes)
    assert counts["/piano/step"] == observations == 903
    for topic in ("/clock", "/piano/pose", "/piano/footprint", "/piano/corner0/scan", "/piano/corner3/bit",
                  "/piano/viz/rays"):
        assert counts[topic] == observations, topic
    for topic in ("/piano/command", "/piano/direction", "/piano/corner2/proposal"):
        assert counts[topic] == observations - len(episodes), topic  # final records are not answered
    assert counts["/piano/episode_stats"] == counts["/piano/value"] == len(episodes)
    assert counts["/piano/map"] == counts["/piano/viz/goal"] == 1
    _contiguous(_records(by_mcap))

    # decoded values equal the run's trace (poses) and its commands (joint actions)
    with open(recorded / "trace.csv", newline="") as f:
        trace = {(int(r["episode"]), int(r["step"])): r for r in csv.DictReader(f)}
    for messages in (by_rosbags, by_mcap):
        steps = sorted(messages["/piano/step"], key=_stamp)
        commands = {_stamp(m): m for m in messages["/piano/command"]}
        previous = None
        checked = 0
        for m in steps:
            episode, step = int(m.position[0]), int(m.position[1])
            if step > 0:
                row = trace[(episode, step)]
                assert [m.position[2], m.position[3], m.position[4]] == \
                    [float(row["x"]), float(row["y"]), float(row["theta"])]
                actions = [int(a) for a in commands[_stamp(previous)].position]
                assert sum(a * 4 ** i for i, a in enumerate(actions)) == int(row["joint_action"])
                checked += 1
            previous = m
        assert checked == len(trace) == 900
        stats = sorted(messages["/piano/episode_stats"], key=lambda m: m.position[0])
        assert [[int(v) for v in s.position[:4]] for s in stats] == \
            [[int(r["episode"]), int(r["steps"]), int(r["collisions"]), int(r["reached"])] for r in episodes]
        grid = messages["/piano/map"][0]
        assert grid.header.frame_id == "map" and len(grid.data) == grid.info.width * grid.info.height
        rays = messages["/piano/viz/rays"][0]
        assert len(rays.markers) == 4 and all(len(mk.points) == 10 for mk in rays.markers)


def test_bag_cli_and_plot(recorded):
    bag = recorded / "bag"
    info = subprocess.run(_piano("bag", "info", str(bag)), env=_env(), capture_output=True, text=True,
                          timeout=60)
    assert info.returncode == 0, info.stderr
    assert "/piano/step" in info.stdout and "903 msgs" in info.stdout
    plot = subprocess.run(_piano("plot", str(bag)), env=_env(), capture_output=True, text=True, timeout=120)
    assert plot.returncode == 0, plot.stderr
    assert (bag / "trajectory.png").stat().st_size > 10_000


def test_layout_names_only_recorded_topics(recorded):
    layout = json.loads(LAYOUT.read_text())
    panels = layout["configById"]
    named = set()
    for panel_id, config in panels.items():
        kind = panel_id.split("!", 1)[0]
        if kind == "3D":
            assert config["followTf"] == "map"
            named |= set(config["topics"])
        elif kind == "Plot":
            named |= {p["value"].split(".", 1)[0] for p in config["paths"]}
        elif kind == "RawMessages":
            named.add(config["topicPath"].split(".", 1)[0])
    assert {"3D", "Plot", "RawMessages"} <= {p.split("!", 1)[0] for p in panels}
    assert named <= set(_meta_counts(recorded / "bag")), named - set(_meta_counts(recorded / "bag"))

    def leaves(node):
        return [node] if isinstance(node, str) else [*leaves(node["first"]), *leaves(node["second"])]
    assert sorted(leaves(layout["layout"])) == sorted(panels)


def _start_long_run(out: Path) -> tuple[subprocess.Popen, threading.Event]:
    process = subprocess.Popen(_piano("run", "open", "--episodes", "1", "--max-steps", "5000",
                                      "--no-progress", "--no-pictures", "-o", str(out)),
                               env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    started = threading.Event()
    lines: list[str] = []

    def watch() -> None:
        for line in process.stderr:
            lines.append(line)
            if "starting open" in line:
                started.set()
    threading.Thread(target=watch, daemon=True).start()
    process.lines = lines  # type: ignore[attr-defined]
    assert started.wait(120), "".join(lines)
    deadline = time.monotonic() + 60
    first = out / "bag" / "bag_0.mcap"
    while not (first.exists() and first.stat().st_size > 150_000):  # mid-run: chunks of steps written
        assert time.monotonic() < deadline and process.poll() is None, "".join(lines)
        time.sleep(0.2)
    return process, started


def _children(pid: int) -> dict[int, str]:
    found = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if int(stat[stat.rfind(")") + 2:].split()[1]) == pid:
            found[int(entry)] = cmdline
    return found


def test_sigint_mid_run_gives_a_complete_bag(tmp_path):
    out = tmp_path / "run"
    process, _ = _start_long_run(out)
    process.send_signal(signal.SIGINT)
    assert process.wait(timeout=60) == 130
    bag = out / "bag"
    counts = _meta_counts(bag)  # metadata.yaml written: the bag was closed
    from piano_recorder.repair import bag_files, read_bag_stats

    assert all(path.stat().st_size > 0 for path in bag_files(bag))
    assert read_bag_stats(bag).info()["message_count"] == sum(counts.values())
    by_rosbags, by_mcap = _rosbags_messages(bag), _mcap_messages(bag)
    assert {k: len(v) for k, v in by_rosbags.items()} == counts == {k: len(v) for k, v in by_mcap.items()}
    assert counts["/piano/step"] > 50
    _contiguous(_records(by_mcap))


def test_recorder_killed_mid_run_is_repaired(tmp_path):
    out = tmp_path / "run"
    process, _ = _start_long_run(out)
    recorders = [pid for pid, cmd in _children(process.pid).items() if "recorder_node" in cmd]
    assert len(recorders) == 1, _children(process.pid)
    os.kill(recorders[0], signal.SIGKILL)
    assert process.wait(timeout=60) == 1  # the run stops: a node died
    assert "piano_recorder" in "".join(process.lines)  # type: ignore[attr-defined]
    bag = out / "bag"
    assert not (bag / "metadata.yaml").exists()
    repair = subprocess.run(_piano("bag", "repair", str(bag)), env=_env(), capture_output=True, text=True,
                            timeout=60)
    assert repair.returncode == 0, repair.stderr
    counts = _meta_counts(bag)
    by_rosbags, by_mcap = _rosbags_messages(bag), _mcap_messages(bag)
    assert {k: len(v) for k, v in by_rosbags.items()} == counts == {k: len(v) for k, v in by_mcap.items()}
    assert counts["/piano/step"] > 20
    _contiguous(_records(by_mcap))
