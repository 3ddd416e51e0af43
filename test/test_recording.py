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
LAYOUT = ROOT / "src" / "piano_recorder" / "foxglove" / "piano.json"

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


def _records(messages: dict[str, list], copy: int = 0) -> list[tuple[int, ...]]:
    """(episode, step) of `copy` in every /piano/observation, in stamp order."""
    out = []
    for m in sorted(messages["/piano/observation"], key=_stamp):
        copies = [int(c) for c in m.copy]
        if copy in copies:
            row = copies.index(copy)
            out.append((int(m.episode[row]), int(m.step[row])))
    return out


def _copy_row(msg, copy: int = 0) -> int:
    return [int(c) for c in msg.copy].index(copy)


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

    # no message missing: one observation per step and one per reset, each answered (the last too)
    with open(recorded / "metrics.csv", newline="") as f:
        episodes = list(csv.DictReader(f))
    observations = sum(int(r["steps"]) for r in episodes) + len(episodes)
    assert counts["/piano/observation"] == observations == 903
    for topic in ("/piano/command", "/piano/direction", *(f"/piano/corner{i}/proposal" for i in range(4)),
                  "/piano/pose", "/piano/footprint", "/piano/viz/rays"):
        assert counts[topic] == observations, topic
    assert counts["/piano/viz/direction"] == observations - len(episodes)  # none where an episode ended
    assert counts["/piano/episode_stats"] == counts["/piano/value"] == len(episodes)
    assert counts["/piano/map"] == counts["/piano/viz/goal"] == 1
    assert 0 < counts["/clock"] < observations  # every clock_period of sim time
    _contiguous(_records(by_mcap))

    # decoded values equal the run's trace (poses) and its commands (joint actions)
    with open(recorded / "trace.csv", newline="") as f:
        trace = {(int(r["episode"]), int(r["step"])): r for r in csv.DictReader(f) if r["copy"] == "0"}
    for messages in (by_rosbags, by_mcap):
        steps = sorted(messages["/piano/observation"], key=_stamp)
        commands = {_stamp(m): m for m in messages["/piano/command"]}
        assert all([int(c) for c in m.copy] == [0] for m in steps + list(commands.values()))
        previous = None
        checked = 0
        for m in steps:
            episode, step = int(m.episode[0]), int(m.step[0])
            if step > 0:
                row = trace[(episode, step)]
                assert [m.x[0], m.y[0], m.theta[0]] == [float(row["x"]), float(row["y"]), float(row["theta"])]
                push = [int(a) for a in commands[_stamp(previous)].push]
                assert sum(a * 4 ** i for i, a in enumerate(push)) == int(row["joint_action"])
                checked += 1
            previous = m
        assert checked == len(trace) == 900
        stats = sorted(messages["/piano/episode_stats"], key=lambda m: m.episode)
        fields = ("copy", "episode", "steps", "collisions", "reached")
        assert [[int(getattr(s, k)) for k in fields] for s in stats] == \
            [[int(r[k]) for k in fields] for r in episodes]
        grid = messages["/piano/map"][0]
        assert grid.header.frame_id == "map" and len(grid.data) == grid.info.width * grid.info.height
        rays = messages["/piano/viz/rays"][0]
        assert len(rays.markers) == 4 and all(len(mk.points) == 10 for mk in rays.markers)


def _help_mentions(option: str) -> bool:
    result = subprocess.run(_piano("run", "--help"), env=_env(), capture_output=True, text=True, timeout=60)
    return option in result.stdout


