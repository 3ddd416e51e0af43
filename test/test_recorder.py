"""piano_recorder without a ROS graph: schema text, bag layout, both readers, split, repair, ENOSPC;
piano_interfaces' batch messages cut to some copies and to every N-th episode (batch.py,
episode_filter.py)."""

import errno
import os
import struct
import sys
from pathlib import Path

if sys.prefix not in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
    os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join(
        p for p in (os.environ.get("AMENT_PREFIX_PATH", ""), sys.prefix) if p)

import numpy as np
import pytest
import yaml
from ament_index_python.packages import get_package_share_directory
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from nav_msgs.msg import OccupancyGrid
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan
from visualization_msgs.msg import Marker, MarkerArray

from piano_contract import codec
from piano_interfaces.msg import Command, Direction, Observation, Proposal
from piano_recorder import cli
from piano_recorder.bag import BagError, BagWriter, DiskFullError
from piano_recorder.batch import BatchError, batch_layout
from piano_recorder.episode_filter import EpisodeFilter
from piano_recorder.qos import default_profile, dump_profiles, load_profiles
from piano_recorder.repair import repair_bag
from piano_recorder.schema import leading_sequence_stamp, leading_stamp, message_definition, type_hash
from piano_recorder.stamp import cdr_first_element_stamp_ns, cdr_leading_stamp_ns

QOS = dump_profiles([default_profile()])
LATCHED = dump_profiles([default_profile(durability="transient_local", depth=1)])
TOPICS = {
    "/map": ("nav_msgs/msg/OccupancyGrid", LATCHED),
    "/scan": ("sensor_msgs/msg/LaserScan", QOS),
    "/markers": ("visualization_msgs/msg/MarkerArray", QOS),
    "/clock": ("rosgraph_msgs/msg/Clock", QOS),
}


def msg_file(name: str) -> str:
    package, _, type_name = name.rpartition("/")
    package = package.split("/")[0]
    path = Path(get_package_share_directory(package)) / "msg" / f"{type_name}.msg"
    return path.read_text(encoding="utf-8")


# ---- schema --------------------------------------------------------------------------------------

# rosbag2 (rosbag2_cpp LocalMessageDefinitionSource): each type's dependencies form a sorted set of
# the names as spelled in the .msg (package prepended when missing), expanded depth first, each
# type once. Worked out by hand for MarkerArray on Jazzy's visualization_msgs 5.3:
MARKER_ARRAY_BLOCKS = [
    "visualization_msgs/Marker",
    "builtin_interfaces/Duration",
    "geometry_msgs/Point",
    "geometry_msgs/Pose",
    "geometry_msgs/Quaternion",  # first seen as Pose's "Quaternion orientation"
    "geometry_msgs/Vector3",
    "sensor_msgs/CompressedImage",
    "std_msgs/Header",  # through CompressedImage, before Marker's own std_msgs/ColorRGBA
    "builtin_interfaces/Time",  # through Header
    "std_msgs/ColorRGBA",
    "visualization_msgs/MeshFile",
    "visualization_msgs/UVCoordinate",
]


def test_marker_array_schema_text_is_rosbag2s():
    expected = msg_file("visualization_msgs/MarkerArray")
    for name in MARKER_ARRAY_BLOCKS:
        expected += "\n" + "=" * 80 + "\n" + f"MSG: {name}\n" + msg_file(name)
    assert message_definition("visualization_msgs/msg/MarkerArray") == expected


def test_schema_blocks_cover_the_type_description():
    """The dependency blocks are exactly the referenced types of the rosidl type description."""
    import json
    share = Path(get_package_share_directory("visualization_msgs"))
    description = json.loads((share / "msg" / "MarkerArray.json").read_text())
    referenced = {t["type_name"] for t in description["type_description_msg"]["referenced_type_descriptions"]}
    names = {b.replace("/", "/msg/", 1) for b in MARKER_ARRAY_BLOCKS}
    assert names == referenced
    text = message_definition("visualization_msgs/msg/MarkerArray")
    assert text.count("=" * 80 + "\n") == len(MARKER_ARRAY_BLOCKS)
    assert "# Standard metadata for higher-level stamped data types." in text  # comments kept


def test_simple_types_and_hash():
    assert message_definition("std_msgs/msg/String") == msg_file("std_msgs/String")
    clock = message_definition("rosgraph_msgs/msg/Clock")
    assert clock == msg_file("rosgraph_msgs/Clock") + "\n" + "=" * 80 + "\nMSG: builtin_interfaces/Time\n" + \
        msg_file("builtin_interfaces/Time")
    assert type_hash("visualization_msgs/msg/MarkerArray") == \
        "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf"
    assert type_hash("std_msgs/msg/String").startswith("RIHS01_")
    assert type_hash("nosuch_msgs/msg/Nope") == ""


