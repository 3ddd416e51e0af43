"""Encoding and decoding of the contract's messages (docs/interfaces.md), shared by every node.

Message objects are built once and refilled in place (array.array fields are assigned without
rclpy's per-element checks). Decoders validate what comes in and raise CodecError with a
one-line reason; a node drops such a message, counts it (Rejects) and warns, throttled.
Also here: the QoS profiles, stamps <-> integer nanoseconds, yaw <-> quaternion, and the
declaration of validated, read-only node parameters. No rclpy Node is defined here.
"""

from __future__ import annotations

import array
import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
from geometry_msgs.msg import Point32, PolygonStamped, PoseStamped
from nav_msgs.msg import OccupancyGrid
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, LaserScan

from . import names
from .encoding import RAYS_PER_CORNER, SENSOR_RANGE

# -- QoS ---------------------------------------------------------------------------------------
# Depth 100, not 10: the lockstep nodes never have more than one message in flight, but the recorder
# and the viz node are not held in lockstep; on a busy machine (load 10 on 2 cores) a reliable writer
# keeping only 10 samples lost records for a starved recorder (docs/recording.md).
STEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
MAP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)

PUSH_ANGLES = (math.pi / 4, 3 * math.pi / 4, -3 * math.pi / 4, -math.pi / 4)  # body frame, actions 0..3
N_CORNERS = 4
N_ACTIONS = 4
STEP_INDEX = {name: i for i, name in enumerate(names.STEP_FIELDS)}
_STEP_NAMES = list(names.STEP_FIELDS)
_BIT_NAMES = list(names.BIT_FIELDS)
_PROPOSAL_NAMES = list(names.PROPOSAL_FIELDS)
_COMMAND_NAMES = list(names.COMMAND_FIELDS)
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


def observation_stamp_ns(k: int, period: int) -> int:
    """t_k = k * step_period, counting every observation of the run."""
    return k * period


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


# -- the step record ---------------------------------------------------------------------------
@dataclass(slots=True)
class StepRecord:
    stamp: int  # nanoseconds
    episode: int
    step: int
    x: float
    y: float
    theta: float
    collided: bool
    moved: bool
    reached: bool
    terminated: bool
    truncated: bool
    learning: bool
    done: bool
    path_length: float
    collisions: int

    @property
    def final(self) -> bool:
        """No command answers this record (end of an episode, or of the run)."""
        return self.terminated or self.truncated or self.done

    def values(self) -> list[float]:
        return [float(getattr(self, f)) for f in names.STEP_FIELDS]


class StepRecordWriter:
    """One reusable sensor_msgs/JointState for /piano/step."""

    def __init__(self) -> None:
        self.msg = JointState()
        self.msg.header.frame_id = names.MAP_FRAME
        self.msg.name = list(_STEP_NAMES)
        self.msg.position = array.array("d", [0.0] * len(_STEP_NAMES))
        self._values = self.msg.position  # the setter may copy: fill the message's own array

    def fill(self, ns: int, episode: int, step: int, x: float, y: float, theta: float, collided: bool,
             moved: bool, reached: bool, terminated: bool, truncated: bool, learning: bool, done: bool,
             path_length: float, collisions: int) -> JointState:
        set_stamp(self.msg.header.stamp, ns)
        v = self._values
        v[0], v[1], v[2], v[3], v[4] = episode, step, x, y, theta
        v[5], v[6], v[7], v[8], v[9] = collided, moved, reached, terminated, truncated
        v[10], v[11], v[12], v[13] = learning, done, path_length, collisions
        return self.msg


def _flag(value: float, field: str) -> bool:
    if value == 0.0:
        return False
    if value == 1.0:
        return True
    raise CodecError(f"field {field} must be 0 or 1, got {value:g}")


def _count(value: float, field: str) -> int:
    if value < 0 or value != int(value):
        raise CodecError(f"field {field} must be a whole number >= 0, got {value:g}")
    return int(value)


def _check_names(got, expected: list[str]) -> None:
    if list(got) != expected:
        raise CodecError(f"names {list(got)} are not {expected}")


