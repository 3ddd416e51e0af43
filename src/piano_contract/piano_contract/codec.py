"""Encoding and decoding of the contract's messages (docs/interfaces.md), shared by every node.

The step messages are piano_interfaces' typed messages, each holding a batch of copies of the
world. Here they become numpy arrays one row per copy (`ObservationBatch`, `ProposalBatch`, ...);
writers keep one message object and refill it (array fields are set from bytes, without rclpy's
per-element conversion), or `encode` the batch straight to the message's serialized bytes (cdr.py),
which a node publishes as they are. Decoders take either a message object or its serialized bytes
(from a `raw=True` subscription: the nodes' hot path, no Python message object at all) and read
them through a cdr.Reader (one layout per message shape); they check what comes in and raise
CodecError with a one-line reason; a node drops such a message, counts it (Rejects) and warns,
throttled. Each decoder hands the batch it decoded last to a caller with the same bytes (the other
nodes of a composed graph): a batch is an input, which no node changes.
Also here: the QoS profiles, stamps <-> integer nanoseconds, yaw <-> quaternion, the map.
"""

from __future__ import annotations

import array
import functools
import math
from collections import Counter
from dataclasses import dataclass

import numba
import numpy as np
from nav_msgs.msg import OccupancyGrid
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock

from piano_interfaces.msg import Command, Direction, EpisodeStats, Observation, Proposal

from . import cdr, names
from .encoding import RAYS_PER_CORNER, SENSOR_RANGE

# -- QoS ---------------------------------------------------------------------------------------
# Depth 1000, not 10 or 100: the lockstep nodes never have more than one message in flight, but the
# recorder and the viz node are not held in lockstep; on a busy machine (load 10 on 2 cores) a reliable
# writer keeping only 10 samples lost records for a starved recorder (docs/recording.md), and once the
# graph ran 500+ steps/s, 100 samples (0.2 s) lost 7-15 observations of a recorded run in which a corner
# was killed and respawned (test_faults, 1 run in 3). A writer keeps up to 1000 samples: at 64 copies
# about 8 MB for the observation topic.
STEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
MAP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)

PUSH_ANGLES = (math.pi / 4, 3 * math.pi / 4, -3 * math.pi / 4, -math.pi / 4)  # body frame, actions 0..3
N_CORNERS = 4
N_ACTIONS = 4
RAYS = N_CORNERS * RAYS_PER_CORNER  # ranges per copy
MAX_COPIES = 65535  # copy indices are uint16
_QUARTER = math.pi / 4


class CodecError(ValueError):
    """A message that does not follow the contract; str() is the one-line reason."""


class Rejects:
    """Counts dropped messages by topic; `total` is the number dropped so far. With a logger,
    `reject` also says why, at most every 5 s (a flood of bad messages must not flood the log)."""

    def __init__(self, logger=None) -> None:
        self.by_topic: Counter[str] = Counter()
        self._logger = logger

    @property
    def total(self) -> int:
        return sum(self.by_topic.values())

    def add(self, topic: str) -> int:
        self.by_topic[topic] += 1
        return self.by_topic[topic]

    def reject(self, topic: str, reason: str) -> None:
        """Count a message dropped on topic, and log the reason (throttled)."""
        count = self.add(topic)
        if self._logger is not None:
            self._logger.warning(f"dropped a message on {topic} ({count} so far): {reason}",
                                 throttle_duration_sec=5.0)


# -- time ------------------------------------------------------------------------------------------
def period_ns(step_period: float) -> int:
    """One step of sim time in integer nanoseconds (stamps are exact multiples of it)."""
    return int(round(step_period * 1e9))


def stamp_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer nanoseconds: the key nodes match messages by."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def set_stamp(stamp, ns: int) -> None:
    stamp.sec, stamp.nanosec = divmod(int(ns), 1_000_000_000)


def clock_message() -> Clock:
    return Clock()