def test_leading_stamp_from_cdr():
    assert leading_stamp("nav_msgs/msg/OccupancyGrid") and leading_stamp("sensor_msgs/msg/LaserScan")
    assert leading_stamp("rosgraph_msgs/msg/Clock")
    assert not leading_stamp("visualization_msgs/msg/MarkerArray")
    assert not leading_stamp("std_msgs/msg/String")
    scan = LaserScan()
    scan.header.stamp = Time(sec=12, nanosec=345)
    assert cdr_leading_stamp_ns(serialize_message(scan)) == 12_000_000_345
    assert cdr_leading_stamp_ns(serialize_message(Clock(clock=Time(sec=3, nanosec=4)))) == 3_000_000_004
    assert cdr_leading_stamp_ns(b"\x00\x01") is None
    # a MarkerArray: no stamp of its own, its first marker's
    assert leading_sequence_stamp("visualization_msgs/msg/MarkerArray")
    for name in ("nav_msgs/msg/Path", "std_msgs/msg/String", "piano_interfaces/msg/Observation"):
        assert not leading_sequence_stamp(name)
    markers = MarkerArray(markers=[Marker(), Marker()])
    markers.markers[0].header.stamp = Time(sec=4, nanosec=5)
    assert cdr_first_element_stamp_ns(serialize_message(markers)) == 4_000_000_005
    assert cdr_first_element_stamp_ns(serialize_message(MarkerArray())) is None


def test_qos_yaml_round_trip():
    text = dump_profiles([default_profile()])
    assert text.splitlines()[:3] == ["- history: keep_last", "  depth: 10", "  reliability: reliable"]
    assert "    sec: 9223372036\n    nsec: 854775807" in text
    assert load_profiles(text) == [default_profile()]
    assert yaml.safe_load(text)[0]["avoid_ros_namespace_conventions"] is False


# ---- messages ------------------------------------------------------------------------------------

