"""piano_contract.cdr and the codec's raw path: the nodes read serialized messages straight into numpy
and publish bytes they wrote themselves; both must be what rclpy's own (de)serialization gives."""

import struct

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from piano_contract import cdr, codec
from piano_interfaces.msg import Command, Direction, EpisodeStats, Observation, Proposal

PER_COPY = {"ranges": 20, "push": 4, "q_clear": 4, "q_near": 4}
SEQUENCE_DTYPES = {"uint8": "u1", "uint16": "u2", "uint32": "u4", "double": "f8", "float": "f4",
                   "boolean": "u1"}


def random_message(cls, n: int, rng: np.random.Generator):
    """A message of cls with n copies and random values in every field (float32 values exact)."""
    msg = cls()
    msg.header.frame_id = "f" * int(rng.integers(0, 9))
    msg.header.stamp.sec = int(rng.integers(0, 2**31))
    msg.header.stamp.nanosec = int(rng.integers(0, 10**9))
    for name, spelled in cls.get_fields_and_field_types().items():
        if spelled.startswith("sequence<"):
            element = spelled[len("sequence<"):-1]
            per = 4 if cls is Command and name == "obstacle_near" else PER_COPY.get(name, 1)
            dtype = SEQUENCE_DTYPES[element]
            if dtype[0] == "f":
                values = (rng.random(n * per) * 100).astype(dtype)
            else:
                values = rng.integers(0, 2 if dtype == "u1" else 1000, n * per).astype(dtype)
            setattr(msg, name, values.tolist())
        elif spelled == "boolean":
            setattr(msg, name, bool(rng.integers(0, 2)))
        elif spelled in ("double", "float"):
            setattr(msg, name, float(np.float32(rng.random())))
        elif spelled.startswith("uint"):
            setattr(msg, name, int(rng.integers(0, 4)))
    return msg


@pytest.mark.parametrize("cls", [Observation, Proposal, Direction, Command, EpisodeStats])
@pytest.mark.parametrize("n", [0, 1, 3, 64])
def test_write_and_read_agree_with_rclpy(cls, n):
    rng = np.random.default_rng(n)
    slots = cdr.layout(cls)
    for _ in range(3):
        msg = random_message(cls, n, rng)
        written = cdr.write(msg, slots)
        assert len(written) % 4 == 0 and written[:2] == b"\x00\x01"
        assert deserialize_message(written, cls) == msg
        fields = cdr.read(serialize_message(msg), slots)
        for name in cls.get_fields_and_field_types():
            got, want = getattr(fields, name), getattr(msg, name)
            if name == "header":
                assert (got.stamp.sec, got.stamp.nanosec, got.frame_id) == \
                    (want.stamp.sec, want.stamp.nanosec, want.frame_id)
            else:
                assert np.array_equal(np.asarray(got), np.asarray(want)), name


def test_reads_big_endian():
    """A big-endian Direction (as a big-endian host's middleware writes it), built by hand."""
    body = struct.pack(">iI", 7, 9) + struct.pack(">I", 4) + b"map\x00"  # header: 16 bytes
    body += struct.pack(">I", 2) + struct.pack(">HH", 3, 5)  # copy: 8 bytes, at 16
    body += bytes(-len(body) % 8) + struct.pack(">I", 2)  # direction's count at 24 ...
    body += bytes(-len(body) % 8) + struct.pack(">dd", 0.5, -1.25)  # ... its values aligned to 8
    fields = cdr.read(b"\x00\x00\x00\x00" + body, cdr.layout(Direction))
    assert (fields.header.stamp.sec, fields.header.stamp.nanosec, fields.header.frame_id) == (7, 9, "map")
    assert fields.copy.tolist() == [3, 5] and fields.direction.tolist() == [0.5, -1.25]
    batch = codec.decode_direction(b"\x00\x00\x00\x00" + body)
    assert batch.copy.tolist() == [3, 5] and batch.direction.tolist() == [0.5, -1.25]


@pytest.mark.parametrize("data, reason", [
    (b"\x00\x01", "too short"),
    (b"\x07\x01\x00\x00" + bytes(40), "not classic CDR"),
    (None, "run past"),  # a Command cut inside its push values
])
def test_malformed_bytes_are_codec_errors(data, reason):
    if data is None:
        full = serialize_message(random_message(Command, 8, np.random.default_rng(0)))
        data = full[:40]
    with pytest.raises(codec.CodecError, match=reason):
        codec.decode_command(data)