# -- yaw -----------------------------------------------------------------------------------------
def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by yaw about +z."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw of a rotation about +z (2 atan2(z, w), in (-2 pi, 2 pi]). A value within 1e-12 of a
    multiple of pi/4 is snapped to k * (pi / 4), so the paper's eight directions travel exactly."""
    for v in (x, y, z, w):
        if not math.isfinite(v):
            raise CodecError("orientation is not finite")
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if abs(norm - 1.0) > 1e-6:
        raise CodecError(f"orientation is not a unit quaternion (norm {norm:g})")
    if abs(x) > 1e-6 or abs(y) > 1e-6:
        raise CodecError("orientation is not a rotation about +z")
    yaw = 2.0 * math.atan2(z, w)
    k = round(yaw / _QUARTER)
    snapped = k * _QUARTER
    return snapped if abs(yaw - snapped) < 1e-12 else yaw


# -- arrays ----------------------------------------------------------------------------------------
def _put(values: np.ndarray, dtype, typecode: str) -> array.array:
    """numpy -> the array.array a message field holds, by bytes (no per-element conversion)."""
    out = array.array(typecode)
    out.frombytes(np.ascontiguousarray(values, dtype=dtype).tobytes())
    return out


_LAYOUTS: dict[type, tuple[cdr.Slot, ...]] = {}


def _layout(msg_class) -> tuple[cdr.Slot, ...]:
    slots = _LAYOUTS.get(msg_class)
    if slots is None:
        slots = _LAYOUTS[msg_class] = cdr.layout(msg_class)
    return slots


def _record(msg, msg_class, reader: cdr.Reader) -> cdr.Record:
    """What a decoder reads: a record of the serialized bytes (a message object is serialized first, as
    a publish would), its shape's problem (a field of the wrong length) raised as a CodecError."""
    data = msg if isinstance(msg, (bytes, bytearray, memoryview)) else serialize_message(msg)
    try:
        record = reader.read(data)
    except cdr.CdrError as exc:
        raise CodecError(f"not a {msg_class.__name__}: {exc}") from None
    if record.shape.problem:
        raise CodecError(record.shape.problem)
    return record


def _lengths_problem(counts: dict[str, int], per_copy: dict[str, int]) -> str | None:
    """The first field whose length is not (copies x its values per copy), or an empty batch."""
    n = counts["copy"]
    if n == 0:
        return "copy is empty: a message holds at least one copy of the world"
    for name, per in per_copy.items():
        if counts[name] != n * per:
            return f"{name} has {counts[name]} values, expected {n * per}"
    return None


def _checked_reader(msg_class, per_copy: dict[str, int]) -> cdr.Reader:
    return cdr.Reader(_layout(msg_class), lambda counts: _lengths_problem(counts, per_copy))


def _shared(decode):
    """A decoder that keeps its last result: the nodes of one process (a composed graph) each receive
    the same serialized message, and all but the first get the batch the first decoded. Batches are
    inputs no node changes (docs/interfaces.md, "Middleware"); a message that fails is decoded, and
    refused, by each node again (each counts its own drops)."""
    last: tuple = (None, None)

    @functools.wraps(decode)
    def shared(msg):
        nonlocal last
        if type(msg) is bytes and msg == last[0]:
            return last[1]
        result = decode(msg)
        if type(msg) is bytes:
            last = (msg, result)  # one assignment: a reader in another thread sees a matching pair
        return result

    return shared


def _stamp(record: cdr.Record) -> int:
    return int(record["header.stamp.sec"]) * 1_000_000_000 + int(record["header.stamp.nanosec"])


def _header_values(ns: int, frame_id: str) -> dict:
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return {"header.stamp.sec": sec, "header.stamp.nanosec": nanosec, "header.frame_id": frame_id}


class _Frames:
    """A writer's own frames by batch size: the serialized message of n copies kept in a cdr.Frame,
    refilled field by field (numpy copies into its views, no bytes joined), as a step topic's messages keep
    their shape; what `first(n)` holds and no encode writes (frame_id, corner, force) stays. `fields(n)`
    gives the frame and its views of `paths` in that order, the stamp's two first. An encode whose arrays
    do not all fit the copies' count (a test's malformed message, a client's bug) is written as it is by
    the writer's general path, as `fill` would: its receivers refuse it with a reason."""

    MAX = 64

    def __init__(self, writer: cdr.Writer, first, paths: tuple[str, ...]) -> None:
        self._writer, self._first, self._paths = writer, first, ("header.stamp.sec", "header.stamp.nanosec",
                                                                 *paths)
        self._by_size: dict[int, tuple] = {}

    def fields(self, n: int) -> tuple:
        got = self._by_size.get(n)
        if got is None:
            if len(self._by_size) >= self.MAX:
                self._by_size.clear()
            frame = self._writer.frame(self._first(n))
            got = self._by_size[n] = (frame, *(frame[path] for path in self._paths))
        return got


