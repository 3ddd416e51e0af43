"""The recorder node: raw subscriptions to the graph's topics, written to a rosbag2 MCAP bag.

    python -m piano_recorder.recorder_node --ros-args -p output:=runs/bag1
    ros2 run piano_recorder recorder_node --ros-args -p output:=runs/bag1 -p topics:="['/clock']"

It publishes nothing on the graph's topics (with `progress_topic` set, how far it has taken, for the
simulator's flow control: docs/recording.md). SIGINT and SIGTERM finish the bag (summary and
metadata.yaml); after SIGKILL, `bag repair DIR` rebuilds it. The bag logic is in bag.py.

Batch topics (piano_interfaces' Observation, Proposal, Direction, Command) are cut down to the
copies in parameter `copies` ([0] by default, [-1] = all), and with `record_every` N > 1 to the
copies whose episode is a multiple of N (episode_filter.py, batch.py).

The recorded topics' messages are taken in batches, every `take_period` s, and not one callback
per message: the executor never waits on those subscriptions, their messages wait in the
middleware's queue (every one of a reliable topic: KEEP_ALL) and a timer takes them (at most
SUBSCRIPTION_DEPTH per topic and take). Waking for each
message cost twice the CPU per message (docs/BENCHMARKS.md, "Taking messages"), and the graph
sends eleven per step. The log time is the middleware's receive time of each message.
"""

from __future__ import annotations

import importlib
import sys
import time
from collections.abc import Iterable

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_check_compatible

from piano_contract import health, runtime
from piano_contract.batching import TakenByTimer, take_in_order

from .bag import BagError, BagWriter, DiskFullError
from .batch import BatchError, batch_layout
from .episode_filter import EPISODE_TOPIC, EpisodeFilter
from .qos import dump_profiles
from .schema import leading_sequence_stamp, leading_stamp, split_type_name
from .stamp import cdr_first_element_stamp_ns, cdr_leading_stamp_ns

NODE_NAME = "piano_recorder"
SUBSCRIPTION_DEPTH = 1000
ALL_COPIES = [-1]  # parameter copies: every copy
# Recorded whole whatever record_every says: per-episode statistics, latched and slow topics (/clock
# ticks every clock_period of sim time, not every step).
KEEP_TOPICS = ["/piano/map", "/piano/episode_stats", "/piano/value", "/piano/viz/goal", "/clock", "/rosout",
               "/diagnostics"]


def message_class(type_name: str):
    package, namespace, name = split_type_name(type_name)
    return getattr(importlib.import_module(f"{package}.{namespace}"), name)