def _batch(n: int, rng: np.random.Generator) -> codec.ObservationBatch:
    flags = [rng.integers(0, 2, n).astype(bool) for _ in range(6)]
    return codec.ObservationBatch(
        int(rng.integers(0, 10**12)), bool(rng.integers(0, 2)), np.arange(n), rng.integers(0, 9, n),
        rng.integers(0, 99, n), rng.random(n), rng.random(n), rng.random(n) - 0.5, *flags,
        path_length=rng.random(n), collisions=rng.integers(0, 9, n),
        ranges=(rng.random((n, 4, 5)) * 60).astype(np.float32), range_max=55.0)


@pytest.mark.parametrize("n", [1, 4, 64])
def test_encode_is_the_filled_message(n):
    rng = np.random.default_rng(n)
    batch = _batch(n, rng)
    writer = codec.ObservationWriter(range_max=55.0)
    assert deserialize_message(writer.encode(batch), Observation) == writer.fill(batch)
    copy, bits = np.arange(n), rng.integers(0, 2, n)
    q = rng.random((2, n, 4))
    proposal = codec.ProposalWriter(2)
    assert deserialize_message(proposal.encode(5, copy, bits, q[0], q[1]), Proposal) == \
        proposal.fill(5, copy, bits, q[0], q[1])
    direction = codec.DirectionWriter()
    angles = rng.random(n)
    assert deserialize_message(direction.encode(6, copy, angles), Direction) == \
        direction.fill(6, copy, angles)
    command = codec.CommandWriter(force=2.5)
    push, near = rng.integers(0, 4, (n, 4)), rng.integers(0, 2, (n, 4))
    assert deserialize_message(command.encode(7, copy, push, near), Command) == \
        command.fill(7, copy, push, near)


def test_writers_reuse_their_frames_without_stale_values():
    """Each writer keeps one frame per batch size and refills it: messages of sizes that come and go, with
    new values every time, are each the filled message, and bytes given out earlier stay as they were."""
    rng = np.random.default_rng(7)
    observations, proposals = codec.ObservationWriter(range_max=55.0), codec.ProposalWriter(1)
    directions, commands = codec.DirectionWriter(), codec.CommandWriter(force=0.5)
    given = []
    for n in (3, 1, 3, 64, 3, 1):
        batch = _batch(n, rng)
        copy = np.sort(rng.choice(100, n, replace=False))
        bits, q, angles = rng.integers(0, 2, n), rng.random((2, n, 4)), rng.random(n)
        push, near = rng.integers(0, 4, (n, 4)), rng.integers(0, 2, (n, 4))
        stamp = int(rng.integers(0, 10**12))
        for data, msg_class, filled in (
                (observations.encode(batch), Observation, observations.fill(batch)),
                (proposals.encode(stamp, copy, bits, q[0], q[1]), Proposal,
                 proposals.fill(stamp, copy, bits, q[0], q[1])),
                (directions.encode(stamp, copy, angles), Direction, directions.fill(stamp, copy, angles)),
                (commands.encode(stamp, copy, push, near), Command, commands.fill(stamp, copy, push, near))):
            assert deserialize_message(data, msg_class) == filled
            given.append((data, bytes(data), msg_class))
    for data, copied, _ in given:
        assert data == copied
    for n in (2, 5, 2):  # a corner node's path: its kernel writes the fields in place
        copy, bits, q = np.arange(n), rng.integers(0, 2, n), rng.random((2, n, 4))
        near, clear, dear = proposals.fields(n)
        near[:], clear[:], dear[:] = bits, q[0], q[1]
        assert proposals.encode_fields(3, copy) == proposals.encode(3, copy, bits, q[0], q[1])