def _put_stamp(sec: np.ndarray, nanosec: np.ndarray, ns: int) -> None:
    sec[()], nanosec[()] = divmod(int(ns), 1_000_000_000)


def _refuse_flags(record: cdr.Record, names: tuple[str, ...]) -> None:
    """Raise for the first of these 0/1 fields holding another value (called when one does)."""
    for name in names:
        values = record[name]
        if len(values) and int(values.max()) > 1:
            raise CodecError(f"{name} must hold 0 or 1, got {int(values.max())}")


def _refuse_not_finite(record: cdr.Record, names: tuple[str, ...]) -> None:
    for name in names:
        if not np.isfinite(record[name]).all():
            raise CodecError(f"{name} holds NaN or infinite values")


_last_copies: tuple[bytes, np.ndarray] = (b"", np.zeros(0, dtype=np.int64))


def _copies(record: cdr.Record) -> np.ndarray:
    """The copy field as int64, checked strictly ascending; the same copies as the last message's (every
    step message of a step holds them) are that message's checked array, shared (read-only by convention, as
    batches are: a read-only flag would give numba's kernels another signature to compile)."""
    global _last_copies
    raw = record["copy"]
    key = raw.tobytes()
    last = _last_copies
    if key == last[0]:
        return last[1]
    copy = raw.astype(np.int64)
    if len(copy) > 1 and not (copy[1:] > copy[:-1]).all():  # slices: np.diff costs more at these sizes
        raise CodecError("copy must be strictly ascending")
    _last_copies = (key, copy)  # one assignment: a reader in another thread sees a matching pair
    return copy


# -- value checks ----------------------------------------------------------------------------------
# One compiled pass over a message's fields instead of a numpy reduction per group of fields (each costs
# a few microseconds at a step's sizes, more than the values' reading). A problem found, the decoder asks
# the record again for the reason's words (_refuse_flags, _refuse_not_finite), as a rare path.
_FLAGS, _NOT_FINITE, _RANGES, _PUSHES = 1, 2, 3, 4


@numba.njit(cache=True, nogil=True)
def _over_one(flags) -> bool:
    for v in flags:
        if v > 1:
            return True
    return False


@numba.njit(cache=True, nogil=True)
def _not_finite(values) -> bool:
    for v in values:
        if not np.isfinite(v):
            return True
    return False


@numba.njit(cache=True, nogil=True)
def _observation_problem(collided, moved, reached, terminated, truncated, learning, x, y, theta, path_length,
                         ranges) -> int:
    if (_over_one(collided) or _over_one(moved) or _over_one(reached) or _over_one(terminated)
            or _over_one(truncated) or _over_one(learning)):
        return _FLAGS
    if _not_finite(x) or _not_finite(y) or _not_finite(theta) or _not_finite(path_length):
        return _NOT_FINITE
    for v in ranges:
        if not v >= 0:  # NaN fails the comparison too; inf is allowed (nothing within range)
            return _RANGES
    return 0


@numba.njit(cache=True, nogil=True)
def _proposal_problem(near, q_clear, q_near) -> int:
    if _not_finite(q_clear) or _not_finite(q_near):
        return _NOT_FINITE
    return _FLAGS if _over_one(near) else 0


@numba.njit(cache=True, nogil=True)
def _command_problem(push, near, actions) -> int:
    for v in push:
        if v >= actions:
            return _PUSHES
    return _FLAGS if _over_one(near) else 0


@numba.njit(cache=True, nogil=True)
def _any_infinite(values) -> bool:
    for v in values:
        if np.isinf(v):
            return True
    return False


