"""piano_contract.codec: round trips of every contract message through rclpy's serialization (the bytes
a subscriber gets), and the decoders' rejection of malformed ones: batch sizes, array lengths, values."""

import math

import numpy as np
import pytest

pytest.importorskip("rclpy")
from nav_msgs.msg import OccupancyGrid  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from piano_contract import codec, names  # noqa: E402
from piano_contract.encoding import SENSOR_RANGE  # noqa: E402
from piano_interfaces.msg import Command, Direction, EpisodeStats, Observation, Proposal  # noqa: E402

PER_COPY = ("episode", "step", "x", "y", "theta", "collided", "moved", "reached", "terminated", "truncated",
            "learning", "path_length", "collisions")
FLAGS = ("collided", "moved", "reached", "terminated", "truncated", "learning")


def wire(msg):
    """The message as a subscriber receives it: serialized by rclpy and read back."""
    return deserialize_message(serialize_message(msg), type(msg))


def observation_batch(copy=(0, 2, 5), stamp=7 * 10**8, done=False, seed=0) -> codec.ObservationBatch:
    rng = np.random.default_rng(seed)
    copy = np.asarray(copy, dtype=np.int64)
    n = len(copy)

    def flags():
        return rng.random(n) < 0.5

    ranges = rng.uniform(0.0, SENSOR_RANGE, (n, 4, 5)).astype(np.float32)
    ranges[rng.random((n, 4, 5)) < 0.3] = np.inf
    return codec.ObservationBatch(
        stamp, done, copy, rng.integers(0, 2**32, n), rng.integers(0, 2**32, n), rng.normal(100, 50, n),
        rng.normal(100, 50, n), rng.uniform(-math.pi, math.pi, n), *(flags() for _ in FLAGS),
        rng.uniform(0, 1e4, n), rng.integers(0, 2**32, n), ranges)


def observation_message(n=2, **kw) -> Observation:
    batch = observation_batch(copy=tuple(range(n)), **kw)
    return wire(codec.ObservationWriter().fill(batch))


def proposal_message(n=2, corner=1) -> Proposal:
    rng = np.random.default_rng(1)
    return wire(codec.ProposalWriter(corner).fill(0, np.arange(n), rng.random(n) < 0.5, rng.random((n, 4)),
                                                  rng.random((n, 4))))


def command_message(n=2) -> Command:
    return wire(codec.CommandWriter(1.5).fill(0, np.arange(n), np.tile([0, 1, 2, 3], (n, 1)),
                                              np.zeros((n, 4), dtype=bool)))


# -- round trips -----------------------------------------------------------------------------------
def test_stamps_are_exact_multiples_of_the_period():
    period = codec.period_ns(0.1)
    assert period == 100_000_000
    writer = codec.ObservationWriter()
    for k in (0, 1, 7, 123_456_789):
        batch = observation_batch(stamp=k * period)
        assert codec.decode_observation(wire(writer.fill(batch))).stamp == k * period
    for writer, fill in ((codec.DirectionWriter(), lambda w, ns: w.fill(ns, np.arange(1), np.zeros(1))),
                         (codec.CommandWriter(), lambda w, ns: w.fill(ns, np.arange(1), np.zeros((1, 4)),
                                                                     np.zeros((1, 4))))):
        assert codec.stamp_ns(wire(fill(writer, 123_456_789 * period)).header.stamp) == 123_456_789 * period


@pytest.mark.parametrize("copy", [(0,), (0, 2, 5), (3,), tuple(range(64)), (0, codec.MAX_COPIES)])
def test_observation_round_trip(copy):
    batch = observation_batch(copy=copy, done=len(copy) == 3, seed=len(copy))
    msg = wire(codec.ObservationWriter(range_max=25.0).fill(batch))
    assert msg.header.frame_id == names.MAP_FRAME and msg.range_max == 25.0
    got = codec.decode_observation(msg)
    assert (got.stamp, got.done, got.range_max, len(got)) == (batch.stamp, batch.done, 25.0, len(copy))
    for field in ("copy", *PER_COPY):
        mine, theirs = getattr(got, field), getattr(batch, field)
        np.testing.assert_array_equal(mine, theirs, err_msg=field)
        assert mine.dtype == (bool if field in FLAGS else np.float64 if field in (
            "x", "y", "theta", "path_length") else np.int64), field
    assert got.ranges.dtype == np.float32 and got.ranges.shape == (len(copy), 4, 5)
    np.testing.assert_array_equal(got.ranges, batch.ranges)  # inf kept, float32 bit for bit
    np.testing.assert_array_equal(got.final, batch.terminated | batch.truncated)