def test_a_frame_is_the_serialized_message_and_its_fields_write_in_place():
    slots = cdr.layout(Proposal)
    values = {"header.stamp.sec": 3, "header.stamp.nanosec": 4, "header.frame_id": "corner_1", "corner": 1,
              "copy": np.arange(2), "obstacle_near": np.array([1, 0]), "q_clear": np.arange(8.0),
              "q_near": -np.arange(8.0)}
    frame = cdr.Writer(slots).frame(values)
    assert frame.tobytes() == cdr.write(cdr._nest(values), slots)
    assert frame["q_clear"].flags.aligned and frame["q_clear"].flags.writeable
    frame["q_near"][3] = 9.5
    frame["header.stamp.sec"][()] = 11
    msg = deserialize_message(frame.tobytes(), Proposal)
    assert msg.q_near[3] == 9.5 and msg.header.stamp.sec == 11 and list(msg.q_clear) == list(range(8))


@pytest.mark.parametrize("n", [1, 64])
def test_decoders_read_bytes_as_they_read_messages(n):
    rng = np.random.default_rng(10 + n)
    writer = codec.ObservationWriter(range_max=55.0)
    batch = _batch(n, rng)
    msg = writer.fill(batch)
    from_bytes, from_msg = codec.decode_observation(writer.encode(batch)), codec.decode_observation(msg)
    for name in codec.ObservationBatch.__slots__:
        a, b = getattr(from_bytes, name), getattr(from_msg, name)
        assert np.array_equal(a, b) and np.asarray(a).dtype == np.asarray(b).dtype, name
    assert from_bytes.ranges.flags.writeable  # the compiled kernels take writable arrays
    push, near = rng.integers(0, 4, (n, 4)), rng.integers(0, 2, (n, 4))
    command = codec.CommandWriter().fill(3, np.arange(n), push, near)
    a, b = codec.decode_command(serialize_message(command)), codec.decode_command(command)
    assert np.array_equal(a.push, b.push) and np.array_equal(a.obstacle_near, b.obstacle_near)


def test_bad_values_in_bytes_are_refused_as_in_messages():
    rng = np.random.default_rng(3)
    writer = codec.ObservationWriter()
    batch = _batch(4, rng)
    batch.ranges[1, 2, 3] = np.nan
    for source in (writer.fill(batch), writer.encode(batch)):
        with pytest.raises(codec.CodecError, match="ranges holds NaN"):
            codec.decode_observation(source)
    command = codec.CommandWriter().fill(3, np.arange(2), np.zeros((2, 4), int), np.zeros((2, 4), int))
    command.push[5] = 7
    command.obstacle_near[2] = 3
    data = serialize_message(command)
    for source in (command, data):
        with pytest.raises(codec.CodecError, match="push of corner 1 .copy 1. must be 0, 1, 2 or 3, got 7"):
            codec.decode_command(source)
    proposal = codec.ProposalWriter(0).fill(1, np.arange(3), np.zeros(3), np.zeros((3, 4)), np.zeros((3, 4)))
    proposal.obstacle_near[1] = 2
    with pytest.raises(codec.CodecError, match="obstacle_near must hold 0 or 1, got 2"):
        codec.decode_proposal(serialize_message(proposal))


def test_reader_keeps_one_layout_per_shape_and_reads_every_message():
    """Messages of one length but another layout (a longer frame_id, one copy fewer) and shapes read in
    turn: each is read as the general reader reads it, whatever the reader saw before."""
    slots = cdr.layout(Direction)
    reader = cdr.Reader(slots)
    rng = np.random.default_rng(4)
    messages = []
    for frame, n in (("map", 3), ("map", 3), ("mapmapmapmap", 2), ("", 5), ("map", 3), ("m" * 19, 1)):
        msg = Direction()
        msg.header.frame_id, msg.header.stamp.sec = frame, int(rng.integers(0, 1000))
        msg.copy, msg.direction = list(range(n)), rng.random(n).tolist()
        messages.append(serialize_message(msg))
    assert len(messages[0]) == len(messages[2])  # same length, another layout: told apart by its lengths
    for data in messages * 2:
        record, fields = reader.read(data), cdr.read(data, slots)
        assert int(record["header.stamp.sec"]) == fields.header.stamp.sec
        assert record.shape.strings["header.frame_id"] == fields.header.frame_id
        assert np.array_equal(record["copy"], fields.copy) and np.array_equal(record["direction"],
                                                                              fields.direction)
        assert record["direction"].flags.aligned and record["direction"].flags.writeable
    assert sum(len(shapes) for shapes in reader._shapes.values()) == 4  # one per shape, learned once