# -- observation -----------------------------------------------------------------------------------
@dataclass(slots=True)
class ObservationBatch:
    """One observation of N copies (row c = copy[c]); flags as bool arrays, ranges (N, 4, 5) float32."""

    stamp: int  # nanoseconds
    done: bool
    copy: np.ndarray  # (N,) int64
    episode: np.ndarray  # (N,) int64
    step: np.ndarray  # (N,) int64
    x: np.ndarray  # (N,) float64
    y: np.ndarray
    theta: np.ndarray
    collided: np.ndarray  # (N,) bool
    moved: np.ndarray
    reached: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    learning: np.ndarray
    path_length: np.ndarray  # (N,) float64
    collisions: np.ndarray  # (N,) int64
    ranges: np.ndarray  # (N, 4, 5) float32
    range_max: float = SENSOR_RANGE
    _final: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.copy)

    @property
    def final(self) -> np.ndarray:
        """(N,) bool: copies whose episode ended here (no push answers them; the simulator resets them).
        Computed once: every agent asks, and a batch is an input nobody changes."""
        if self._final is None:
            self._final = self.terminated | self.truncated
        return self._final


class ObservationWriter:
    """One reusable piano_interfaces/Observation."""

    def __init__(self, range_max: float = SENSOR_RANGE) -> None:
        self.msg = Observation()
        self.msg.header.frame_id = names.MAP_FRAME
        self.msg.range_max = float(range_max)
        self._frames = _Frames(_OBSERVATION_OUT, self._first,
                               ("done", "copy", "episode", "step", "x", "y", "theta", "collided", "moved",
                                "reached", "terminated", "truncated", "learning", "path_length", "collisions",
                                "ranges"))

    def fill(self, batch: ObservationBatch) -> Observation:
        m = self.msg
        set_stamp(m.header.stamp, batch.stamp)
        m.done = bool(batch.done)
        m.copy = _put(batch.copy, np.uint16, "H")
        m.episode = _put(batch.episode, np.uint32, "I")
        m.step = _put(batch.step, np.uint32, "I")
        m.x, m.y, m.theta = (_put(v, np.float64, "d") for v in (batch.x, batch.y, batch.theta))
        m.collided, m.moved, m.reached = (_put(v, np.uint8, "B") for v in
                                          (batch.collided, batch.moved, batch.reached))
        m.terminated, m.truncated, m.learning = (_put(v, np.uint8, "B") for v in
                                                 (batch.terminated, batch.truncated, batch.learning))
        m.path_length = _put(batch.path_length, np.float64, "d")
        m.collisions = _put(batch.collisions, np.uint32, "I")
        m.ranges = _put(batch.ranges, np.float32, "f")
        return m

    def encode(self, batch: ObservationBatch) -> bytes:
        """The Observation `fill` makes, serialized (to publish as it is)."""
        b = batch
        frame, sec, nanosec, done, *fields = self._frames.fields(len(b.copy))
        try:
            for field, values in zip(fields, (b.copy, b.episode, b.step, b.x, b.y, b.theta, b.collided,
                                              b.moved, b.reached, b.terminated, b.truncated, b.learning,
                                              b.path_length, b.collisions, np.ravel(b.ranges)), strict=True):
                field[:] = values
        except ValueError:  # (see _Frames)
            return _OBSERVATION_OUT.write({
                **_header_values(b.stamp, names.MAP_FRAME), "done": bool(b.done), "copy": b.copy,
                "episode": b.episode, "step": b.step, "x": b.x, "y": b.y, "theta": b.theta,
                "collided": b.collided, "moved": b.moved, "reached": b.reached, "terminated": b.terminated,
                "truncated": b.truncated, "learning": b.learning, "path_length": b.path_length,
                "collisions": b.collisions, "range_max": self.msg.range_max, "ranges": b.ranges})
        _put_stamp(sec, nanosec, b.stamp)
        done[()] = bool(b.done)
        return frame.tobytes()

    def _first(self, n: int) -> dict:
        per_copy = {name: np.zeros(n) for name in _OBSERVATION_PER_COPY}
        return {**_header_values(0, names.MAP_FRAME), "done": False, "copy": np.zeros(n, dtype=np.uint16),
                **per_copy, "range_max": self.msg.range_max, "ranges": np.zeros(n * RAYS)}