def test_writers_refill_one_message_with_batches_of_any_size():
    writer = codec.ObservationWriter()
    first = writer.fill(observation_batch(copy=(0, 1, 2)))
    second = writer.fill(observation_batch(copy=(4,), seed=3))
    assert first is second and len(second.copy) == 1 and len(second.ranges) == 20
    assert codec.decode_observation(wire(second)).copy.tolist() == [4]
    commands = codec.CommandWriter()
    commands.fill(0, np.arange(3), np.zeros((3, 4)), np.zeros((3, 4)))
    msg = commands.fill(1, np.array([2]), np.array([[3, 2, 1, 0]]), np.array([[1, 0, 0, 1]]))
    assert codec.decode_command(wire(msg)).push.tolist() == [[3, 2, 1, 0]]


def test_proposal_round_trip_and_rows():
    rng = np.random.default_rng(4)
    copy, near = np.array([1, 3, 4]), np.array([True, False, True])
    clear_q, near_q = rng.normal(size=(3, 4)), rng.normal(size=(3, 4))
    msg = wire(codec.ProposalWriter(2).fill(9 * 10**8, copy, near, clear_q, near_q))
    assert msg.header.frame_id == "piano/corner2" and msg.corner == 2
    got = codec.decode_proposal(msg)
    assert (got.stamp, got.corner) == (9 * 10**8, 2)
    np.testing.assert_array_equal(got.copy, copy)
    np.testing.assert_array_equal(got.obstacle_near, near)
    np.testing.assert_array_equal(got.q_clear, clear_q)
    np.testing.assert_array_equal(got.q_near, near_q)
    rows = got.rows(np.array([0, 1, 1]))  # the row of the state each copy is in, by the peers' bit
    np.testing.assert_array_equal(rows, np.stack([clear_q[0], near_q[1], near_q[2]]))


def test_direction_round_trip_keeps_nan():
    direction = np.array([0.0, math.nan, -3 * math.pi / 4, 2.5])
    msg = wire(codec.DirectionWriter().fill(3 * 10**8, np.array([0, 1, 2, 7]), direction))
    assert msg.header.frame_id == names.MAP_FRAME
    got = codec.decode_direction(msg)
    assert got.stamp == 3 * 10**8 and got.copy.tolist() == [0, 1, 2, 7]
    np.testing.assert_array_equal(got.direction, direction)  # NaN: the copy's episode ended


def test_command_round_trip_and_joint_actions():
    push = np.array([[0, 1, 2, 3], [3, 3, 0, 0]])
    near = np.array([[1, 0, 0, 0], [1, 1, 0, 0]], dtype=bool)
    msg = wire(codec.CommandWriter(force=2.0).fill(5, np.array([0, 6]), push, near))
    assert msg.header.frame_id == names.MAP_FRAME and msg.force == 2.0
    got = codec.decode_command(msg)
    assert got.stamp == 5 and got.copy.tolist() == [0, 6] and got.force == 2.0
    np.testing.assert_array_equal(got.push, push)
    np.testing.assert_array_equal(got.obstacle_near, near)
    assert codec.joint_actions(push).tolist() == [0 + 4 + 32 + 192, 3 + 12]


def test_episode_stats_round_trip():
    record = codec.EpisodeStatsRecord(stamp=12 * 10**8, copy=3, episode=41, steps=250, collisions=17,
                                      reached=True, learning=False, path_length=812.5)
    msg = wire(codec.episode_stats_message(record))
    assert isinstance(msg, EpisodeStats) and msg.header.frame_id == names.MAP_FRAME
    assert codec.stamp_ns(msg.header.stamp) == record.stamp
    assert (msg.copy, msg.episode, msg.steps, msg.collisions, msg.reached, msg.learning, msg.path_length) == (
        3, 41, 250, 17, True, False, 812.5)


def test_map_round_trip_and_bad_maps():
    from piano_sim.world import load

    world = load("open").map
    msg = wire(codec.map_message(world, ns=4))
    assert (msg.info.width, msg.info.height) == (world.cols, world.rows) and msg.header.frame_id == "map"
    np.testing.assert_array_equal(np.array(msg.data, dtype=np.int8).reshape(world.rows, world.cols),
                                  world.occupancy_values())
    extent = (world.origin_x, world.origin_y, world.width, world.height, world.resolution)
    assert codec.map_extent(msg) == extent
    short = wire(codec.map_message(world))
    short.data = short.data[:-1]
    with pytest.raises(codec.CodecError, match="cells"):
        codec.map_extent(short)
    for field, value in (("resolution", 0.0), ("resolution", math.nan), ("width", 0)):
        bad = OccupancyGrid()
        bad.info = wire(codec.map_message(world)).info
        setattr(bad.info, field, value)
        with pytest.raises(codec.CodecError, match="usable grid"):
            codec.map_extent(bad)


