"""Each node's health on /diagnostics (diagnostic_msgs/DiagnosticArray), on a wall-clock timer.

Every node of the graph publishes, once per second of wall time (steady clock: sim time may stand
still when the graph is stuck), one DiagnosticStatus named `<node name>: messages` with the
number of dropped (malformed) messages per topic (level OK when none, WARN otherwise), plus any
status a node adds (`Health.set`): the intermediate agent and the corners report silent peers
there (docs/faults.md). A changed status is published at once, not at the next tick.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

DIAGNOSTICS_TOPIC = "/diagnostics"
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                             reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


def steady_clock() -> Clock:
    return Clock(clock_type=ClockType.STEADY_TIME)


class Health:
    """The node's statuses; `rejects` is its codec.Rejects."""

    def __init__(self, node, rejects, period: float = 1.0) -> None:
        self.node = node
        self.rejects = rejects
        self.name = node.get_name()
        self.extra: dict[str, tuple[bytes, str, dict[str, str]]] = {}
        self.pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        self.clock = steady_clock()
        self.wall = Clock(clock_type=ClockType.SYSTEM_TIME)
        self._last_total = -1
        self.timer = node.create_timer(period, self.publish, clock=self.clock)

    def set(self, key: str, level: bytes, message: str, values: dict[str, str] | None = None) -> None:
        """Add or change a status (`<node>: key`); published at once when it changed."""
        entry = (level, message, dict(values or {}))
        if self.extra.get(key) != entry:
            self.extra[key] = entry
            self.publish()

    def statuses(self) -> list[DiagnosticStatus]:
        by_topic = self.rejects.by_topic
        total = self.rejects.total
        level = OK if total == 0 else WARN
        text = "no message dropped" if total == 0 else f"{total} malformed message(s) dropped"
        out = [DiagnosticStatus(level=level, name=f"{self.name}: messages", message=text,
                                hardware_id=self.name,
                                values=[KeyValue(key=t, value=str(n)) for t, n in sorted(by_topic.items())])]
        for key, (lvl, message, values) in sorted(self.extra.items()):
            out.append(DiagnosticStatus(level=lvl, name=f"{self.name}: {key}", message=message,
                                        hardware_id=self.name,
                                        values=[KeyValue(key=k, value=v) for k, v in values.items()]))
        return out

    def publish(self) -> None:
        msg = DiagnosticArray()
        msg.header.stamp = self.wall.now().to_msg()  # wall time: sim time stands still when stuck
        msg.status = self.statuses()
        self.pub.publish(msg)