_OBSERVATION_FLAGS = ("collided", "moved", "reached", "terminated", "truncated", "learning")
_OBSERVATION_FINITE = ("x", "y", "theta", "path_length")
_OBSERVATION_PER_COPY = ("episode", "step", *_OBSERVATION_FINITE, *_OBSERVATION_FLAGS, "collisions")
_OBSERVATION = _checked_reader(Observation, {**dict.fromkeys(_OBSERVATION_PER_COPY, 1), "ranges": RAYS})
_OBSERVATION_OUT = cdr.Writer(_layout(Observation))


@_shared
def decode_observation(msg: Observation | bytes) -> ObservationBatch:
    r = _record(msg, Observation, _OBSERVATION)
    copy = _copies(r)
    n = len(copy)
    field = r.__getitem__
    collided, moved, reached, terminated, truncated, learning = map(field, _OBSERVATION_FLAGS)
    x, y, theta, path_length = map(field, _OBSERVATION_FINITE)
    ranges = field("ranges")
    problem = _observation_problem(collided, moved, reached, terminated, truncated, learning, x, y, theta,
                                   path_length, ranges)
    if problem == _FLAGS:
        _refuse_flags(r, _OBSERVATION_FLAGS)
    if problem == _NOT_FINITE:
        _refuse_not_finite(r, _OBSERVATION_FINITE)
    if problem == _RANGES:
        raise CodecError("ranges holds NaN or negative values")
    range_max = float(field("range_max"))
    if not (math.isfinite(range_max) and range_max > 0):
        raise CodecError(f"range_max must be a positive number, got {range_max:g}")
    b = np.bool_
    return ObservationBatch(
        _stamp(r), bool(field("done")), copy, field("episode").astype(np.int64),
        field("step").astype(np.int64), x, y, theta, collided.view(b), moved.view(b), reached.view(b),
        terminated.view(b), truncated.view(b), learning.view(b), path_length=path_length,
        collisions=field("collisions").astype(np.int64), ranges=ranges.reshape(n, N_CORNERS, RAYS_PER_CORNER),
        range_max=range_max)


def decode_observation_of(msg: Observation | bytes, envs: int) -> ObservationBatch:
    """decode_observation, refusing copies outside a batch of `envs` (the receiving node's)."""
    obs = decode_observation(msg)
    if obs.copy[-1] >= envs:
        raise CodecError(f"copy {int(obs.copy[-1])} is outside the batch of envs = {envs}")
    return obs


# -- proposal --------------------------------------------------------------------------------------
@dataclass(slots=True)
class ProposalBatch:
    stamp: int
    corner: int
    copy: np.ndarray  # (N,) int64
    obstacle_near: np.ndarray  # (N,) bool: the corner's bit
    q_clear: np.ndarray  # (N, 4) float64: Q-values with the peers' bit 0
    q_near: np.ndarray  # (N, 4) float64: with the peers' bit 1

    def rows(self, peer_bit: np.ndarray) -> np.ndarray:
        """(N, 4): the Q-values of the state the corner is in, given the OR of its peers' bits."""
        return np.where(np.asarray(peer_bit, dtype=bool)[:, None], self.q_near, self.q_clear)