def test_reader_cache_is_bounded(monkeypatch):
    monkeypatch.setattr(cdr.Reader, "MAX_SHAPES", 3)
    reader = cdr.Reader(cdr.layout(Direction))
    for n in range(1, 10):
        msg = Direction()
        msg.copy, msg.direction = list(range(n)), [0.5] * n
        assert reader.read(serialize_message(msg))["direction"].tolist() == [0.5] * n
        assert sum(len(shapes) for shapes in reader._shapes.values()) <= 3


def test_reader_converts_big_endian_and_writer_writes_what_write_writes():
    body = struct.pack(">iI", 7, 9) + struct.pack(">I", 4) + b"map\x00"
    body += struct.pack(">I", 2) + struct.pack(">HH", 3, 5)
    body += bytes(-len(body) % 8) + struct.pack(">I", 2)
    body += bytes(-len(body) % 8) + struct.pack(">dd", 0.5, -1.25)
    record = cdr.Reader(cdr.layout(Direction)).read(b"\x00\x00\x00\x00" + body)
    assert record["direction"].dtype.isnative and record["direction"].tolist() == [0.5, -1.25]
    assert int(record["header.stamp.nanosec"]) == 9 and record["copy"].tolist() == [3, 5]
    slots = cdr.layout(Command)
    writer = cdr.Writer(slots)
    rng = np.random.default_rng(5)
    for n in (1, 4, 1, 64, 4):  # shapes in turn: each written into its own kept bytes
        msg = random_message(Command, n, rng)
        values = {"header.stamp.sec": msg.header.stamp.sec, "header.stamp.nanosec": msg.header.stamp.nanosec,
                  "header.frame_id": msg.header.frame_id, "copy": np.asarray(msg.copy),
                  "push": np.asarray(msg.push).reshape(n, 4), "obstacle_near": list(msg.obstacle_near),
                  "force": msg.force}
        written = writer.write(values)
        assert written == cdr.write(msg, slots)  # (rclpy's own bytes may differ in their padding)
        assert deserialize_message(written, Command) == msg


def test_a_composed_graphs_nodes_share_one_decode_and_each_refuses_a_bad_message():
    writer = codec.ObservationWriter()
    batch = _batch(3, np.random.default_rng(6))
    data = writer.encode(batch)
    first = codec.decode_observation(data)
    assert codec.decode_observation(bytes(bytearray(data))) is first  # the same bytes, another object
    batch.x[0] = np.nan
    bad = writer.encode(batch)
    for _ in range(2):  # each node that receives it refuses it
        with pytest.raises(codec.CodecError, match="x holds NaN"):
            codec.decode_observation(bad)
    assert codec.decode_observation(data) is first  # a refused message does not replace the last result
    batch.x[0] = 1.0
    other = codec.decode_observation(writer.encode(batch))
    assert other is not first and other.x[0] == 1.0


def test_an_encode_of_arrays_that_do_not_fit_the_copies_is_the_message_they_make():
    """A malformed batch (a test's, a client's) is encoded as it is, as fill makes it, so that its receivers
    refuse it with their reason; the writer's next message of the right shape is whole again."""
    proposals, commands = codec.ProposalWriter(0), codec.CommandWriter()
    good = proposals.encode(1, np.arange(2), np.zeros(2), np.ones((2, 4)), np.ones((2, 4)))
    bad = proposals.encode(2, np.arange(2), np.zeros(3), np.ones((2, 4)), np.ones((2, 3)))
    assert deserialize_message(bad, Proposal) == proposals.fill(2, np.arange(2), np.zeros(3), np.ones((2, 4)),
                                                                np.ones((2, 3)))
    with pytest.raises(codec.CodecError):
        codec.decode_proposal(bad)
    assert proposals.encode(1, np.arange(2), np.zeros(2), np.ones((2, 4)), np.ones((2, 4))) == good
    bad = commands.encode(3, np.arange(2), np.zeros((2, 3)), np.zeros((2, 4)))
    with pytest.raises(codec.CodecError):
        codec.decode_command(bad)
    batch = _batch(2, np.random.default_rng(1))
    batch.ranges = np.zeros((2, 4, 4), dtype=np.float32)
    with pytest.raises(codec.CodecError):
        codec.decode_observation(codec.ObservationWriter().encode(batch))