def request_qos(publisher_profiles: list[QoSProfile]) -> QoSProfile:
    """rosbag2's rule: reliable / transient_local only when every publisher offers it. A reliable
    topic's queue keeps every sample (KEEP_ALL): the recorder is not in lockstep with the graph and
    may fall behind it for a while (a busy machine), and a bounded queue would then drop the oldest
    messages unseen; a best-effort topic keeps the last SUBSCRIPTION_DEPTH, as it may lose them anyway."""
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in publisher_profiles)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publisher_profiles)
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if reliable else HistoryPolicy.KEEP_LAST, depth=SUBSCRIPTION_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class RecorderNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)

        def describe(text: str, kind: int, **extra) -> ParameterDescriptor:
            return ParameterDescriptor(description=text, type=kind, **extra)

        self.declare_parameter("output", "", describe(
            "bag folder to create (required; must not exist or be empty)", ParameterType.PARAMETER_STRING,
            read_only=True))
        self.declare_parameter("topics", Parameter.Type.STRING_ARRAY, ParameterDescriptor(
            description="topics to record; unset or empty = every topic discovered", read_only=True))
        self.declare_parameter("exclude_topics", ["/parameter_events"], describe(
            "topics never recorded", ParameterType.PARAMETER_STRING_ARRAY, read_only=True))
        self.declare_parameter("discovery_period", 0.2, describe(
            "seconds between looks at the graph for new topics (> 0)", ParameterType.PARAMETER_DOUBLE,
            read_only=True))
        self.declare_parameter("max_bag_size", 0, describe(
            "split to a new .mcap after this many bytes (0 = never)", ParameterType.PARAMETER_INTEGER,
            read_only=True))
        self.declare_parameter("max_bag_duration", 0.0, describe(
            "split to a new .mcap after this many seconds of receive time (0 = never)",
            ParameterType.PARAMETER_DOUBLE, read_only=True))
        self.declare_parameter("take_period", 0.05, describe(
            "seconds between takes of the recorded topics' queued messages (> 0; each take takes at "
            f"most {SUBSCRIPTION_DEPTH} messages per topic)",
            ParameterType.PARAMETER_DOUBLE, read_only=True))
        self.declare_parameter("flush_period", 1.0, describe(
            "seconds between forced chunk ends, bounding what a SIGKILL can lose (0 = chunk size only)",
            ParameterType.PARAMETER_DOUBLE, read_only=True))
        self.declare_parameter("record_every", 1, describe(
            "record the step-rate topics of every N-th episode only (a copy's slice when its episode % N "
            f"== 0, episodes from {EPISODE_TOPIC}; other topics by the smallest chosen copy's); "
            "keep_topics are always recorded whole (1 = everything)",
            ParameterType.PARAMETER_INTEGER, read_only=True))
        self.declare_parameter("copies", [0], describe(
            "copies of the world recorded on the batch topics (Observation, Proposal, Direction, Command): "
            "each message keeps only these copies' slices, and is not written when it holds none; "
            "[-1] = every copy", ParameterType.PARAMETER_INTEGER_ARRAY, read_only=True))
        self.declare_parameter("progress_topic", "", describe(
            "after each take, publish there (builtin_interfaces/Time) the stamp of the newest message of "
            "progress_of taken so far, so that a publisher can wait for the recorder (empty: publish "
            "nothing)", ParameterType.PARAMETER_STRING, read_only=True))
        self.declare_parameter("progress_of", "/piano/observation", describe(
            "the recorded topic whose stamps progress_topic reports", ParameterType.PARAMETER_STRING,
            read_only=True))
        self.declare_parameter("keep_topics", KEEP_TOPICS, describe(
            "topics recorded whole even with record_every > 1", ParameterType.PARAMETER_STRING_ARRAY,
            read_only=True))
        self.add_on_set_parameters_callback(lambda _: SetParametersResult(successful=False))

        get = self.get_parameter
        output = get("output").value
        topics = self.get_parameter_or("topics", Parameter("topics", Parameter.Type.STRING_ARRAY, []))
        self.wanted = [t for t in (topics.value or []) if t]
        self.excluded = set(t for t in get("exclude_topics").value if t)
        discovery_period = float(get("discovery_period").value)
        max_bag_size = int(get("max_bag_size").value)
        max_bag_duration = float(get("max_bag_duration").value)
        flush_period = float(get("flush_period").value)
        take_period = float(get("take_period").value)
        record_every = int(get("record_every").value)
        if not output:
            raise ValueError("parameter 'output' (the bag folder) is required")
        if discovery_period <= 0:
            raise ValueError("parameter 'discovery_period' must be > 0")
        if take_period <= 0:
            raise ValueError("parameter 'take_period' must be > 0")
        if max_bag_size < 0 or max_bag_duration < 0 or flush_period < 0:
            raise ValueError("max_bag_size, max_bag_duration and flush_period must be >= 0")
        if record_every < 1:
            raise ValueError("parameter 'record_every' must be >= 1")
        copies = parse_copies(get("copies").value)
        keep_topics = [t for t in get("keep_topics").value if t]
        episode_filter = EpisodeFilter(record_every, keep_topics, copies=copies)
        self.episode_filter = episode_filter if episode_filter.active else None
        self._unreadable = 0  # batch messages written whole because they could not be cut (logged)

        self.progress_of = get("progress_of").value
        self.progress_pub = None
        self.taken_stamp = -1  # the newest stamp of progress_of taken
        if get("progress_topic").value:
            from builtin_interfaces.msg import Time

            self.progress_pub = self.create_publisher(Time, get("progress_topic").value, QoSProfile(
                depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE))
            self._progress = Time()
        self.bag = BagWriter(output, max_bag_size=max_bag_size,
                             max_bag_duration_ns=int(max_bag_duration * 1e9))
        self.failed: str | None = None
        self._recorded: dict[str, object] = {}  # topic -> subscription, in the TakenByTimer group
        self._stamped: dict[str, bool] = {}  # topic -> its type starts with a stamp (leading_stamp)
        # topic -> its type starts with a sequence of stamped messages (a MarkerArray: the first
        # marker's stamp tells record_every the message's step; its publish time stays the receive time)
        self._element_stamped: dict[str, bool] = {}
        self._taken_group = TakenByTimer()
        clock = self.get_clock()
        # receive time: the middleware's (system clock), or the ROS clock with use_sim_time
        self._sim_now = (lambda: clock.now().nanoseconds) if get("use_sim_time").value else None
        self.received: dict[str, int] = {}  # messages taken per topic (before record_every's filter)
        from std_srvs.srv import Trigger

        # ~/status: message = JSON of `received`, so that a bringup can stop the recorder once it has
        # taken every message of the run (and not just after a guessed delay)
        self.create_service(Trigger, "~/status", self._on_status)
        self.create_timer(discovery_period, self.discover)
        self.create_timer(take_period, self.take, clock=health.steady_clock())
        if flush_period > 0:
            self.create_timer(flush_period, self.flush)
        self.get_logger().info(
            f"recording {'all topics' if not self.wanted else ', '.join(self.wanted)} to {output}; "
            f"copies {'all' if copies is None else ', '.join(map(str, copies))}; record_every {record_every}")
        self.discover()

    def discover(self) -> None:
        if self.failed:
            return
        for name, types in self.get_topic_names_and_types():
            if name in self._recorded or name in self.excluded:
                continue
            if self.wanted and name not in self.wanted:
                continue
            publishers = [p for p in self.get_publishers_info_by_topic(name)
                          if p.node_name != NODE_NAME or p.node_namespace != self.get_namespace()]
            if not publishers:
                continue  # the QoS to ask for comes from the publishers
            type_name = types[0]
            if len(types) > 1:
                self.get_logger().warning(f"{name} has several types {types}; recording {type_name}")
            try:
                msg_type = message_class(type_name)
                self.bag.add_topic(name, type_name, dump_profiles([p.qos_profile for p in publishers]))
            except (ImportError, AttributeError, LookupError, ValueError) as err:
                self.get_logger().error(f"cannot record {name} ({type_name}): {err}")
                self.excluded.add(name)
                continue
            qos = request_qos([p.qos_profile for p in publishers])
            self._stamped[name] = leading_stamp(type_name)
            self._element_stamped[name] = not self._stamped[name] and leading_sequence_stamp(type_name)
            if self.episode_filter is not None:
                try:
                    layout = batch_layout(type_name)
                except (LookupError, BatchError, ValueError) as err:
                    self.get_logger().warning(f"{name} ({type_name}) is recorded with all its copies: {err}")
                    layout = None
                self.episode_filter.add_topic(name, layout)
            self._recorded[name] = self.create_subscription(
                msg_type, name, lambda _data: None, qos, raw=True, callback_group=self._taken_group)
            self.get_logger().info(
                f"recording {name} [{type_name}] {qos.reliability.name.lower()}/"
                f"{qos.durability.name.lower()}")

    def take(self) -> None:
        """Every message queued on the recorded topics, written in the order they were received."""
        if self.failed:
            return
        batch = take_in_order(self._recorded.items(), SUBSCRIPTION_DEPTH, raw=True)
        received_now = self._sim_now() if self._sim_now is not None else None
        for received, topic, data in batch:
            self._on_message(topic, data, received if received_now is None else received_now)
        if self.progress_pub is not None and self.taken_stamp >= 0:
            self._progress.sec, self._progress.nanosec = divmod(self.taken_stamp, 1_000_000_000)
            self.progress_pub.publish(self._progress)

    def _on_message(self, topic: str, data: bytes, received: int) -> None:
        if self.failed:
            return
        published = cdr_leading_stamp_ns(data) if self._stamped[topic] else None
        self.received[topic] = self.received.get(topic, 0) + 1
        if topic == self.progress_of and published is not None and published > self.taken_stamp:
            self.taken_stamp = published
        if self.episode_filter is None:
            self._write(topic, data, received, published)
            return
        stamp = cdr_first_element_stamp_ns(data) if self._element_stamped[topic] else published
        self._write_all(self.episode_filter.offer((topic, data, received, published), stamp))
        if self.episode_filter.unreadable != self._unreadable:
            self._unreadable = self.episode_filter.unreadable
            self.get_logger().warning(
                f"recorded a batch message whole, unable to cut it to the chosen copies "
                f"({self._unreadable} so far): {self.episode_filter.last_error}", throttle_duration_sec=5.0)

    def _on_status(self, _request, response):
        import json

        response.success = self.failed is None
        response.message = json.dumps(self.received) if self.failed is None else self.failed
        return response

    def _write(self, topic: str, data: bytes, received: int, published: int | None) -> None:
        try:
            self.bag.write(topic, data, received, received if published is None else published)
        except BagError as err:
            self._stop(str(err), disk_full=isinstance(err, DiskFullError))

    def _write_all(self, messages) -> None:
        for message in messages:
            if self.failed:
                return
            self._write(*message)

    def flush(self) -> None:
        if self.failed:
            return
        if self.episode_filter is not None:  # step-rate messages whose record never came
            self._write_all(self.episode_filter.expire(self.get_clock().now().nanoseconds, 2_000_000_000))
        try:
            self.bag.flush()
        except BagError as err:
            self._stop(str(err), disk_full=isinstance(err, DiskFullError))

    def _stop(self, message: str, *, disk_full: bool) -> None:
        self.failed = message
        self.get_logger().error(message)
        for subscription in self._recorded.values():
            self.destroy_subscription(subscription)
        self._recorded.clear()
        if rclpy.ok(context=self.context):
            rclpy.try_shutdown(context=self.context)

    def close(self) -> None:
        """Finish the bag (idempotent), with the messages still queued."""
        try:
            self.take()
        except Exception as err:  # noqa: BLE001 - the bag is finished whatever the middleware says
            print(f"recorder_node: the messages still queued were not taken: {err}", file=sys.stderr)
        if self.episode_filter is not None and not self.failed:
            self._write_all(self.episode_filter.expire(0, -1))
        try:
            self.bag.close()
        except BagError as err:
            self.get_logger().error(str(err))
            self.failed = self.failed or str(err)