def make_messages(count: int):
    """(topic, msg, log_time_ns) for real messages of four types; stamps are sim time."""
    grid = OccupancyGrid()
    grid.header.frame_id = "map"
    grid.header.stamp = Time(sec=0, nanosec=0)
    grid.info.width, grid.info.height, grid.info.resolution = 4, 2, 10.0
    grid.data = [0, 100, -1, 0, 0, 0, 100, 100]
    out = [("/map", grid, 1_000_000_000)]
    for i in range(count):
        log = 1_000_000_000 + (i + 1) * 10_000_000
        stamp = Time(sec=i // 10, nanosec=(i % 10) * 100_000_000)
        scan = LaserScan()
        scan.header.stamp, scan.header.frame_id = stamp, "map"
        scan.angle_min, scan.angle_max, scan.range_max = -1.0, 1.0, 30.0
        scan.ranges = [float(i % 7), 30.0, 2.5 + i]
        markers = MarkerArray(markers=[
            Marker(id=i, ns="rays", type=Marker.LINE_LIST, points=[Point(x=1.0 * i, y=2.0, z=0.0)]),
            Marker(id=i + 1000, ns="goal", type=Marker.CUBE, text=f"goal {i}")])
        markers.markers[0].header.stamp = stamp
        out += [("/clock", Clock(clock=stamp), log), ("/scan", scan, log + 1), ("/markers", markers, log + 2)]
    return out


def write_bag(folder: Path, messages, **kwargs) -> BagWriter:
    bag = BagWriter(folder, **kwargs)
    for topic, (type_name, qos) in TOPICS.items():
        bag.add_topic(topic, type_name, qos)
    for topic, msg, log in messages:
        stamp = None
        if hasattr(msg, "header"):
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        bag.write(topic, serialize_message(msg), log, stamp)
    return bag


def summary_of(msg) -> tuple:
    """A comparable digest of decoded values, whichever library decoded the message."""
    name = type(msg).__name__.split("__")[-1]
    if name == "OccupancyGrid":
        return (msg.header.frame_id, msg.info.width, msg.info.height, float(msg.info.resolution),
                [int(v) for v in msg.data])
    if name == "LaserScan":
        return (msg.header.stamp.sec, msg.header.stamp.nanosec, [round(float(r), 4) for r in msg.ranges])
    if name == "MarkerArray":
        return tuple((m.id, m.ns, m.type, m.text, [(p.x, p.y) for p in m.points]) for m in msg.markers)
    if name == "Clock":
        return (msg.clock.sec, msg.clock.nanosec)
    raise AssertionError(name)


def read_with_rosbags(folder: Path) -> tuple[dict[str, list], dict[str, int]]:
    got: dict[str, list] = {}
    with AnyReader([folder], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        for connection, _, raw in reader.messages():
            decoded = reader.deserialize(raw, connection.msgtype)
            got.setdefault(connection.topic, []).append(summary_of(decoded))
    return got, counts


def read_with_mcap_ros2(files: list[Path]) -> dict[str, list]:
    got: dict[str, list] = {}
    for path in files:
        for m in read_ros2_messages(str(path)):
            got.setdefault(m.channel.topic, []).append(summary_of(m.ros_msg))
    return got


def expected_of(messages) -> dict[str, list]:
    out: dict[str, list] = {}
    for topic, msg, _ in messages:
        out.setdefault(topic, []).append(summary_of(msg))
    return out


def test_bag_round_trip_with_both_readers(tmp_path):
    folder = tmp_path / "run1"
    messages = make_messages(30)
    bag = write_bag(folder, messages)
    bag.close()
    bag.close()  # idempotent
    mcap_file = folder / "run1_0.mcap"
    assert sorted(p.name for p in folder.iterdir()) == ["metadata.yaml", "run1_0.mcap"]

    info = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap" and info["ros_distro"] == "jazzy"
    assert info["relative_file_paths"] == ["run1_0.mcap"] and info["message_count"] == len(messages)
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    assert info["starting_time"]["nanoseconds_since_epoch"] == 1_000_000_000
    assert info["duration"]["nanoseconds"] == messages[-1][2] - 1_000_000_000
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert counts == {"/map": 1, "/scan": 30, "/markers": 30, "/clock": 30}
    meta = {t["topic_metadata"]["name"]: t["topic_metadata"] for t in info["topics_with_message_count"]}
    assert meta["/map"]["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert meta["/markers"]["type_description_hash"] == type_hash("visualization_msgs/msg/MarkerArray")
    assert info["files"][0]["message_count"] == len(messages)

    with open(mcap_file, "rb") as stream:
        reader = make_reader(stream)
        header, summary = reader.get_header(), reader.get_summary()
        assert header.profile == "ros2" and header.library.startswith("piano_recorder/")
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {t for t, _ in TOPICS.values()}
        assert all(s.encoding == "ros2msg" for s in schemas.values())
        assert schemas["visualization_msgs/msg/MarkerArray"].data.decode() == \
            message_definition("visualization_msgs/msg/MarkerArray")
        for channel in summary.channels.values():
            assert channel.message_encoding == "cdr"
            assert channel.metadata["offered_qos_profiles"] == TOPICS[channel.topic][1]
            assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
        assert all(c.compression == "zstd" for c in summary.chunk_indexes)
        assert summary.statistics.message_count == len(messages)
        assert {r.name for r in reader.iter_metadata()} == {"rosbag2"}
        # publish time = header stamp (sim time) where there is one, else log time
        by_topic = {}
        for _, channel, message in reader.iter_messages():
            by_topic.setdefault(channel.topic, []).append(message)
        assert by_topic["/scan"][12].publish_time == 1_200_000_000
        assert by_topic["/markers"][3].publish_time == by_topic["/markers"][3].log_time

    expected = expected_of(messages)
    got, reader_counts = read_with_rosbags(folder)
    assert got == expected and reader_counts == counts
    assert read_with_mcap_ros2([mcap_file]) == expected


def test_split_by_size_and_duration(tmp_path):
    messages = make_messages(200)
    bag = write_bag(tmp_path / "big", messages, chunk_size=4096, max_bag_size=20_000)
    bag.close()
    info = yaml.safe_load((tmp_path / "big" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    files = info["relative_file_paths"]
    assert len(files) >= 3 and files == [f"big_{i}.mcap" for i in range(len(files))]
    assert sorted(p.name for p in (tmp_path / "big").glob("*.mcap")) == sorted(files)
    assert [f["path"] for f in info["files"]] == files
    assert sum(f["message_count"] for f in info["files"]) == info["message_count"] == len(messages)
    got, _ = read_with_rosbags(tmp_path / "big")
    assert got == expected_of(messages)
    assert read_with_mcap_ros2([tmp_path / "big" / f for f in files]) == expected_of(messages)

    bag = write_bag(tmp_path / "timed", messages, max_bag_duration_ns=500_000_000)
    bag.close()
    info = yaml.safe_load((tmp_path / "timed" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert len(info["files"]) == 5  # receive times 1.0 s .. 3.0 s in 0.5 s files, the last holds 3.0 s
    assert all(f["duration"]["nanoseconds"] < 500_000_000 for f in info["files"])


def test_repair_after_kill(tmp_path):
    """A writer that never closes (SIGKILL), its file cut mid-way: repair keeps every whole chunk."""
    folder = tmp_path / "killed"
    messages = make_messages(300)
    bag = write_bag(folder, messages, chunk_size=8192)
    mcap_file = folder / "killed_0.mcap"
    size = mcap_file.stat().st_size
    os.truncate(mcap_file, size // 2)  # mid-chunk, most likely
    assert not (folder / "metadata.yaml").exists()
    del bag

    report = repair_bag(folder)
    assert report.files[0].rewritten and report.files[0].stopped
    kept = report.message_count
    assert 0 < kept < len(messages)
    expected = expected_of(messages[:kept])  # file order = write order, so a prefix survives
    got, counts = read_with_rosbags(folder)
    assert got == expected
    assert read_with_mcap_ros2([mcap_file]) == expected
    info = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == kept == sum(counts.values())
    listed = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert listed == counts

    again = repair_bag(folder)  # a whole bag is left alone
    assert not again.files[0].rewritten and again.message_count == kept


class FillingDisk:
    """A stream that takes `room` bytes, then fails like a full disk (partial write first)."""

    def __init__(self, path, room):
        self.name = str(path)
        self.file = open(path, "wb", buffering=0)
        self.room = room

    def write(self, data):
        if len(data) > self.room:
            self.file.write(bytes(data[: self.room]))
            self.room = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.room -= len(data)
        return self.file.write(data)

    def tell(self):
        return self.file.tell()

    def flush(self):
        pass

    def close(self):
        self.file.close()


def test_disk_full_stops_with_one_line_and_stays_recoverable(tmp_path):
    folder = tmp_path / "full"
    bag = BagWriter(folder, chunk_size=4096, opener=lambda path: FillingDisk(path, 30_000))
    for topic, (type_name, qos) in TOPICS.items():
        bag.add_topic(topic, type_name, qos)
    messages = make_messages(500)
    written = 0
    with pytest.raises(DiskFullError) as caught:
        for topic, msg, log in messages:
            bag.write(topic, serialize_message(msg), log)
            written += 1
    message = str(caught.value)
    assert "\n" not in message and "disk full" in message and str(folder / "full_0.mcap") in message
    with pytest.raises(BagError):
        bag.write("/clock", serialize_message(Clock()), 5)
    bag.close()
    bag.close()
    report = repair_bag(folder)
    assert 0 < report.message_count <= written + 1  # the failing write may have reached the disk whole
    got, _ = read_with_rosbags(folder)
    assert got == expected_of(messages[: report.message_count])


def test_refuses_non_empty_output(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    with pytest.raises(BagError, match="not an empty folder"):
        BagWriter(tmp_path / "x")


def test_cli_info_and_repair(tmp_path, capsys):
    folder = tmp_path / "c"
    write_bag(folder, make_messages(20), chunk_size=2048)  # never closed
    assert cli.main(["info", str(folder)]) == 0
    assert "no metadata.yaml" in capsys.readouterr().out
    assert cli.main(["repair", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "rewritten" in out and "metadata.yaml" in out
    assert cli.main(["info", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "/markers" in out and "visualization_msgs/msg/MarkerArray" in out
    assert cli.main(["repair", str(tmp_path / "missing")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("bag repair: error:") and "Traceback" not in err


def test_struct_layout_of_cdr_header_assumption():
    """The stamp sits right after the 4-byte encapsulation header in little-endian CDR."""
    data = serialize_message(Clock(clock=Time(sec=7, nanosec=9)))
    assert data[:2] == b"\x00\x01" and struct.unpack_from("<iI", data, 4) == (7, 9)


def test_bag_is_finished_even_when_the_last_take_fails(tmp_path, capsys):
    """close() takes what is still queued; if the middleware refuses, the bag is finished anyway."""
    import rclpy

    from piano_recorder.recorder_node import RecorderNode

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=199)
    try:
        node = RecorderNode(context=context, parameter_overrides=[
            rclpy.parameter.Parameter("output", value=str(tmp_path / "bag")),
            rclpy.parameter.Parameter("topics", value=["/nothing"])])

        def refuse() -> None:
            raise RuntimeError("subscription is invalid")

        node.take = refuse
        node.close()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    assert (tmp_path / "bag" / "metadata.yaml").exists()
    assert "the messages still queued were not taken: subscription is invalid" in capsys.readouterr().err


# ---- piano_interfaces: schema text, both readers --------------------------------------------------

ROOT = Path(__file__).resolve().parents[1]
PIANO_TYPES = ["Observation", "Proposal", "Direction", "Command", "EpisodeStats"]
HEADER_BLOCKS = ["std_msgs/Header", "builtin_interfaces/Time"]  # each piano type's only dependencies


@pytest.mark.parametrize("name", PIANO_TYPES)
def test_piano_interfaces_schema_text_is_the_msg_files(name):
    """rosbag2's text: the type's .msg as written in src/piano_interfaces/msg (comments, blank lines),
    then Header and Time, each after a line of 80 `=` and `MSG: pkg/Type`."""
    import json

    source = (ROOT / "src" / "piano_interfaces" / "msg" / f"{name}.msg").read_text(encoding="utf-8")
    assert msg_file(f"piano_interfaces/{name}") == source  # the installed file, found by the ament index
    expected = source
    for block in HEADER_BLOCKS:
        expected += "\n" + "=" * 80 + "\n" + f"MSG: {block}\n" + msg_file(block)
    text = message_definition(f"piano_interfaces/msg/{name}")
    assert text == expected
    assert text.startswith("# ") and "\n\nstd_msgs/Header header  # stamp" in text
    share = Path(get_package_share_directory("piano_interfaces"))
    description = json.loads((share / "msg" / f"{name}.json").read_text())
    referenced = {t["type_name"] for t in description["type_description_msg"]["referenced_type_descriptions"]}
    assert referenced == {b.replace("/", "/msg/", 1) for b in HEADER_BLOCKS}
    full = f"piano_interfaces/msg/{name}"
    hashes = {h["type_name"]: h["hash_string"] for h in description["type_hashes"]}
    assert type_hash(full) == hashes[full]
    assert leading_stamp(f"piano_interfaces/msg/{name}")
    from rosbags.typesys import get_types_from_msg

    parsed = get_types_from_msg(text.split("\n" + "=" * 80 + "\n")[0], f"piano_interfaces/msg/{name}")
    assert f"piano_interfaces/msg/{name}" in parsed  # rosbags reads the text as it is


def observation(stamp: int, copies, episodes, steps=None, done=False):
    """An Observation of `copies`, each copy's values telling its copy (x = 10 c + step, ...)."""
    copies = np.asarray(copies, dtype=np.int64)
    n = len(copies)
    steps = np.zeros(n, dtype=np.int64) if steps is None else np.asarray(steps, dtype=np.int64)
    zero = np.zeros(n, dtype=bool)
    batch = codec.ObservationBatch(
        stamp=stamp, done=done, copy=copies, episode=np.asarray(episodes, dtype=np.int64), step=steps,
        x=10.0 * copies + steps, y=20.0 + copies, theta=0.01 * copies, collided=copies % 2 == 1, moved=~zero,
        reached=zero, terminated=zero, truncated=zero, learning=copies % 3 == 0, path_length=1.5 * steps,
        collisions=copies + 1,
        ranges=(np.arange(n * 20, dtype=np.float32).reshape(n, 4, 5) + 100 * copies[:, None, None]))
    return codec.ObservationWriter(range_max=30.0).fill(batch)


def answers(stamp: int, copies):
    """The four proposals, the direction and the command answering an observation of `copies`."""
    copies = np.asarray(copies, dtype=np.int64)
    n = len(copies)
    out = {}
    for corner in range(4):
        q = np.arange(4 * n, dtype=np.float64).reshape(n, 4) + 1000 * corner + 10 * copies[:, None]
        out[f"/piano/corner{corner}/proposal"] = codec.ProposalWriter(corner).fill(
            stamp, copies, copies % 2 == 0, q, -q)
    out["/piano/direction"] = codec.DirectionWriter().fill(stamp, copies, 0.1 * copies)
    push = (copies[:, None] + np.arange(4)) % 4
    out["/piano/command"] = codec.CommandWriter(force=2.0).fill(stamp, copies, push, push == 0)
    return out


BATCH_TOPICS = {"/piano/observation": Observation, "/piano/direction": Direction, "/piano/command": Command,
                **{f"/piano/corner{i}/proposal": Proposal for i in range(4)}}
PIANO_TOPICS = {topic: f"piano_interfaces/msg/{cls.__name__}" for topic, cls in BATCH_TOPICS.items()}
PIANO_TOPICS["/piano/episode_stats"] = "piano_interfaces/msg/EpisodeStats"


def step_messages(stamp: int, copies, episodes, log: int, steps=None) -> list[tuple[str, object, int]]:
    out = [("/piano/observation", observation(stamp, copies, episodes, steps), log)]
    out += [(topic, msg, log + 1 + i) for i, (topic, msg) in enumerate(answers(stamp, copies).items())]
    return out


def decode(topic: str, data: bytes):
    """rclpy's deserialization, then the contract's decoder (which checks every length)."""
    from rclpy.serialization import deserialize_message

    msg = deserialize_message(data, BATCH_TOPICS[topic])
    name = type(msg).__name__
    return {"Observation": codec.decode_observation, "Proposal": codec.decode_proposal,
            "Direction": codec.decode_direction, "Command": codec.decode_command}[name](msg)


def batch_fields(batch) -> dict[str, np.ndarray]:
    return {k: getattr(batch, k) for k in batch.__slots__ if isinstance(getattr(batch, k), np.ndarray)}


def rows_of(batch, copies) -> dict[str, np.ndarray]:
    rows = [int(np.flatnonzero(batch.copy == c)[0]) for c in copies]
    return {k: v[rows] for k, v in batch_fields(batch).items()}


def assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert np.array_equal(a[key], b[key]), key


def test_piano_interfaces_bag_with_both_readers(tmp_path):
    """A bag of every piano_interfaces type: schemas as the bag holds them, values decoded by rosbags
    (empty typestore: the bag's schemas only) and mcap_ros2 equal what was serialized."""
    folder = tmp_path / "piano"
    bag = BagWriter(folder)
    for topic, type_name in PIANO_TOPICS.items():
        bag.add_topic(topic, type_name, QOS)
    written = step_messages(10**8, [0, 1, 2], [0, 0, 1], 1000) + step_messages(2 * 10**8, [0], [1], 2000)
    stats = codec.episode_stats_message(codec.EpisodeStatsRecord(3 * 10**8, 2, 7, 41, 3, True, False, 12.5))
    written.append(("/piano/episode_stats", stats, 3000))
    for topic, msg, log in written:
        data = serialize_message(msg)
        bag.write(topic, data, log, cdr_leading_stamp_ns(data))
    bag.close()
    with open(folder / "piano_0.mcap", "rb") as stream:
        summary = make_reader(stream).get_summary()
    schemas = {s.name: s.data.decode() for s in summary.schemas.values()}
    assert schemas == {t: message_definition(t) for t in PIANO_TOPICS.values()}

    got_rosbags = {}
    with AnyReader([folder], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        for connection, _, raw in reader.messages():
            got_rosbags.setdefault(connection.topic, []).append(reader.deserialize(raw, connection.msgtype))
    got_mcap = {}
    for m in read_ros2_messages(str(folder / "piano_0.mcap")):
        got_mcap.setdefault(m.channel.topic, []).append(m.ros_msg)
    for got in (got_rosbags, got_mcap):
        counts = {t: len(v) for t, v in got.items()}
        assert counts == {t: 2 for t in BATCH_TOPICS} | {"/piano/episode_stats": 1}
        obs = got["/piano/observation"][0]
        assert list(obs.copy) == [0, 1, 2] and list(obs.episode) == [0, 0, 1]
        assert list(obs.x) == [0.0, 10.0, 20.0] and list(obs.collided) == [0, 1, 0]
        assert [float(r) for r in obs.ranges[20:22]] == [120.0, 121.0] and obs.range_max == 30.0
        assert obs.header.stamp.nanosec == 10**8 and obs.header.frame_id == "map" and not obs.done
        command = got["/piano/command"][1]
        assert list(command.copy) == [0] and list(command.push) == [0, 1, 2, 3] and command.force == 2.0
        proposal = got["/piano/corner3/proposal"][0]
        assert proposal.corner == 3 and proposal.header.frame_id == "piano/corner3"
        assert [float(q) for q in proposal.q_near[4:8]] == [-3014.0, -3015.0, -3016.0, -3017.0]
        direction = got["/piano/direction"][0]
        assert [round(float(d), 6) for d in direction.direction] == [0.0, 0.1, 0.2]
        ep = got["/piano/episode_stats"][0]
        assert (ep.copy, ep.episode, ep.steps, ep.collisions, bool(ep.reached), bool(ep.learning),
                ep.path_length) == (2, 7, 41, 3, True, False, 12.5)


# ---- batches cut to some copies, every N-th episode ---------------------------------------------------

def make_filter(copies, every=1, **kwargs) -> EpisodeFilter:
    flt = EpisodeFilter(every, ["/piano/map", "/piano/episode_stats", "/clock"], copies=copies, **kwargs)
    for topic, type_name in PIANO_TOPICS.items():
        flt.add_topic(topic, batch_layout(type_name))
    for topic in ("/piano/pose", "/piano/viz/rays", "/clock", "/piano/map"):  # no copies
        flt.add_topic(topic, None)
    return flt


def offer_all(flt: EpisodeFilter, messages) -> list[tuple[str, bytes, int, int | None]]:
    out = []
    for topic, msg, log in messages:
        data = msg if isinstance(msg, bytes) else serialize_message(msg)
        out += flt.offer((topic, data, log, cdr_leading_stamp_ns(data)))
    return out


def test_batch_layout_reads_and_cuts_every_type():
    for name in ("Observation", "Proposal", "Direction", "Command"):
        assert batch_layout(f"piano_interfaces/msg/{name}") is not None, name
    assert batch_layout("piano_interfaces/msg/EpisodeStats") is None  # one copy, a scalar `copy`
    assert batch_layout("sensor_msgs/msg/JointState") is None
    layout = batch_layout("piano_interfaces/msg/Observation")
    assert [f.name for f in layout.head] == ["header", "done"]
    data = serialize_message(observation(5, [0, 3, 7, 9], [1, 2, 3, 4], steps=[4, 5, 6, 7]))
    batch = layout.read(data)
    assert list(batch.copy) == [0, 3, 7, 9] and list(batch.values("episode")) == [1, 2, 3, 4]
    assert batch.values("ranges").shape == (4, 20) and list(layout.copies(data)) == [0, 3, 7, 9]
    assert batch.select([0, 1, 2, 3]) is data  # all kept: the message as received
    full = decode("/piano/observation", data)
    for rows in ([0], [3], [1, 2], [0, 2], [0, 1, 3], [0, 3]):  # one run of copies, or several
        cut = decode("/piano/observation", batch.select(rows))
        assert_same(batch_fields(cut), rows_of(full, full.copy[rows]))
        assert (cut.stamp, cut.done, cut.range_max) == (5, False, 30.0)
    with pytest.raises(ValueError):
        batch.select([])


def test_copies_cut_a_three_copy_batch():
    """copies [0, 2] of a batch of 0, 1, 2: every batch topic keeps those copies' slices, decoded
    equal to the original's; a batch of copy 1 alone is not written; one of chosen copies only is
    written as received; topics without copies are left alone."""
    flt = make_filter([2, 0])
    messages = step_messages(10**8, [0, 1, 2], [0, 0, 0], 100)
    out = offer_all(flt, messages)
    assert [m[0] for m in out] == [m[0] for m in messages]
    for (topic, msg, log), (out_topic, data, out_log, published) in zip(messages, out, strict=True):
        assert (out_topic, out_log, published) == (topic, log, 10**8)
        full = decode(topic, serialize_message(msg))
        cut = decode(topic, data)
        assert list(cut.copy) == [0, 2]
        assert_same(batch_fields(cut), rows_of(full, [0, 2]))
        assert cut.stamp == 10**8
        if topic == "/piano/command":
            assert cut.force == 2.0
        if topic.endswith("/proposal"):
            assert cut.corner == int(topic[len("/piano/corner")])
    assert flt.sliced == 7 and flt.dropped == 0

    assert offer_all(flt, step_messages(2 * 10**8, [1], [0], 200)) == []  # no chosen copy: nothing
    assert flt.dropped == 7
    only = step_messages(3 * 10**8, [0], [0], 300)
    out = offer_all(flt, only)
    assert [data for _, data, _, _ in out] == [serialize_message(m) for _, m, _ in only]  # unchanged bytes
    plain = [("/piano/pose", _pose_bytes(10**8), 400), ("/clock", serialize_message(Clock()), 401)]
    assert [m[1] for m in offer_all(flt, plain)] == [m[1] for m in plain]
    stats = codec.episode_stats_message(codec.EpisodeStatsRecord(10**8, 1, 0, 9, 0, False, True, 3.0))
    assert len(offer_all(flt, [("/piano/episode_stats", stats, 500)])) == 1  # not a batch: whole

    every = make_filter(None)
    assert not every.active and make_filter([0]).active


def test_record_every_with_copies():
    """record_every 2, copies [0, 1] of 0, 1, 2: each copy's slice is kept while that copy's episode is
    even. Answers take their Observation's episodes (waiting for it when they come first); the viz
    node's topics follow the lead copy (0); /clock is whole."""
    flt = make_filter([0, 1], every=2)
    t = [k * 10**8 for k in range(6)]
    episodes = {0: [0, 1, 2], 1: [1, 1, 2], 2: [1, 2, 3], 3: [2, 3, 3], 4: [3, 3, 4]}  # copies 0, 1, 2
    written = []
    for k, ep in episodes.items():
        messages = step_messages(t[k], [0, 1, 2], ep, 1000 * k)
        pose = ("/piano/pose", _pose_bytes(t[k]), 1000 * k + 9)
        if k % 2:  # the answers and the pose come before their observation
            messages = messages[1:] + [pose, messages[0]]
        else:
            messages = messages + [pose]
        written += offer_all(flt, messages)
    written += offer_all(flt, [("/clock", Clock(clock=Time(sec=0, nanosec=t[1])), 9000)])
    # a MarkerArray (publish time = receive time) goes by the stamp given, its first marker's
    rays = serialize_message(MarkerArray(markers=[Marker()]))
    assert flt.offer(("/piano/viz/rays", rays, 9001, None), t[3]) == [("/piano/viz/rays", rays, 9001, None)]
    assert flt.offer(("/piano/viz/rays", rays, 9002, None), t[2]) == []  # copy 0 in episode 1 at t_2
    assert flt.waiting == 0
    kept = {}  # (topic, stamp) -> copies written
    for topic, data, _, stamp in written:
        if topic in BATCH_TOPICS:
            kept[topic, stamp] = list(decode(topic, data).copy)
        else:
            kept[topic, stamp] = "whole"
    expected_copies = {0: [0], 1: [], 2: [1], 3: [0], 4: []}  # chosen copies (0, 1) with an even episode
    for k, copies in expected_copies.items():
        for topic in BATCH_TOPICS:
            assert kept.get((topic, t[k]), []) == copies, (topic, k)
        assert ((("/piano/pose", t[k]) in kept) == (episodes[k][0] % 2 == 0)), k  # lead copy 0's episode
    assert kept[("/clock", t[1])] == "whole"
    assert flt.dropped == 2 * 7 + 3 + 1  # steps 1 and 4: nothing of the batches; no pose at 1, 2, 4; rays

    # an answer whose observation never comes goes, at expiry, with each copy's current episode; an
    # observation older than it does not decide it
    t6 = 6 * 10**8
    assert offer_all(flt, [("/piano/command", answers(t6, [0, 1, 2])["/piano/command"], 7000)]) == []
    assert flt.waiting == 1
    fifth = offer_all(flt, [("/piano/observation", observation(t[5], [0, 1, 2], [4, 5, 5]), 7001)])
    assert [list(decode(topic, data).copy) for topic, data, _, _ in fifth] == [[0]]
    assert flt.waiting == 1 and flt.expire(7000 + 10**9, 2 * 10**9) == []  # not yet 2 s old
    (expired,) = flt.expire(7000 + 3 * 10**9, 2 * 10**9)
    assert expired[0] == "/piano/command" and list(decode("/piano/command", expired[1]).copy) == [0]
    assert flt.waiting == 0


def _pose_bytes(stamp: int) -> bytes:
    from geometry_msgs.msg import PoseStamped

    msg = PoseStamped()
    msg.header.stamp = Time(sec=stamp // 10**9, nanosec=stamp % 10**9)
    return serialize_message(msg)


def test_unreadable_batches_are_recorded_whole():
    """A batch that cannot be cut (cut short, per-copy arrays not matching `copy`, not plain CDR,
    copies not ascending or none) is written as received and counted; it teaches record_every nothing."""
    import array

    good = serialize_message(observation(10**8, [0, 1, 2], [0, 1, 1]))
    wrong_ranges = observation(10**8, [0, 1, 2], [0, 1, 1])
    wrong_ranges.ranges = array.array("f", [1.0] * 59)
    unsorted = observation(10**8, [2, 0, 1], [0, 1, 1])
    empty = Direction()
    bad = {
        "cut short": good[: len(good) // 2],
        "a multiple": serialize_message(wrong_ranges),
        "plain CDR": good[:1] + b"\x07" + good[2:],
        "ascending": serialize_message(unsorted),
        "copy is empty": serialize_message(empty),
    }
    layouts = {"/piano/direction": batch_layout("piano_interfaces/msg/Direction")}
    for reason, data in bad.items():
        topic = "/piano/direction" if reason == "copy is empty" else "/piano/observation"
        with pytest.raises(BatchError, match=reason):
            (layouts.get(topic) or batch_layout("piano_interfaces/msg/Observation")).read(data)
        for every in (1, 2):
            flt = make_filter([0], every=every)
            out = flt.offer((topic, data, 5, 10**8))
            assert out == [(topic, data, 5, 10**8)], reason
            assert flt.unreadable == 1 and reason in flt.last_error and topic in flt.last_error
    # the unreadable observation left each copy's episode unknown: its command is kept (current: kept)
    flt = make_filter([0, 1], every=2)
    flt.offer(("/piano/observation", bad["a multiple"], 5, 10**8))
    command = serialize_message(answers(10**8, [0, 1, 2])["/piano/command"])
    assert flt.offer(("/piano/command", command, 6, 10**8)) == []  # waits for a readable observation
    (out,) = flt.expire(0, -1)
    assert list(decode("/piano/command", out[1]).copy) == [0, 1]


def test_copies_parameter():
    from piano_recorder.recorder_node import parse_copies

    assert parse_copies([0]) == [0] and parse_copies([3, 1]) == [1, 3] and parse_copies([-1]) is None
    for bad in ([], [0, 0], [-2], [70000], [0, -1]):
        with pytest.raises(ValueError, match="copies"):
            parse_copies(bad)
    with pytest.raises(ValueError, match="copy indices"):
        EpisodeFilter(1, [], copies=[])


def test_repair_after_cut_of_a_cut_down_bag(tmp_path):
    """Batches cut to copies [1] through the filter into a bag that is never closed, its file cut in the
    middle: repair keeps a prefix, every message of it decodes to copy 1's slice."""
    folder = tmp_path / "killed"
    bag = BagWriter(folder, chunk_size=4096)
    for topic, type_name in PIANO_TOPICS.items():
        bag.add_topic(topic, type_name, QOS)
    flt = make_filter([1])
    sent = []
    for k in range(300):
        messages = step_messages(k * 10**8, [0, 1, 2], [k // 100] * 3, 10**9 + 10**6 * k, steps=[k % 100] * 3)
        for topic, data, log, stamp in offer_all(flt, messages):
            bag.write(topic, data, log, stamp)
            sent.append((topic, data))
    size = (folder / "killed_0.mcap").stat().st_size
    os.truncate(folder / "killed_0.mcap", size // 2)
    del bag
    report = repair_bag(folder)
    kept = report.message_count
    assert report.files[0].rewritten and 0 < kept < len(sent)
    with open(folder / "killed_0.mcap", "rb") as stream:
        got = [(channel.topic, message.data) for _, channel, message in make_reader(stream).iter_messages()]
    assert got == sent[:kept]
    for topic, data in got:
        assert list(decode(topic, data).copy) == [1]
    with AnyReader([folder], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        observations = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()
                        if c.topic == "/piano/observation"]
    assert [int(o.step[0]) for o in observations] == [k % 100 for k in range(len(observations))]
    assert all(list(o.copy) == [1] and float(o.x[0]) == 10.0 + (k % 100) for k, o in enumerate(observations))