def _finite(values, length: int, what: str):
    if len(values) != length:
        raise CodecError(f"{what} has {len(values)} values, expected {length}")
    if not math.isfinite(sum(values)):
        raise CodecError(f"{what} holds NaN or infinite values")
    return values


def decode_step(msg: JointState) -> StepRecord:
    _check_names(msg.name, _STEP_NAMES)
    p = _finite(msg.position, len(_STEP_NAMES), "position")
    return StepRecord(stamp_ns(msg.header.stamp), _count(p[0], "episode"), _count(p[1], "step"),
                      p[2], p[3], p[4], _flag(p[5], "collided"), _flag(p[6], "moved"), _flag(p[7], "reached"),
                      _flag(p[8], "terminated"), _flag(p[9], "truncated"), _flag(p[10], "learning"),
                      _flag(p[11], "done"), p[12], _count(p[13], "collisions"))


# -- bit, proposal, command -----------------------------------------------------------------------
class VectorWriter:
    """A reusable JointState with fixed names and `position` values (bit, proposal)."""

    def __init__(self, field_names, frame_id: str = "") -> None:
        self.msg = JointState()
        self.msg.header.frame_id = frame_id
        self.msg.name = list(field_names)
        self.msg.position = array.array("d", [0.0] * len(field_names))
        self._values = self.msg.position

    def fill(self, ns: int, values) -> JointState:
        set_stamp(self.msg.header.stamp, ns)
        self._values[:] = array.array("d", values)
        return self.msg


def bit_writer(corner: int) -> VectorWriter:
    return VectorWriter(names.BIT_FIELDS, names.corner_frame(corner))


def proposal_writer(corner: int) -> VectorWriter:
    return VectorWriter(names.PROPOSAL_FIELDS, names.corner_frame(corner))


def decode_bit(msg: JointState) -> tuple[int, int]:
    """-> (stamp ns, bit 0/1)."""
    _check_names(msg.name, _BIT_NAMES)
    p = msg.position
    if len(p) != 1:
        raise CodecError(f"position has {len(p)} values, expected 1")
    return stamp_ns(msg.header.stamp), int(_flag(p[0], "obstacle_near"))


def decode_proposal(msg: JointState) -> tuple[int, np.ndarray]:
    """-> (stamp ns, Q-values (4,) float64)."""
    _check_names(msg.name, _PROPOSAL_NAMES)
    p = _finite(msg.position, N_ACTIONS, "position")
    return stamp_ns(msg.header.stamp), np.array(p, dtype=np.float64)


class CommandWriter:
    """The reusable /piano/command: position = corner actions, velocity = push angles, effort = force."""

    def __init__(self, force: float = 1.0) -> None:
        self.msg = JointState()
        self.msg.header.frame_id = names.MAP_FRAME
        self.msg.name = list(_COMMAND_NAMES)
        self.msg.position = array.array("d", [0.0] * N_CORNERS)
        self.msg.velocity = array.array("d", [0.0] * N_CORNERS)
        self._actions, self._angles = self.msg.position, self.msg.velocity
        self.msg.effort = array.array("d", [float(force)] * N_CORNERS)

    def fill(self, ns: int, actions) -> JointState:
        set_stamp(self.msg.header.stamp, ns)
        for i in range(N_CORNERS):
            a = int(actions[i])
            self._actions[i] = a
            self._angles[i] = PUSH_ANGLES[a]
        return self.msg


def decode_command(msg: JointState) -> tuple[int, tuple[int, int, int, int]]:
    """-> (stamp ns, the four corners' actions). velocity and effort may be empty, else 4 finite."""
    _check_names(msg.name, _COMMAND_NAMES)
    p = _finite(msg.position, N_CORNERS, "position")
    actions = []
    for i, v in enumerate(p):
        a = int(v)
        if a != v or not 0 <= a < N_ACTIONS:
            raise CodecError(f"action of corner {i} must be 0, 1, 2 or 3, got {v:g}")
        actions.append(a)
    for field in ("velocity", "effort"):
        values = getattr(msg, field)
        if len(values):
            _finite(values, N_CORNERS, field)
    return stamp_ns(msg.header.stamp), tuple(actions)  # type: ignore[return-value]


