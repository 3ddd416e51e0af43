"""rclpy's own cost per message on this machine, with no project node: what the node graph's
targets (1,000 steps/s as separate processes, 4,000 composed) require of the middleware alone.
--write updates the "rclpy floor" section of docs/BENCHMARKS.md.

    . scripts/setup.sh && .venv/bin/python bench/bench_rclpy_floor.py --write

Timed, for the EventsExecutor and the SingleThreadedExecutor, spinning with spin_once(timeout) as
our nodes do (piano_contract.runtime.spin):
- in one process: publish of a reused sensor_msgs/JointState (4 names/positions) with no
  subscriber; publish -> callback rounds with 1, 3 and 7 subscriptions (publish, then spin_once
  until every callback ran); the same for a LaserScan with 5 ranges (0 and 1 subscriptions);
- across two processes: JointState ping-pong (2 hops per round trip), after discovery matched both
  sides and a warm-up.
Every figure is the median of --reps timed batches of --count messages. A random ROS_DOMAIN_ID in
100..200 and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST keep the run apart from others.
"""

from __future__ import annotations

import argparse
import array
import datetime
import os
import random
import re
import signal
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from benchlib import DOC, machine, provenance, write_section

HEADING = "rclpy floor"
AFTER = "Node graph"  # the section this one follows
PUBLISHES, DELIVERIES, HOPS = 18, 40, 4  # one step of the graph (docs/BENCHMARKS.md, "Node graph")
TARGETS = {"separate": 1000.0, "composed": 4000.0}
FANOUTS = (1, 3, 7)
EXECUTORS = {"events": "EventsExecutor", "single": "SingleThreadedExecutor"}
TIMEOUT = 10.0  # s without the awaited message: the measurement failed


# -- rclpy set-up -------------------------------------------------------------------------------
def isolate() -> None:
    """A random domain in 100..200 and localhost-only discovery, inherited by the pong process."""
    os.environ["ROS_DOMAIN_ID"] = str(random.randint(100, 200))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


