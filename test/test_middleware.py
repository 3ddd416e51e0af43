"""The graph's Fast DDS profile: the rule that puts it in a run's environment, and that Fast DDS
reads the shipped file without complaint (a broken copy shows the check can fail)."""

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


def test_the_shipped_profile_sets_the_writers_timing_only():
    root = ET.parse(middleware.profile_path()).getroot()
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