@pytest.mark.parametrize("copies", [None, "0,2"])
def test_copies_of_a_batched_run(tmp_path, copies):
    """--envs 3: the bag's batch topics hold copy 0 alone (the default), or copies 0 and 2
    (--record-copies 0,2) while they train and copy 0 alone in the evaluation; each recorded copy's
    episodes are contiguous, and `piano plot BAG` draws copy 0's."""
    if copies is not None and not _help_mentions("--record-copies"):
        pytest.skip("piano run has no --record-copies option yet")
    out = tmp_path / "run"
    extra = ["--record-copies", copies] if copies else []
    command = _piano("run", "open", "--envs", "3", "--episodes", "2", "--eval-episodes", "1",
                     "--max-steps", "40", "--no-progress", "--no-pictures", "-o", str(out), *extra)
    result = subprocess.run(command, env=_env(), capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-3000:]
    chosen = [0] if copies is None else [0, 2]
    messages = _mcap_messages(out / "bag")
    for topic in ("/piano/observation", "/piano/command", "/piano/direction", "/piano/corner1/proposal"):
        held = {tuple(int(c) for c in m.copy) for m in messages[topic]}
        assert held <= {tuple(chosen), (0,)} and tuple(chosen) in held, (topic, held)
    with open(out / "metrics.csv", newline="") as f:
        episodes = list(csv.DictReader(f))
    for copy in chosen:
        records = _records(messages, copy)
        _contiguous(records)
        mine = [r for r in episodes if int(r["copy"]) == copy]
        assert len(records) == sum(int(r["steps"]) + 1 for r in mine)
    plot = subprocess.run(_piano("plot", str(out / "bag")), env=_env(), capture_output=True, text=True,
                          timeout=120)
    assert plot.returncode == 0, plot.stderr


def test_bag_cli_and_plot(recorded):
    bag = recorded / "bag"
    info = subprocess.run(_piano("bag", "info", str(bag)), env=_env(), capture_output=True, text=True,
                          timeout=60)
    assert info.returncode == 0, info.stderr
    assert "/piano/observation" in info.stdout and "903 msgs" in info.stdout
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


def test_a_recorded_run_has_the_layout_on_its_world(recorded):
    """Beside the bag, the shipped layout with its 3D camera on the run's world (open: 200 x 200)."""
    shipped = json.loads(LAYOUT.read_text())
    own = json.loads((recorded / "foxglove_layout.json").read_text())
    camera = own["configById"]["3D!piano"]["cameraState"]
    assert camera["targetOffset"] == [100.0, 100.0, 0] and 200 < camera["distance"] < 1100
    camera_shipped = shipped["configById"]["3D!piano"]["cameraState"]
    for part in (own, shipped):  # nothing else differs
        del part["configById"]["3D!piano"]["cameraState"]
    assert own == shipped
    assert {k: v for k, v in camera.items() if k not in ("targetOffset", "distance", "near", "far")} == \
        {k: v for k, v in camera_shipped.items() if k not in ("targetOffset", "distance", "near", "far")}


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
    assert counts["/piano/observation"] > 50
    _contiguous(_records(by_mcap))


def test_recorder_killed_mid_run_is_repaired(tmp_path):
    out = tmp_path / "run"
    process, _ = _start_long_run(out)
    recorders = [pid for pid, cmd in _children(process.pid).items() if "recorder_with_viz" in cmd]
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
    assert counts["/piano/observation"] > 20
    _contiguous(_records(by_mcap))


def test_recorder_parameters_of_a_run(tmp_path):
    """What the bringup gives the recorder (copies) and the viz node (the smallest copy), and the
    counts it waits for after the run (no graph here)."""
    from piano_bringup.recording import Recording, recorder_copies

    assert recorder_copies(None) == [0] and recorder_copies("all") == recorder_copies([-1]) == [-1]
    assert recorder_copies("2,0") == recorder_copies([2, 0, 2]) == [0, 2]
    for bad in ([70000], [-2], "zero"):
        with pytest.raises(ValueError):
            recorder_copies(bad)
    recording = Recording(tmp_path / "bag", 1, 1.0, [3, 5])
    assert recording.parameters() == {"output": str(tmp_path / "bag"), "record_every": 1, "flush_period": 1.0,
                                      "copies": [3, 5], "progress_topic": "/piano/recorder/taken"}
    assert recording.viz_copy == 3 and Recording(tmp_path, 1, 1.0, "all").viz_copy == 0
    one = Recording(tmp_path, 1, 1.0)
    # copies that hold every copy of the run are "all" to the recorder: it reads no message's copies
    assert one.parameters()["copies"] == [-1] and one.viz_copy == 0
    recording.envs = 6
    assert recording.parameters()["copies"] == [3, 5]
    both = Recording(tmp_path, 1, 1.0, [0, 1])
    both.envs = 2
    assert both.parameters()["copies"] == [-1]
    both.envs = 3
    assert both.parameters()["copies"] == [0, 1]
    counts = one.expected_counts(100)
    assert counts["/piano/observation"] == counts["/piano/command"] == 100
    assert counts["/piano/corner3/proposal"] == counts["/piano/direction"] == 100
    assert counts["/piano/viz/rays"] == counts["/piano/pose"] == 100 and "/clock" not in counts
    one.envs = 64  # the viz copy's episodes may end before the others': its drawings are not counted
    assert one.expected_counts(100)["/piano/viz/rays"] is None
    assert one.expected_counts(100, drawn=90)["/piano/footprint"] == 90