def qos() -> Any:
    """The project's STEP_QOS: reliable, keep last 100, volatile."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def joint_state() -> Any:
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.header.frame_id = "map"
    msg.name = ["a", "b", "c", "d"]
    msg.position = array.array("d", [0.5, 1.0, 0.0, 1.0])
    return msg


def laser_scan() -> Any:
    from sensor_msgs.msg import LaserScan

    msg = LaserScan()
    msg.header.frame_id = "corner0"
    msg.angle_increment, msg.range_max = 0.1, 2.0
    msg.ranges = array.array("f", [1.0, 1.5, 2.0, 0.5, 1.0])
    return msg


MESSAGES: dict[str, Callable[[], Any]] = {"JointState": joint_state, "LaserScan": laser_scan}


class Session:
    """An rclpy context of its own (so tests can use it beside other rclpy users), one node and one
    executor of the given kind."""

    def __init__(self, kind: str) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.experimental import EventsExecutor

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")))
        self.node = rclpy.create_node(f"floor_{os.getpid()}", context=self.context)
        make = EventsExecutor if kind == "events" else SingleThreadedExecutor
        self.executor = make(context=self.context)
        self.executor.add_node(self.node)

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)

    def spin_until(self, done: Callable[[], bool]) -> None:
        deadline = time.monotonic() + TIMEOUT
        while not done():
            self.executor.spin_once(timeout_sec=1.0)
            if time.monotonic() > deadline:
                raise TimeoutError("the awaited message did not arrive")


@dataclass
class Timing:
    """µs per message of each timed batch: wall time, and CPU time of this process (all its threads,
    the middleware's included)."""

    wall: list[float] = field(default_factory=list)
    cpu: list[float] = field(default_factory=list)

    @property
    def median(self) -> float:
        return statistics.median(self.wall)


def _batches(reps: int, count: int, one: Callable[[], None]) -> Timing:
    """Times reps batches of count calls of one()."""
    out = Timing()
    for _ in range(reps):
        wall, cpu = time.perf_counter(), time.process_time()
        for _ in range(count):
            one()
        out.wall.append((time.perf_counter() - wall) / count * 1e6)
        out.cpu.append((time.process_time() - cpu) / count * 1e6)
    return out


# -- in one process -----------------------------------------------------------------------------
def measure_in_process(kind: str, message: str, subscribers: int, count: int, reps: int) -> Timing:
    """µs per publish of `message` with `subscribers` subscriptions in this process, each round
    spun with spin_once until every callback ran; with 0 subscribers, the publish alone."""
    with Session(kind) as s:
        msg = MESSAGES[message]()
        topic = f"floor_{message.lower()}"
        pub = s.node.create_publisher(type(msg), topic, qos())
        got = [0]

        def callback(_msg: Any) -> None:
            got[0] += 1

        for _ in range(subscribers):
            s.node.create_subscription(type(msg), topic, callback, qos())
        s.spin_until(lambda: pub.get_subscription_count() == subscribers)

        def one() -> None:
            target = got[0] + subscribers
            pub.publish(msg)
            while got[0] < target:
                s.executor.spin_once(timeout_sec=1.0)

        _batches(1, max(count // 5, 1), one)  # warm-up
        return _batches(reps, count, one)


# -- across two processes -----------------------------------------------------------------------
def pong(kind: str) -> None:
    """The other process: echo every JointState on floor_ping to floor_pong until SIGINT."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    with Session(kind) as s:
        out = s.node.create_publisher(type(joint_state()), "floor_pong", qos())
        sub = s.node.create_subscription(type(joint_state()), "floor_ping", out.publish, qos())
        while out.get_subscription_count() == 0 or sub.get_publisher_count() == 0:
            time.sleep(0.02)
        print("ready", flush=True)
        try:
            while rclpy.ok(context=s.context):
                s.executor.spin_once(timeout_sec=0.2)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass


def measure_ping_pong(kind: str, count: int, reps: int) -> Timing:
    """µs per JointState round trip (2 hops) to a pong process with the same executor kind."""
    child = subprocess.Popen([sys.executable, __file__, "--pong", kind], stdout=subprocess.PIPE, text=True)
    try:
        with Session(kind) as s:
            msg = joint_state()
            pub = s.node.create_publisher(type(msg), "floor_ping", qos())
            got = [0]
            s.node.create_subscription(type(msg), "floor_pong", lambda _m: got.__setitem__(0, got[0] + 1),
                                       qos())
            s.spin_until(lambda: pub.get_subscription_count() > 0)
            if child.stdout is None or child.stdout.readline().strip() != "ready":
                raise RuntimeError("the pong process did not start")

            def one() -> None:
                target = got[0] + 1
                pub.publish(msg)
                s.spin_until(lambda: got[0] >= target)

            _batches(1, max(count // 5, 50), one)  # warm-up
            return _batches(reps, count, one)
    finally:
        child.send_signal(signal.SIGINT)
        try:
            child.wait(timeout=10)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


# -- the floor ------------------------------------------------------------------------------------
def fit(rounds: dict[int, float]) -> tuple[float, float]:
    """(a, b) of round(k) ≈ a + b·k over the fan-outs: a per publish (with its wake-up), b per delivery."""
    slope, intercept = statistics.linear_regression(list(rounds), list(rounds.values()))
    return intercept, slope


def floor(cells: dict[tuple[str, int], Timing], rtt: Timing) -> dict[str, float]:
    """The idealised step (zero algorithm work) in µs and steps/s, composed and separate."""
    a, b = fit({k: cells["JointState", k].median for k in FANOUTS})
    a_cpu, b_cpu = fit({k: statistics.median(cells["JointState", k].cpu) for k in FANOUTS})
    composed, cpu = PUBLISHES * a + DELIVERIES * b, PUBLISHES * a_cpu + DELIVERIES * b_cpu
    separate = HOPS * rtt.median / 2
    return {"a": a, "b": b, "a_cpu": a_cpu, "b_cpu": b_cpu, "composed_us": composed, "cpu_us": cpu,
            "separate_us": separate, "composed": 1e6 / composed, "cpu": 1e6 / cpu, "separate": 1e6 / separate}


def measure(count: int, reps: int) -> dict[str, dict]:
    results: dict[str, dict] = {}
    for kind in EXECUTORS:
        cells: dict[tuple[str, int], Timing] = {}
        for message, fanouts in (("JointState", (0, *FANOUTS)), ("LaserScan", (0, 1))):
            for k in fanouts:
                cells[message, k] = measure_in_process(kind, message, k, count, reps)
                print(f"{kind} {message} x{k}: {cells[message, k].median:.1f} us", file=sys.stderr)
        rtt = measure_ping_pong(kind, count, reps)
        print(f"{kind} ping-pong: {rtt.median:.1f} us", file=sys.stderr)
        results[kind] = {"cells": cells, "rtt": rtt, "floor": floor(cells, rtt)}
    return results


# -- the section ----------------------------------------------------------------------------------
def _us(values: list[float]) -> str:
    return f"{statistics.median(values):.1f} ({min(values):.1f}-{max(values):.1f})"


def _verdict(rate: float, target: float) -> str:
    verdict = "reachable" if rate >= target else "out of reach"
    return f"**{rate:,.0f} steps/s** (target {target:,.0f}: {verdict})"


def _rows(results: dict[str, dict]) -> list[str]:
    rows = []
    for kind, r in results.items():
        for (message, k), t in r["cells"].items():
            what = "publish, no subscriber" if k == 0 else f"publish -> {k} callback{'s' * (k > 1)}"
            per = "-" if k == 0 else f"{t.median / k:.1f}"
            rows.append(f"| {EXECUTORS[kind]} | {message} | {what} | {_us(t.wall)} | {_us(t.cpu)} | {per} |")
        t = r["rtt"]
        rows.append(f"| {EXECUTORS[kind]} | JointState | round trip to another process (2 hops) "
                    f"| {_us(t.wall)} | {_us(t.cpu)} (this side) | {t.median / 2:.1f} per hop |")
    return rows


def _floor_lines(results: dict[str, dict]) -> list[str]:
    lines = []
    for kind, r in results.items():
        f, rtt = r["floor"], r["rtt"].median
        lines.append(
            f"- {EXECUTORS[kind]}: a = {f['a']:.1f} µs, b = {f['b']:.1f} µs (CPU: {f['a_cpu']:.1f}, "
            f"{f['b_cpu']:.1f}). Composed, one thread: {PUBLISHES} × {f['a']:.1f} + {DELIVERIES} × "
            f"{f['b']:.1f} = {f['composed_us']:.0f} µs per step -> "
            f"{_verdict(f['composed'], TARGETS['composed'])}; on CPU time alone {f['cpu_us']:.0f} µs -> "
            f"{f['cpu']:,.0f} steps/s. Separate, {HOPS} "
            f"cross-process hops, CPU contention ignored: {HOPS} × {rtt:.1f} / 2 = {f['separate_us']:.0f} µs "
            f"per step -> {_verdict(f['separate'], TARGETS['separate'])}.")
    return lines


def section(results: dict[str, dict], count: int, reps: int, where: str, started: datetime.date) -> str:
    ev = results["events"]["floor"]
    cores = os.cpu_count() or 1
    return "\n".join([
        "Written by `bench/bench_rclpy_floor.py`. Command (repository root):",
        "",
        "    . scripts/setup.sh && .venv/bin/python bench/bench_rclpy_floor.py --write",
        "",
        "What is timed: rclpy alone (no project node), spinning with `spin_once(timeout)` as our nodes do, "
        "messages built once and reused, the project's step QoS (reliable, keep last 100, volatile). In one "
        "process: `publish` of a `sensor_msgs/JointState` with 4 names/positions and no subscriber; a round "
        "of `publish` then `spin_once` until each of 1, 3 or 7 subscriptions' callbacks (doing nothing) ran; "
        "the same for a `LaserScan` with 5 ranges. Across two processes: JointState ping-pong (publish, the "
        "other process's callback publishes it back, wait for it; the other process runs the same executor), "
        "after both sides' publishers matched and a warm-up. Each figure: median of "
        f"{reps} batches of {count:,} messages (min-max of the batches in brackets), after a warm-up batch. "
        "CPU = `time.process_time()` of the timing process (all its threads, Fast DDS's included).",
        "",
        "| executor | message | what | µs per round, wall | µs per round, CPU | µs per delivery (wall) |",
        "|---|---|---|---|---|---|",
        *_rows(results),
        "",
        f"The floor: an idealised graph with zero algorithm work, one step = {PUBLISHES} publishes + "
        f"{DELIVERIES} deliveries, {HOPS} sequential hops on the critical path. The in-process rounds with k "
        "callbacks are fitted as a + b·k over k = 1, 3, 7 (a: one publish with its wake-up, b: each further "
        "delivery); the separate mode's critical path is 4 one-way hops = 2 round trips.",
        "",
        *_floor_lines(results),
        "",
        f"Separate processes also share {cores} cores: the same {PUBLISHES} publishes and {DELIVERIES} "
        "deliveries (a cross-process one costs at least what an in-process one does) spread over "
        f"{cores} cores bound that mode at about {cores} × {ev['cpu']:,.0f} = {cores * ev['cpu']:,.0f} "
        "steps/s with the EventsExecutor (CPU time), whichever of the two bounds is lower.",
        "",
        f"What the targets require: 4,000 steps/s composed leaves 250 µs per step, "
        f"{250 / (PUBLISHES + DELIVERIES):.1f} µs per message (publish or delivery) before any work of our "
        f"own, against {ev['composed_us'] / (PUBLISHES + DELIVERIES):.1f} µs measured (EventsExecutor): "
        f"{ev['composed_us'] / 250:.1f}× too slow with this message pattern. 1,000 steps/s separate leaves "
        f"1,000 µs per step: the {HOPS} hops take {ev['separate_us']:.0f} µs and the CPU of the step's "
        f"messages {ev['cpu_us']:.0f} µs over {cores} cores, leaving little or nothing for the nodes' own "
        "callbacks (message building, decoding, bookkeeping, the algorithm).",
        "",
        provenance(where, started),
    ])


def write(text: str, doc: Path = DOC) -> None:
    """write_section, the first time placing the section right after "## Node graph"."""
    current = doc.read_text() if doc.exists() else ""
    if f"\n## {HEADING}\n" not in current:
        after = re.search(rf"^## {re.escape(AFTER)}\n.*?(?=^## |\Z)", current, re.S | re.M)
        if after:
            doc.write_text(current[:after.end()].rstrip() + f"\n\n## {HEADING}\n\n" + current[after.end():])
    write_section(HEADING, text, doc)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--count", type=int, default=2000, help="messages per timed batch")
    parser.add_argument("--reps", type=int, default=7, help="timed batches per figure")
    parser.add_argument("--write", action="store_true", help="update docs/BENCHMARKS.md")
    parser.add_argument("--pong", choices=list(EXECUTORS), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.pong:
        pong(args.pong)
        return
    isolate()
    where, started = machine(), datetime.date.today()
    text = section(measure(args.count, args.reps), args.count, args.reps, where, started)
    print(text)
    if args.write:
        write(text)


if __name__ == "__main__":
    main()