# -- scans -----------------------------------------------------------------------------------------
class ScanWriter:
    """A reusable sensor_msgs/LaserScan of one corner's five rays."""

    def __init__(self, corner: int, range_max: float = SENSOR_RANGE) -> None:
        msg = LaserScan()
        msg.header.frame_id = names.corner_frame(corner)
        msg.angle_min, msg.angle_max, msg.angle_increment = -math.pi / 2, math.pi / 2, math.pi / 4
        msg.range_min, msg.range_max = 0.0, float(range_max)
        msg.ranges = array.array("f", [0.0] * RAYS_PER_CORNER)
        self._ranges = msg.ranges
        self.msg = msg

    def fill(self, ns: int, ranges) -> LaserScan:
        """ranges: the corner's five float32 ranges (inf = nothing within range_max)."""
        set_stamp(self.msg.header.stamp, ns)
        self._ranges[:] = array.array("f", np.asarray(ranges, dtype=np.float32).tobytes())
        return self.msg


def decode_scan(msg: LaserScan) -> tuple[int, np.ndarray]:
    """-> (stamp ns, five float32 ranges). inf is allowed (nothing in range); NaN and < 0 are not."""
    r = msg.ranges
    if len(r) != RAYS_PER_CORNER:
        raise CodecError(f"ranges has {len(r)} values, expected {RAYS_PER_CORNER}")
    ranges = np.array(r, dtype=np.float32)
    if np.isnan(ranges).any() or (ranges < 0).any():
        raise CodecError("ranges holds NaN or negative values")
    return stamp_ns(msg.header.stamp), ranges


# -- pose, direction, footprint, map ------------------------------------------------------------
class PoseWriter:
    """A reusable geometry_msgs/PoseStamped in frame map (pose of the object, or the direction)."""

    def __init__(self) -> None:
        self.msg = PoseStamped()
        self.msg.header.frame_id = names.MAP_FRAME

    def fill(self, ns: int, x: float, y: float, yaw: float) -> PoseStamped:
        set_stamp(self.msg.header.stamp, ns)
        p, q = self.msg.pose.position, self.msg.pose.orientation
        p.x, p.y = float(x), float(y)
        q.x, q.y, q.z, q.w = yaw_to_quaternion(yaw)
        return self.msg


def decode_pose(msg: PoseStamped) -> tuple[int, float, float, float]:
    """-> (stamp ns, x, y, yaw)."""
    p, q = msg.pose.position, msg.pose.orientation
    if not (math.isfinite(p.x) and math.isfinite(p.y)):
        raise CodecError("position is not finite")
    return stamp_ns(msg.header.stamp), p.x, p.y, quaternion_to_yaw(q.x, q.y, q.z, q.w)


class FootprintWriter:
    """A reusable geometry_msgs/PolygonStamped of the object's four corners, frame map."""

    def __init__(self) -> None:
        self.msg = PolygonStamped()
        self.msg.header.frame_id = names.MAP_FRAME
        self.msg.polygon.points = [Point32() for _ in range(N_CORNERS)]
        self._points = self.msg.polygon.points

    def fill(self, ns: int, corners: np.ndarray) -> PolygonStamped:
        set_stamp(self.msg.header.stamp, ns)
        for point, (x, y) in zip(self._points, corners.tolist(), strict=True):
            point.x, point.y = x, y
        return self.msg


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


# -- parameters --------------------------------------------------------------------------------------
class ParameterError(ValueError):
    """A node parameter that cannot be used; str() is one line naming it and the reason."""