class ProposalWriter:
    """One reusable piano_interfaces/Proposal of one corner."""

    def __init__(self, corner: int) -> None:
        self.msg = Proposal()
        self.msg.header.frame_id = names.corner_frame(corner)
        self.msg.corner = int(corner)
        self._frames = _Frames(_PROPOSAL_OUT, self._first, ("copy", "obstacle_near", "q_clear", "q_near"))

    def fill(self, ns: int, copy: np.ndarray, obstacle_near: np.ndarray, q_clear: np.ndarray,
             q_near: np.ndarray) -> Proposal:
        m = self.msg
        set_stamp(m.header.stamp, ns)
        m.copy = _put(copy, np.uint16, "H")
        m.obstacle_near = _put(obstacle_near, np.uint8, "B")
        m.q_clear = _put(q_clear, np.float64, "d")
        m.q_near = _put(q_near, np.float64, "d")
        return m

    def fields(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The obstacle_near (N,) uint8, q_clear and q_near (N, 4) fields of this writer's message of n
        copies, to write in place; then `encode_fields`."""
        _, _, _, _, near, clear, dear = self._frames.fields(n)
        return near, clear.reshape(n, N_ACTIONS), dear.reshape(n, N_ACTIONS)

    def encode_fields(self, ns: int, copy: np.ndarray) -> bytes:
        """The Proposal of these copies with the fields written in place (`fields`), serialized."""
        frame, sec, nanosec, copies, *_ = self._frames.fields(len(copy))
        _put_stamp(sec, nanosec, ns)
        copies[:] = copy
        return frame.tobytes()

    def encode(self, ns: int, copy: np.ndarray, obstacle_near: np.ndarray, q_clear: np.ndarray,
               q_near: np.ndarray) -> bytes:
        """The Proposal `fill` makes, serialized."""
        near, clear, dear = self.fields(len(copy))
        try:
            near[:] = obstacle_near
            clear.ravel()[:] = np.ravel(q_clear)  # (views of the frame: any shape of 4 values a copy)
            dear.ravel()[:] = np.ravel(q_near)
        except ValueError:  # (see _Frames)
            return _PROPOSAL_OUT.write({**_header_values(ns, self.msg.header.frame_id),
                                        "corner": self.msg.corner, "copy": copy,
                                        "obstacle_near": obstacle_near, "q_clear": q_clear, "q_near": q_near})
        return self.encode_fields(ns, copy)

    def _first(self, n: int) -> dict:
        z = np.zeros(n * N_ACTIONS)
        return {**_header_values(0, self.msg.header.frame_id), "corner": self.msg.corner,
                "copy": np.zeros(n, dtype=np.uint16), "obstacle_near": np.zeros(n, dtype=np.uint8),
                "q_clear": z, "q_near": z}


_PROPOSAL = _checked_reader(Proposal, {"obstacle_near": 1, "q_clear": N_ACTIONS, "q_near": N_ACTIONS})
_PROPOSAL_OUT = cdr.Writer(_layout(Proposal))


@_shared
def decode_proposal(msg: Proposal | bytes) -> ProposalBatch:
    r = _record(msg, Proposal, _PROPOSAL)
    corner = int(r["corner"])
    if not 0 <= corner < N_CORNERS:
        raise CodecError(f"corner must be 0, 1, 2 or 3, got {corner}")
    copy = _copies(r)
    n = len(copy)
    near, q_clear, q_near = r["obstacle_near"], r["q_clear"], r["q_near"]
    problem = _proposal_problem(near, q_clear, q_near)
    if problem == _NOT_FINITE:
        _refuse_not_finite(r, ("q_clear", "q_near"))
    if problem == _FLAGS:
        _refuse_flags(r, ("obstacle_near",))
    return ProposalBatch(_stamp(r), corner, copy, near.view(np.bool_), q_clear.reshape(n, N_ACTIONS),
                         q_near.reshape(n, N_ACTIONS))


# -- direction -------------------------------------------------------------------------------------
@dataclass(slots=True)
class DirectionBatch:
    stamp: int
    copy: np.ndarray  # (N,) int64
    direction: np.ndarray  # (N,) float64, rad; NaN for a copy whose episode ended


class DirectionWriter:
    def __init__(self) -> None:
        self.msg = Direction()
        self.msg.header.frame_id = names.MAP_FRAME
        self._frames = _Frames(_DIRECTION_OUT, self._first, ("copy", "direction"))

    def fill(self, ns: int, copy: np.ndarray, direction: np.ndarray) -> Direction:
        set_stamp(self.msg.header.stamp, ns)
        self.msg.copy = _put(copy, np.uint16, "H")
        self.msg.direction = _put(direction, np.float64, "d")
        return self.msg

    def encode(self, ns: int, copy: np.ndarray, direction: np.ndarray) -> bytes:
        """The Direction `fill` makes, serialized."""
        frame, sec, nanosec, copies, directions = self._frames.fields(len(copy))
        try:
            directions[:] = direction
        except ValueError:  # (see _Frames)
            return _DIRECTION_OUT.write({**_header_values(ns, names.MAP_FRAME), "copy": copy,
                                         "direction": direction})
        _put_stamp(sec, nanosec, ns)
        copies[:] = copy
        return frame.tobytes()

    @staticmethod
    def _first(n: int) -> dict:
        return {**_header_values(0, names.MAP_FRAME), "copy": np.zeros(n, dtype=np.uint16),
                "direction": np.zeros(n)}


_DIRECTION = _checked_reader(Direction, {"direction": 1})
_DIRECTION_OUT = cdr.Writer(_layout(Direction))


@_shared
def decode_direction(msg: Direction | bytes) -> DirectionBatch:
    r = _record(msg, Direction, _DIRECTION)
    copy = _copies(r)
    direction = r["direction"]
    if _any_infinite(direction):
        raise CodecError("direction holds infinite values")
    return DirectionBatch(_stamp(r), copy, direction)


# -- command ---------------------------------------------------------------------------------------
@dataclass(slots=True)
class CommandBatch:
    stamp: int
    copy: np.ndarray  # (N,) int64
    push: np.ndarray  # (N, 4) int64: each corner's action 0..3
    obstacle_near: np.ndarray  # (N, 4) bool: the bit each corner told (a corner hears the other three's OR)
    force: float


class CommandWriter:
    def __init__(self, force: float = 1.0) -> None:
        self.msg = Command()
        self.msg.header.frame_id = names.MAP_FRAME
        self.msg.force = float(force)
        self._frames = _Frames(_COMMAND_OUT, self._first, ("copy", "push", "obstacle_near"))

    def fill(self, ns: int, copy: np.ndarray, push: np.ndarray, obstacle_near: np.ndarray) -> Command:
        set_stamp(self.msg.header.stamp, ns)
        self.msg.copy = _put(copy, np.uint16, "H")
        self.msg.push = _put(push, np.uint8, "B")
        self.msg.obstacle_near = _put(obstacle_near, np.uint8, "B")
        return self.msg

    def encode(self, ns: int, copy: np.ndarray, push: np.ndarray, obstacle_near: np.ndarray) -> bytes:
        """The Command `fill` makes, serialized."""
        frame, sec, nanosec, copies, pushes, near = self._frames.fields(len(copy))
        try:
            pushes[:] = np.ravel(push)
            near[:] = np.ravel(obstacle_near)
        except ValueError:  # (see _Frames)
            return _COMMAND_OUT.write({**_header_values(ns, names.MAP_FRAME), "copy": copy, "push": push,
                                       "obstacle_near": obstacle_near, "force": self.msg.force})
        _put_stamp(sec, nanosec, ns)
        copies[:] = copy
        return frame.tobytes()

    def _first(self, n: int) -> dict:
        z = np.zeros(n * N_CORNERS, dtype=np.uint8)
        return {**_header_values(0, names.MAP_FRAME), "copy": np.zeros(n, dtype=np.uint16), "push": z,
                "obstacle_near": z, "force": self.msg.force}


_COMMAND = _checked_reader(Command, {"push": N_CORNERS, "obstacle_near": N_CORNERS})
_COMMAND_OUT = cdr.Writer(_layout(Command))


@_shared
def decode_command(msg: Command | bytes) -> CommandBatch:
    r = _record(msg, Command, _COMMAND)
    copy = _copies(r)
    n = len(copy)
    raw_push, near = r["push"], r["obstacle_near"]
    problem = _command_problem(raw_push, near, N_ACTIONS)
    if problem == _PUSHES:
        bad = int(np.flatnonzero(raw_push >= N_ACTIONS)[0])
        raise CodecError(f"push of corner {bad % N_CORNERS} (copy {int(copy[bad // N_CORNERS])}) must be "
                         f"0, 1, 2 or 3, got {int(raw_push[bad])}")
    if problem == _FLAGS:
        _refuse_flags(r, ("obstacle_near",))
    force = float(r["force"])
    if not math.isfinite(force) or force < 0:
        raise CodecError(f"force must be a finite number >= 0, got {force:g}")
    return CommandBatch(_stamp(r), copy, raw_push.astype(np.int64).reshape(n, N_CORNERS),
                        near.view(np.bool_).reshape(n, N_CORNERS), force)


def _warm_up() -> None:
    """Compile (or load from numba's cache) the value checks when the codec is imported, before any node
    runs: a node's first message must not wait for them (a corner's late first proposal would be decided
    without). The arrays are of the types a record's fields have (1-d, contiguous)."""
    flag, number = np.zeros(1, dtype=np.uint8), np.zeros(1)
    _observation_problem(flag, flag, flag, flag, flag, flag, number, number, number, number,
                         np.zeros(RAYS, dtype=np.float32))
    _proposal_problem(flag, np.zeros(N_ACTIONS), np.zeros(N_ACTIONS))
    _command_problem(np.zeros(N_CORNERS, dtype=np.uint8), np.zeros(N_CORNERS, dtype=np.uint8), N_ACTIONS)
    _any_infinite(number)


_warm_up()


def same_copies(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two batches hold the same copies: an answer and the observation it answers. Arrays of one
    type (the decoders' int64) by their bytes: np.array_equal costs several numpy calls."""
    if a.dtype == b.dtype:
        return a.tobytes() == b.tobytes()
    return bool(np.array_equal(a, b))


def joint_actions(push: np.ndarray) -> np.ndarray:
    """(N, 4) corner actions -> (N,) joint action indices sum a_i 4^i (piano_sim.physics)."""
    push = np.ascontiguousarray(push, dtype=np.int64)
    if push.ndim != 2 or push.shape[1] != N_CORNERS:
        raise ValueError(f"pushes of shape {push.shape}, not (N, {N_CORNERS})")
    return _joint_actions(push)


@numba.njit(cache=True, nogil=True)
def _joint_actions(push):
    out = np.empty(push.shape[0], dtype=np.int64)
    for n in range(push.shape[0]):
        out[n] = push[n, 0] + 4 * push[n, 1] + 16 * push[n, 2] + 64 * push[n, 3]
    return out


# -- episode statistics ----------------------------------------------------------------------------
@dataclass(slots=True)
class EpisodeStatsRecord:
    stamp: int
    copy: int
    episode: int
    steps: int
    collisions: int
    reached: bool
    learning: bool
    path_length: float


def episode_stats_message(record: EpisodeStatsRecord) -> EpisodeStats:
    msg = EpisodeStats()
    msg.header.frame_id = names.MAP_FRAME
    set_stamp(msg.header.stamp, record.stamp)
    msg.copy, msg.episode, msg.steps, msg.collisions = (int(record.copy), int(record.episode),
                                                        int(record.steps), int(record.collisions))
    msg.reached, msg.learning, msg.path_length = bool(record.reached), bool(record.learning), \
        float(record.path_length)
    return msg


# -- map -------------------------------------------------------------------------------------------
def map_message(world, ns: int = 0) -> OccupancyGrid:
    """nav_msgs/OccupancyGrid of a piano_sim OccupancyMap (row 0 = lowest y, as the message wants)."""
    msg = OccupancyGrid()
    msg.header.frame_id = names.MAP_FRAME
    set_stamp(msg.header.stamp, ns)
    set_stamp(msg.info.map_load_time, ns)
    msg.info.resolution = float(world.resolution)
    msg.info.width, msg.info.height = int(world.cols), int(world.rows)
    msg.info.origin.position.x, msg.info.origin.position.y = float(world.origin_x), float(world.origin_y)
    msg.info.origin.orientation.w = 1.0
    msg.data = array.array("b", np.ascontiguousarray(world.occupancy_values(), dtype=np.int8).tobytes())
    return msg


def map_extent(msg: OccupancyGrid) -> tuple[float, float, float, float, float]:
    """-> (origin_x, origin_y, width, height, resolution) in world units."""
    info = msg.info
    res = info.resolution
    values = (info.origin.position.x, info.origin.position.y, res)
    if not all(math.isfinite(v) for v in values) or not res > 0 or info.width < 1 or info.height < 1:
        raise CodecError("map info is not a usable grid (resolution, size or origin)")
    if len(msg.data) != info.width * info.height:
        raise CodecError(f"map data has {len(msg.data)} cells, expected {info.width * info.height}")
    return values[0], values[1], info.width * res, info.height * res, res
