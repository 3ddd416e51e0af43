"""piano_contract.codec: round trips of every contract message and rejection of malformed ones."""

import math

import numpy as np
import pytest

pytest.importorskip("rclpy")
from sensor_msgs.msg import JointState  # noqa: E402

from piano_contract import codec, names  # noqa: E402


def test_stamps_are_exact_multiples_of_the_period():
    period = codec.period_ns(0.1)
    assert period == 100_000_000
    w = codec.StepRecordWriter()
    for k in (0, 1, 7, 123_456_789):
        msg = w.fill(k * period, 0, 0, 0.0, 0.0, 0.0, 0, 0, 0, 0, 0, 1, 0, 0.0, 0)
        assert codec.stamp_ns(msg.header.stamp) == k * period


def test_step_record_round_trip():
    msg = codec.StepRecordWriter().fill(5 * 10**8, 3, 17, 101.5, -2.25, 0.3, True, False, False, False, True,
                                        True, True, 40.0, 2)
    assert list(msg.name) == list(names.STEP_FIELDS) and len(msg.position) == len(names.STEP_FIELDS)
    r = codec.decode_step(msg)
    assert (r.stamp, r.episode, r.step, r.x, r.y, r.theta) == (5 * 10**8, 3, 17, 101.5, -2.25, 0.3)
    assert (r.collided, r.moved, r.reached, r.terminated, r.truncated, r.learning, r.done) == (
        True, False, False, False, True, True, True)
    assert (r.path_length, r.collisions, r.final) == (40.0, 2, True)
    assert r.values() == list(msg.position)


@pytest.mark.parametrize("field, value", [("x", math.nan), ("theta", math.inf), ("moved", 0.5),
                                          ("episode", -1.0), ("step", 2.5)])
def test_step_record_rejects_bad_values(field, value):
    msg = codec.StepRecordWriter().fill(0, 0, 0, 1.0, 2.0, 0.0, 0, 0, 0, 0, 0, 1, 0, 0.0, 0)
    msg.position[names.STEP_FIELDS.index(field)] = value
    with pytest.raises(codec.CodecError):
        codec.decode_step(msg)


def test_step_record_rejects_wrong_names_and_lengths():
    msg = codec.StepRecordWriter().fill(0, 0, 0, 1.0, 2.0, 0.0, 0, 0, 0, 0, 0, 1, 0, 0.0, 0)
    bad = JointState(name=list(msg.name)[:-1], position=list(msg.position)[:-1])
    with pytest.raises(codec.CodecError, match="names"):
        codec.decode_step(bad)
    bad = JointState(name=list(msg.name), position=list(msg.position)[:-1])
    with pytest.raises(codec.CodecError, match="13 values"):
        codec.decode_step(bad)
    bad = JointState(name=["what", *list(msg.name)[1:]], position=list(msg.position))
    with pytest.raises(codec.CodecError):
        codec.decode_step(bad)


def test_bit_proposal_command_round_trips():
    assert codec.decode_bit(codec.bit_writer(2).fill(300, (1.0,))) == (300, 1)
    msg = codec.proposal_writer(1).fill(7, np.array([2.0, 1.5, -0.25, 3.0]))
    ns, q = codec.decode_proposal(msg)
    assert ns == 7 and q.tolist() == [2.0, 1.5, -0.25, 3.0] and msg.header.frame_id == "piano/corner1"
    msg = codec.CommandWriter(force=2.0).fill(9, (0, 1, 2, 3))
    assert codec.decode_command(msg) == (9, (0, 1, 2, 3))
    assert list(msg.velocity) == list(codec.PUSH_ANGLES) and list(msg.effort) == [2.0] * 4


@pytest.mark.parametrize("build", [
    lambda: JointState(name=list(names.BIT_FIELDS), position=[0.5]),
    lambda: JointState(name=list(names.BIT_FIELDS), position=[1.0, 0.0]),
    lambda: JointState(name=["near"], position=[1.0]),
])
def test_bad_bits_rejected(build):
    with pytest.raises(codec.CodecError):
        codec.decode_bit(build())