@pytest.mark.parametrize("short", [True, False], ids=["recorder_short", "recorder_complete"])
def test_a_recorder_short_of_messages_is_said(tmp_path, short):
    """After the run the bringup asks the recorder's ~/status what it took; when it is still short at
    the deadline (its queues overflowed), catch_up says of what, and the run says so in one line."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_srvs.srv import Trigger

    from piano_bringup.graph_run import short_bag_line
    from piano_bringup.recording import Recording
    from piano_contract import names

    recording = Recording(tmp_path / "bag", 1, 1.0)
    taken = {topic: 10 for topic in recording.expected_counts(10)}
    if short:
        taken["/piano/observation"] = 7
        del taken["/piano/viz/rays"]

    def status(_request, response):
        response.success, response.message = True, json.dumps(taken)
        return response

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        recorder = rclpy.create_node(names.RECORDER_NODE, context=context)
        recorder.create_service(Trigger, "~/status", status)
        bringup = rclpy.create_node("bringup", context=context)
        executor = SingleThreadedExecutor(context=context)
        for node in (recorder, bringup):
            executor.add_node(node)
        started = time.monotonic()
        missing = recording.catch_up(bringup, executor, 10, timeout=1.5)
        waited = time.monotonic() - started
        executor.shutdown()
    finally:
        rclpy.try_shutdown(context=context)
    if not short:
        assert missing == {} and waited < 1.5
        return
    assert missing == {"/piano/observation": (7, 10), "/piano/viz/rays": (0, 10)} and waited >= 1.5
    assert short_bag_line(missing) == (
        "the bag misses messages the recorder did not take: /piano/observation 7 of 10, /piano/viz/rays 0 of "
        "10 (it fell behind the graph; docs/recording.md)")


def test_record_every_of_a_run(tmp_path):
    """--record-every 2: the step-rate topics hold episodes 0 and 2 whole (41 observations each, their
    answers, the viz node's drawings, the MarkerArray of rays by its markers' stamp); the episode
    statistics of all four episodes."""
    out = tmp_path / "run"
    command = _piano("run", "open", "--episodes", "3", "--eval-episodes", "1", "--max-steps", "40",
                     "--record-every", "2", "--no-progress", "--no-pictures", "-o", str(out))
    result = subprocess.run(command, env=_env(), capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-3000:]
    messages = _mcap_messages(out / "bag")
    counts = {topic: len(v) for topic, v in messages.items()}
    for topic in ("/piano/observation", "/piano/command", "/piano/direction", "/piano/corner0/proposal",
                  "/piano/pose", "/piano/footprint", "/piano/viz/rays"):
        assert counts[topic] == 2 * 41, topic
    assert counts["/piano/viz/direction"] == 2 * 40 and counts["/piano/episode_stats"] == 4
    assert sorted({r[0] for r in _records(messages)}) == [0, 2]
    kept = {_stamp(m) for m in messages["/piano/observation"]}
    assert {_stamp(m.markers[0]) for m in messages["/piano/viz/rays"]} == kept