def read_tables_parameter(name: str, path: str) -> dict[str, np.ndarray]:
    """The arrays of the .npz a node's tables parameter names; a ParameterError naming it if unreadable."""
    try:
        data = np.load(path, allow_pickle=False)
        if not hasattr(data, "files"):
            raise ValueError("not an .npz archive")
        with data:
            return {k: np.array(data[k]) for k in data.files}
    except (OSError, ValueError) as exc:
        raise ParameterError(f"parameter {name} = {path!r} refused: cannot read an .npz of tables "
                             f"({type(exc).__name__}: {exc})") from None


def save_tables_file(path: str, tables: dict[str, np.ndarray]) -> None:
    """Write a node's tables to an .npz at path, whole or not at all (a temporary file, renamed)."""
    from pathlib import Path

    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(target.name + ".tmp.npz")
    np.savez(tmp, **tables)
    tmp.replace(target)


def declare(node, name: str, default: Any, description: str, *, int_range: tuple[int, int] | None = None,
            float_range: tuple[float, float] | None = None) -> Any:
    """Declare a read-only-at-run-time parameter with a description (and range); return its value.

    A value of the wrong type or outside the range raises ParameterError naming the parameter.
    """
    descriptor = ParameterDescriptor(description=description)
    if int_range is not None:
        descriptor.integer_range = [IntegerRange(from_value=int_range[0], to_value=int_range[1], step=1)]
    if float_range is not None:
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(float_range[0]),
                                                              to_value=float(float_range[1]), step=0.0)]
    try:
        value = node.declare_parameter(name, default, descriptor).value
    except Exception as exc:  # noqa: BLE001 - rclpy raises several types; all mean "refused"
        given = node._parameter_overrides.get(name)  # noqa: SLF001 - to name the refused value
        shown = f" = {given.value!r}" if given is not None else ""
        expected = (f"an integer in {int_range[0]}..{int_range[1]}" if int_range else
                    f"a number in [{float_range[0]:g}, {float_range[1]:g}]" if float_range else
                    f"of type {type(default).__name__}")
        raise ParameterError(f"parameter {name}{shown} refused: must be {expected} "
                             f"({type(exc).__name__})") from None
    return value


def refuse_changes(node, owned: list[str]):
    """on-set-parameters callback: every parameter in owned is fixed once the node runs."""
    owned_set = set(owned)

    def callback(params) -> SetParametersResult:
        for p in params:
            if p.name in owned_set:
                return SetParametersResult(successful=False, reason=f"parameter {p.name} is fixed at start "
                                           "(restart the node to change it)")
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(callback)
    return callback


# -- executor ----------------------------------------------------------------------------------------
def make_executor():
    """rclpy's EventsExecutor, or the SingleThreadedExecutor when it cannot be made."""
    try:
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    except Exception:  # noqa: BLE001 - any failure: the standard executor works everywhere
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor()


def spin(executor, context=None) -> None:
    """Spin until the context shuts down. spin_once in a loop, not spin(): on this machine's Jazzy
    wheels EventsExecutor.spin() busy-waits (~50% of a core when idle) and ignores SIGINT/SIGTERM,
    while spin_once(timeout) sleeps when idle and returns once rclpy's signal handler shut down."""
    import rclpy

    while rclpy.ok(context=context):
        executor.spin_once(timeout_sec=0.2)


def run_node(factory, name: str, args=None, executor_factory=None) -> int:
    """The body of every node executable's main(): init, build the node, spin, shut down.

    A ParameterError is one fatal line and exit status 2; Ctrl-C and an external shutdown end
    quietly. A node may offer `save()` (called before it is destroyed: tables are saved at
    shutdown) and `exit_code` (the status it wants, e.g. after refusing a tables file).
    `executor_factory`: the executor to spin it on (default make_executor(): the EventsExecutor).
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = factory()
        executor = (executor_factory or make_executor)()
        executor.add_node(node)
        spin(executor)
    except ParameterError as exc:
        rclpy.logging.get_logger(name).fatal(str(exc))
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise  # a real error; when shut down by a signal during start-up, exit quietly
    finally:
        if node is not None:
            code = code or getattr(node, "exit_code", 0)
            if hasattr(node, "save"):
                node.save()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