def test_yaw_round_trip_exact_for_the_eight_directions():
    for k in range(-3, 5):
        yaw = k * (math.pi / 4)
        assert codec.quaternion_to_yaw(*codec.yaw_to_quaternion(yaw)) == yaw
    assert codec.quaternion_to_yaw(*codec.yaw_to_quaternion(0.123456)) == pytest.approx(0.123456, abs=1e-15)
    with pytest.raises(codec.CodecError, match="unit"):
        codec.quaternion_to_yaw(0.0, 0.0, 0.5, 0.5)
    with pytest.raises(codec.CodecError, match="finite"):
        codec.quaternion_to_yaw(0.0, 0.0, math.nan, 1.0)
    with pytest.raises(codec.CodecError, match="about \\+z"):
        codec.quaternion_to_yaw(1.0, 0.0, 0.0, 0.0)


# -- observations refused ---------------------------------------------------------------------------
@pytest.mark.parametrize("field", PER_COPY)
def test_observation_array_of_another_length_is_refused(field):
    for change in (lambda v: v[:-1], lambda v: v + v[:1]):  # one value short, one too many
        msg = observation_message(n=2)
        setattr(msg, field, change(getattr(msg, field)))
        with pytest.raises(codec.CodecError, match=f"{field} has [13] values, expected 2"):
            codec.decode_observation(msg)


def test_observation_batch_size_is_the_copies():
    msg = observation_message(n=2)
    msg.copy = [0, 1, 2]  # three copies, every array of two
    with pytest.raises(codec.CodecError, match="expected 3"):
        codec.decode_observation(msg)
    for ranges in (19, 41, 0):  # 20 per copy
        msg = observation_message(n=2)
        msg.ranges = [1.0] * ranges
        with pytest.raises(codec.CodecError, match=f"ranges has {ranges} values, expected 40"):
            codec.decode_observation(msg)


@pytest.mark.parametrize("value, words", [(math.nan, "NaN or negative"), (-0.5, "NaN or negative"),
                                          (-math.inf, "NaN or negative")])
def test_observation_bad_range_is_refused(value, words):
    msg = observation_message(n=2)
    ranges = list(msg.ranges)
    ranges[27] = value
    msg.ranges = ranges
    with pytest.raises(codec.CodecError, match=words):
        codec.decode_observation(msg)
    ranges[27] = math.inf  # nothing within range_max: allowed
    msg.ranges = ranges
    assert np.isinf(codec.decode_observation(msg).ranges[1, 1, 2])


@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf])
def test_observation_bad_range_max_is_refused(value):
    msg = observation_message(n=1)
    msg.range_max = value
    with pytest.raises(codec.CodecError, match="range_max"):
        codec.decode_observation(msg)


@pytest.mark.parametrize("field", ["x", "y", "theta", "path_length"])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_observation_non_finite_value_is_refused(field, value):
    msg = observation_message(n=3)
    values = list(getattr(msg, field))
    values[2] = value
    setattr(msg, field, values)
    with pytest.raises(codec.CodecError, match=f"{field} holds NaN or infinite"):
        codec.decode_observation(msg)


@pytest.mark.parametrize("field", FLAGS)
def test_observation_flag_not_0_or_1_is_refused(field):
    for value in (2, 255):
        msg = observation_message(n=2)
        values = list(getattr(msg, field))
        values[1] = value
        setattr(msg, field, values)
        with pytest.raises(codec.CodecError, match=f"{field} must hold 0 or 1, got {value}"):
            codec.decode_observation(msg)


@pytest.mark.parametrize("copy, words", [((1, 0), "ascending"), ((2, 2), "ascending"),
                                         ((0, 3, 1), "ascending"), ((), "empty")])
def test_copies_not_ascending_or_empty_are_refused(copy, words):
    n = len(copy)
    msg = observation_message(n=max(n, 1))
    msg.copy = list(copy)
    for field in PER_COPY:
        setattr(msg, field, list(getattr(msg, field))[:n] + [0] * (n - len(getattr(msg, field))))
    msg.ranges = [1.0] * (20 * n)
    with pytest.raises(codec.CodecError, match=words):
        codec.decode_observation(msg)
    # the same check on every message that holds copies
    proposal, direction, command = proposal_message(n=max(n, 1)), Direction(), command_message(n=max(n, 1))
    for m in (proposal, direction, command):
        m.copy = list(copy)
    proposal.obstacle_near, proposal.q_clear, proposal.q_near = [0] * n, [0.0] * 4 * n, [0.0] * 4 * n
    direction.direction = [0.0] * n
    command.push, command.obstacle_near = [0] * 4 * n, [0] * 4 * n
    for m, decode in ((proposal, codec.decode_proposal), (direction, codec.decode_direction),
                      (command, codec.decode_command)):
        with pytest.raises(codec.CodecError, match=words):
            decode(m)


