"""What a recorder pays per message received: a callback per message (rclpy's EventsExecutor, raw
subscriptions) against the recorder node's batched take (its `TakenByTimer` callback group, a timer that
takes every queued message each `take_period`). --write updates the "Taking messages" section of
docs/BENCHMARKS.md.

    . scripts/setup.sh && .venv/bin/python bench/bench_take.py --write

A publisher process sends 4 topics x 10,000 sensor_msgs/JointState (14 names, 14 positions, about
the size of a step record) at about 4 kHz; a subscriber process takes them. CPU seconds of the
subscriber process (all its threads: the middleware's receive threads too), from its first
message to its last, divided by the messages. Each process runs on a private ROS domain.
"""

from __future__ import annotations

import argparse
import datetime
import os
import random
import statistics
import subprocess
import sys
import time

from benchlib import machine, write_section

SECTION = "Taking messages"
TOPICS = 4
PER_TOPIC = 10_000


def _qos():
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def subscriber(mode: str, take_period: float) -> None:
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = Node("bench_take_subscriber")
    count = [0]
    started: list[float] = []

    def got(_data: bytes) -> None:
        if not started:
            started.append(time.process_time())
        count[0] += 1

    total = TOPICS * PER_TOPIC
    if mode == "callback":
        from rclpy.experimental import EventsExecutor

        for i in range(TOPICS):
            node.create_subscription(JointState, f"/bench_take/t{i}", got, _qos(), raw=True)
        executor = EventsExecutor()
    else:
        from rclpy.executors import SingleThreadedExecutor

        from piano_recorder.recorder_node import _Taken

        group = _Taken()
        subs = [node.create_subscription(JointState, f"/bench_take/t{i}", lambda _d: None, _qos(), raw=True,
                                         callback_group=group) for i in range(TOPICS)]

        def take() -> None:
            for sub in subs:
                while True:
                    with sub.handle:
                        taken = sub.handle.take_message(sub.msg_type, True)
                    if taken is None:
                        break
                    got(taken[0])

        node.create_timer(take_period, take)
        executor = SingleThreadedExecutor()
    executor.add_node(node)
    while count[0] < total:
        executor.spin_once(timeout_sec=0.1)
    print(f"{(time.process_time() - started[0]) / total * 1e6:.1f}", flush=True)


def publisher() -> None:
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = Node("bench_take_publisher")
    pubs = [node.create_publisher(JointState, f"/bench_take/t{i}", _qos()) for i in range(TOPICS)]
    while any(p.get_subscription_count() == 0 for p in pubs):
        time.sleep(0.05)
    time.sleep(1.0)  # both ends matched
    msg = JointState(name=[f"j{i}" for i in range(14)], position=[0.0] * 14)
    for _ in range(PER_TOPIC):
        for pub in pubs:
            pub.publish(msg)
        time.sleep(0.001)
    time.sleep(1.0)


def measure(mode: str, take_period: float) -> float:
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(150, 230)),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    me = [sys.executable, __file__]
    sub = subprocess.Popen([*me, "--role", "subscriber", "--mode", mode, "--take-period", str(take_period)],
                           env=env, stdout=subprocess.PIPE, text=True)
    pub = subprocess.Popen([*me, "--role", "publisher"], env=env)
    out, _ = sub.communicate(timeout=300)
    pub.wait(timeout=60)
    if sub.returncode != 0:
        raise SystemExit(f"bench_take: the {mode} subscriber failed ({sub.returncode})")
    return float(out.strip())


def report(results: dict[str, list[float]], args: argparse.Namespace) -> str:
    rows = "\n".join(f"| {mode} | **{statistics.median(v):.1f}** ({', '.join(f'{x:.1f}' for x in v)}) |"
                     for mode, v in results.items())
    return f"""## {SECTION}

Written by `bench/bench_take.py`. Command (repository root, after `. scripts/setup.sh`):

    .venv/bin/python bench/bench_take.py --write --repeats {args.repeats}

What is timed: CPU of a subscriber process per message received, {TOPICS} topics x {PER_TOPIC:,}
sensor_msgs/JointState from another process at about 4 kHz (about the size of a step record), raw
subscriptions, reliable, depth 1000. `callback`: rclpy's EventsExecutor calls a callback per message
(what the recorder did before). `batched`: the recorder node's way, its subscriptions in a callback
group the executor never waits on and a timer that takes every queued message each
{args.take_period:g} s. Median of {args.repeats} runs each (the runs in brackets), microseconds.

| mode | CPU per message (us) |
|---|---|
{rows}

Machine: {machine()}. Date: {datetime.date.today().isoformat()}.
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--role", choices=["bench", "subscriber", "publisher"], default="bench")
    parser.add_argument("--mode", choices=["callback", "batched"], default="batched")
    parser.add_argument("--take-period", type=float, default=0.05)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--write", action="store_true", help="update docs/BENCHMARKS.md")
    args = parser.parse_args()
    if args.role == "subscriber":
        return subscriber(args.mode, args.take_period)
    if args.role == "publisher":
        return publisher()
    results: dict[str, list[float]] = {"callback": [], "batched": []}
    for _ in range(args.repeats):
        for mode in results:
            results[mode].append(measure(mode, args.take_period))
            print(f"{mode}: {results[mode][-1]:.1f} us per message", flush=True)
    text = report(results, args)
    print(text)
    if args.write:
        write_section(SECTION, text)


if __name__ == "__main__":
    main()