def parse_copies(values) -> list[int] | None:
    """Parameter `copies` -> the copy indices, sorted, or None for every copy ([-1])."""
    values = [int(v) for v in values]
    if values == ALL_COPIES:
        return None
    if not values:
        raise ValueError("parameter 'copies' is empty: give copy indices, or [-1] for every copy")
    if any(not 0 <= v <= 65535 for v in values) or len(set(values)) != len(values):
        raise ValueError(f"parameter 'copies' must hold distinct copy indices 0..65535 (or be [-1] for every "
                         f"copy), got {values}")
    return sorted(values)


def wait_until_recording(node: Node, topics: Iterable[str], timeout: float,
                         recorder_name: str = NODE_NAME) -> bool:
    """True once, for every topic, the recorder has a subscription that every publisher of the
    topic can match (compatible QoS), as seen in `node`'s view of the graph; False on timeout.

    The check runs on the graph (discovery data); call it from a node that is being spun or not,
    it only reads the graph. DDS matching itself is not visible from a third node, so a short
    settle follows (one more pass after all topics look ready)."""
    pending = list(topics)
    deadline = time.monotonic() + timeout
    ready_passes = 0
    while True:
        missing = []
        for topic in pending:
            subs = [s for s in node.get_subscriptions_info_by_topic(topic) if s.node_name == recorder_name]
            pubs = [p for p in node.get_publishers_info_by_topic(topic) if p.node_name != recorder_name]
            if not subs or not pubs:
                missing.append(topic)
                continue
            compatible = all(
                qos_check_compatible(p.qos_profile, s.qos_profile)[0].name != "ERROR"
                for p in pubs for s in subs)
            if not compatible:
                missing.append(topic)
        if not missing:
            ready_passes += 1
            if ready_passes >= 2:
                return True
        else:
            ready_passes = 0
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.05)


def main(args: list[str] | None = None) -> int:
    rclpy.init(args=args)
    node = None
    status = 0
    try:
        node = RecorderNode()
        # It waits only on its timers and services (the recorded topics are taken by a timer), so
        # the SingleThreadedExecutor, whose wait set skips groups that cannot execute.
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        runtime.spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, BagError) as err:
        print(f"recorder_node: error: {err}", file=sys.stderr)
        status = 2
    finally:
        if node is not None:
            node.close()
            if node.failed:
                status = 1
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
