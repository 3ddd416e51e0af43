"""piano_recorder without a ROS graph: schema text, bag layout, both readers, split, repair, ENOSPC."""

import errno
import os
import struct
import sys
from pathlib import Path

if sys.prefix not in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
    os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join(
        p for p in (os.environ.get("AMENT_PREFIX_PATH", ""), sys.prefix) if p)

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

from piano_recorder import cli
from piano_recorder.bag import BagError, BagWriter, DiskFullError
from piano_recorder.qos import default_profile, dump_profiles, load_profiles
from piano_recorder.repair import repair_bag
from piano_recorder.schema import leading_stamp, message_definition, type_hash
from piano_recorder.stamp import cdr_leading_stamp_ns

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