# -- proposals, directions, commands refused --------------------------------------------------------
@pytest.mark.parametrize("corner", [4, 7, 255])
def test_proposal_corner_out_of_range_is_refused(corner):
    msg = proposal_message()
    msg.corner = corner
    with pytest.raises(codec.CodecError, match=f"corner must be 0, 1, 2 or 3, got {corner}"):
        codec.decode_proposal(msg)


@pytest.mark.parametrize("field, length", [("q_clear", 7), ("q_clear", 9), ("q_near", 3), ("q_near", 0),
                                           ("obstacle_near", 1), ("obstacle_near", 3)])
def test_proposal_array_of_another_length_is_refused(field, length):
    msg = proposal_message(n=2)
    setattr(msg, field, [0] * length if field == "obstacle_near" else [1.0] * length)
    expected = 2 if field == "obstacle_near" else 8
    with pytest.raises(codec.CodecError, match=f"{field} has {length} values, expected {expected}"):
        codec.decode_proposal(msg)


@pytest.mark.parametrize("field", ["q_clear", "q_near"])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_proposal_non_finite_q_is_refused(field, value):
    msg = proposal_message(n=2)
    values = list(getattr(msg, field))
    values[5] = value
    setattr(msg, field, values)
    with pytest.raises(codec.CodecError, match=f"{field} holds NaN or infinite"):
        codec.decode_proposal(msg)


def test_proposal_bit_not_0_or_1_is_refused():
    msg = proposal_message(n=2)
    msg.obstacle_near = [0, 2]
    with pytest.raises(codec.CodecError, match="obstacle_near must hold 0 or 1, got 2"):
        codec.decode_proposal(msg)


@pytest.mark.parametrize("value", [math.inf, -math.inf])
def test_infinite_direction_is_refused(value):
    msg = wire(codec.DirectionWriter().fill(0, np.arange(3), np.array([0.0, value, math.nan])))
    with pytest.raises(codec.CodecError, match="direction holds infinite"):
        codec.decode_direction(msg)


@pytest.mark.parametrize("length", [1, 3])
def test_direction_of_another_length_is_refused(length):
    msg = wire(codec.DirectionWriter().fill(0, np.arange(2), np.zeros(2)))
    msg.direction = [0.5] * length
    with pytest.raises(codec.CodecError, match=f"direction has {length} values, expected 2"):
        codec.decode_direction(msg)


@pytest.mark.parametrize("index, value", [(0, 4), (5, 4), (7, 255)])
def test_command_push_out_of_0_to_3_is_refused(index, value):
    msg = command_message(n=2)
    push = list(msg.push)
    push[index] = value
    msg.push = push
    with pytest.raises(codec.CodecError, match=f"push of corner {index % 4} \\(copy {index // 4}\\) must be "
                                               f"0, 1, 2 or 3, got {value}"):
        codec.decode_command(msg)


@pytest.mark.parametrize("field, length", [("push", 7), ("push", 9), ("obstacle_near", 4),
                                           ("obstacle_near", 0)])
def test_command_array_of_another_length_is_refused(field, length):
    msg = command_message(n=2)
    setattr(msg, field, [0] * length)
    with pytest.raises(codec.CodecError, match=f"{field} has {length} values, expected 8"):
        codec.decode_command(msg)


def test_command_bit_and_force_refused():
    msg = command_message(n=1)
    msg.obstacle_near = [0, 0, 3, 0]
    with pytest.raises(codec.CodecError, match="obstacle_near must hold 0 or 1, got 3"):
        codec.decode_command(msg)
    for force in (-1.0, math.nan, math.inf):
        msg = command_message(n=1)
        msg.force = force
        with pytest.raises(codec.CodecError, match="force must be a finite number >= 0"):
            codec.decode_command(msg)


# -- rejects -----------------------------------------------------------------------------------------
def test_rejects_counter():
    r = codec.Rejects()
    assert r.add("/a") == 1 and r.add("/a") == 2 and r.add("/b") == 1 and r.total == 3


def test_rejects_log_the_reason_with_the_count_throttled():
    said = []

    class Logger:
        def warning(self, message, **kwargs):
            said.append((message, kwargs))

    r = codec.Rejects(Logger())
    topic = names.OBSERVATION_TOPIC
    r.reject(topic, "ranges has 19 values, expected 20")
    r.reject(topic, "stamp 0.5 s is not after the last observation's")
    assert r.by_topic[topic] == 2
    expected = f"dropped a message on {topic} (2 so far): stamp 0.5 s is not after the last observation's"
    assert said[1] == (expected, {"throttle_duration_sec": 5.0})
    codec.Rejects().reject("/x", "no logger: only counted")  # must not raise
