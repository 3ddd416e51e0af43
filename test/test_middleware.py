"""The graph's Fast DDS profile: the rule that puts it in a run's environment, that Fast DDS
reads the shipped file without complaint (a broken copy shows the check can fail), and that a
keep_all reader that falls behind holds more than Fast DDS's default 5,000 samples with it."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

from piano_bringup import launcher
from piano_contract import middleware
from piano_contract.middleware import PROFILE_ENV

NS = "{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}"

# A node with a reliable publisher and a reliable subscription: the data_writer profile applies.
PUBLISHER = """
import rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node("profile_check")
node.create_publisher(String, "/profile_check", 10)
node.create_subscription(String, "/profile_check", lambda m: None, 10)
node.destroy_node()
rclpy.shutdown()
print("ok")
"""


def test_a_run_gets_the_shipped_profile_unless_the_user_set_one(tmp_path):
    shipped = str(middleware.profile_path())
    assert launcher.ros_environment({"PATH": "/bin"})[PROFILE_ENV] == shipped
    own = tmp_path / "mine.xml"
    own.write_text(middleware.profile_path().read_text())
    own = str(own)
    assert launcher.ros_environment({PROFILE_ENV: own})[PROFILE_ENV] == own
    assert PROFILE_ENV not in launcher.ros_environment({PROFILE_ENV: ""})  # empty: Fast DDS defaults


def test_a_profile_that_is_not_there_is_refused_with_its_name(tmp_path, monkeypatch):
    missing = tmp_path / "nowhere.xml"
    with pytest.raises(middleware.ProfileError, match=f"{PROFILE_ENV}={missing}: no such file"):
        middleware.with_profile({PROFILE_ENV: str(missing)})
    # the shipped one missing from the install: named, with what to do
    import ament_index_python.packages as packages

    monkeypatch.setattr(packages, "get_package_share_directory", lambda _name: str(tmp_path))
    with pytest.raises(middleware.ProfileError, match="fastdds_profile.xml is missing: rebuild"):
        middleware.with_profile({})


def test_piano_run_refuses_a_missing_profile_in_one_line(tmp_path):
    from piano_bringup.launcher import executable_path

    env = {**launcher.ros_environment(), PROFILE_ENV: str(tmp_path / "nowhere.xml")}
    done = subprocess.run([str(executable_path("piano_bringup", "piano")), "run", "open", "--episodes", "1",
                           "--no-record", "-o", str(tmp_path / "run")], env=env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode != 0
    errors = [line for line in done.stderr.splitlines() if "nowhere.xml" in line]
    assert len(errors) == 1 and "no such file" in errors[0], done.stderr[-2000:]
    assert "Traceback" not in done.stderr


def test_the_shipped_profile_sets_the_writers_timing_and_the_readers_size_only():
    root = ET.parse(middleware.profile_path()).getroot()
    readers = root.findall(f"{NS}data_reader")
    assert [r.get("is_default_profile") for r in readers] == ["true"]
    limits = readers[0].find(f"{NS}topic/{NS}resourceLimitsQos")
    assert int(limits.findtext(f"{NS}max_samples")) == 20000
    assert sorted(child.tag.removeprefix(NS) for child in readers[0]) == ["topic"]
    writers = root.findall(f"{NS}data_writer")
    assert [w.get("is_default_profile") for w in writers] == ["true"]
    times = writers[0].find(f"{NS}times")
    assert sorted(child.tag.removeprefix(NS) for child in times) == ["heartbeatPeriod",
                                                                     "nackSupressionDuration"]
    for name in ("nackSupressionDuration", "heartbeatPeriod"):
        duration = times.find(f"{NS}{name}")
        seconds = int(duration.findtext(f"{NS}sec")) + int(duration.findtext(f"{NS}nanosec")) * 1e-9
        assert seconds == pytest.approx(0.1), name
    # nothing of the contract's QoS: those come from the nodes' code
    assert writers[0].find(f"{NS}qos") is None and writers[0].find(f"{NS}topic") is None


def _run_with_profile(path) -> subprocess.CompletedProcess:
    env = {**launcher.ros_environment(), PROFILE_ENV: str(path)}
    return subprocess.run([sys.executable, "-c", PUBLISHER], env=env, capture_output=True, text=True,
                          timeout=60)


def test_fast_dds_reads_the_shipped_profile_without_error(tmp_path):
    done = _run_with_profile(middleware.profile_path())
    output = done.stdout + done.stderr  # Fast DDS logs its errors to stdout
    assert done.returncode == 0 and output.strip() == "ok", output[-2000:]

    broken = tmp_path / "broken.xml"
    broken.write_text(middleware.profile_path().read_text().replace("<nanosec>", "<nanosecs>", 1))
    done = _run_with_profile(broken)
    assert "XMLPARSER" in done.stdout + done.stderr, "a malformed profile should be reported by Fast DDS"


# A keep_all reader that takes nothing while 7,000 samples are published (reliable, keep_last 1000 as
# the graph's writers), then takes what it holds.
BEHIND = """
import time
import rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import UInt32
rclpy.init()
node = rclpy.create_node("behind_check")
writer = node.create_publisher(UInt32, "/behind_check", QoSProfile(depth=1000,
                               reliability=ReliabilityPolicy.RELIABLE))
reader = node.create_subscription(UInt32, "/behind_check", lambda m: None, QoSProfile(
    history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE))
while writer.get_subscription_count() < 1:
    time.sleep(0.01)
for i in range(7000):
    writer.publish(UInt32(data=i))
time.sleep(1.0)
got = []
while (taken := reader.handle.take_message(UInt32, False)) is not None:
    got.append(taken[0].data)
print(len(got), got == list(range(7000)))
"""


def test_a_reader_that_falls_behind_keeps_every_sample_with_the_profile(tmp_path):
    """With the shipped profile a keep_all reader holds all 7,000 (the recorder's, the bringup's, the
    viz node's: none loses what it has not taken yet); with Fast DDS's defaults it refuses past 5,000
    and the writer drops what it refused (so the check can fail)."""
    env = launcher.ros_environment()
    with_profile = {**env, PROFILE_ENV: str(middleware.profile_path())}
    shipped = subprocess.run([sys.executable, "-c", BEHIND], env=with_profile, capture_output=True, text=True,
                             timeout=60)
    assert shipped.stdout.split() == ["7000", "True"], shipped.stdout + shipped.stderr[-2000:]
    defaults = {k: v for k, v in env.items() if k != PROFILE_ENV}
    plain = subprocess.run([sys.executable, "-c", BEHIND], env=defaults, capture_output=True, text=True,
                           timeout=60)
    count, whole = plain.stdout.split()
    assert int(count) < 7000 and whole == "False", plain.stdout + plain.stderr[-2000:]