@pytest.mark.parametrize("position", [[0.0, 1.0, 2.0], [0.0, 1.0, 2.0, 4.0], [0.0, 1.0, 2.0, 1.5],
                                      [0.0, math.nan, 2.0, 1.0]])
def test_bad_commands_rejected(position):
    with pytest.raises(codec.CodecError):
        codec.decode_command(JointState(name=list(names.COMMAND_FIELDS), position=position))


def test_bad_proposals_rejected():
    for position in ([1.0, 2.0, 3.0], [1.0, 2.0, math.inf, 0.0]):
        with pytest.raises(codec.CodecError):
            codec.decode_proposal(JointState(name=list(names.PROPOSAL_FIELDS), position=position))


def test_scan_round_trip_keeps_float32_and_inf():
    ranges = np.array([0.5, np.inf, 29.999, 3.0, 12.25], dtype=np.float32)
    msg = codec.ScanWriter(3).fill(11, ranges)
    assert msg.header.frame_id == "piano/corner3" and msg.range_max == 30.0
    ns, got = codec.decode_scan(msg)
    assert ns == 11 and got.dtype == np.float32
    np.testing.assert_array_equal(got, ranges)
    for bad in ([1.0, 2.0], [1.0, math.nan, 2.0, 3.0, 4.0], [1.0, -1.0, 2.0, 3.0, 4.0]):
        msg.ranges = bad
        with pytest.raises(codec.CodecError):
            codec.decode_scan(msg)


def test_yaw_round_trip_exact_for_the_eight_directions():
    w = codec.PoseWriter()
    for k in range(8):
        yaw = float(np.arange(8)[k] * (math.pi / 4))
        ns, x, y, got = codec.decode_pose(w.fill(4, 1.5, -2.0, yaw))
        assert (ns, x, y) == (4, 1.5, -2.0) and got == yaw
    got = codec.decode_pose(w.fill(4, 0.0, 0.0, 0.123456))[3]
    assert got == pytest.approx(0.123456, abs=1e-15)
    with pytest.raises(codec.CodecError):
        codec.quaternion_to_yaw(0.0, 0.0, 0.5, 0.5)  # not a unit quaternion
    with pytest.raises(codec.CodecError):
        codec.quaternion_to_yaw(0.0, 0.0, math.nan, 1.0)


def test_map_and_footprint():
    from piano_sim.world import load

    world = load("open").map
    msg = codec.map_message(world)
    assert (msg.info.width, msg.info.height) == (world.cols, world.rows)
    np.testing.assert_array_equal(np.array(msg.data, dtype=np.int8).reshape(world.rows, world.cols),
                                  world.occupancy_values())
    extent = (world.origin_x, world.origin_y, world.width, world.height, world.resolution)
    assert codec.map_extent(msg) == extent
    corners = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0], [7.0, 8.0]])
    poly = codec.FootprintWriter().fill(3, corners)
    assert [(p.x, p.y) for p in poly.polygon.points] == [tuple(c) for c in corners.tolist()]


def test_rejects_counter():
    r = codec.Rejects()
    assert r.add("/a") == 1 and r.add("/a") == 2 and r.add("/b") == 1 and r.total == 3


def test_rejects_log_the_reason_with_the_count_throttled():
    said = []

    class Logger:
        def warning(self, message, **kwargs):
            said.append((message, kwargs))

    r = codec.Rejects(Logger())
    r.reject("/piano/step", "3 names, expected 14")
    r.reject("/piano/step", "stamp 0.5 s is not after the last record's")
    assert r.by_topic["/piano/step"] == 2
    expected = "dropped a message on /piano/step (2 so far): stamp 0.5 s is not after the last record's"
    assert said[1] == (expected, {"throttle_duration_sec": 5.0})
    codec.Rejects().reject("/x", "no logger: only counted")  # must not raise
