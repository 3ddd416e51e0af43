"""What a recorder pays per message received: a callback per message (rclpy's EventsExecutor, raw
subscriptions) against the recorder node's batched take (its `TakenByTimer` callback group, a timer that
takes every queued message each `take_period`). --write updates the "Taking messages" section of
docs/BENCHMARKS.md.

    . scripts/setup.sh && .venv/bin/python bench/bench_take.py --write
    . scripts/setup.sh && .venv/bin/python bench/bench_take.py --recorder --envs 1 64 --copies 0 all

A publisher process sends 4 topics x 10,000 sensor_msgs/JointState (14 names, 14 positions, about
the size of a step record) at about 4 kHz; a subscriber process takes them. CPU seconds of the
subscriber process (all its threads: the middleware's receive threads too), from its first
message to its last, divided by the messages. Each process runs on a private ROS domain.

--recorder: the recorder node itself (piano_recorder, a process of its own) records the messages of
--steps steps of a graph of --envs copies, published by another process at --rate steps/s: per
step an Observation, four Proposals, a Direction and a Command of every copy, and the viz node's
pose, footprint, direction arrow and rays (MarkerArray) of copy 0, the values drifting like a run's.
For each envs x copies (`copies` parameter; all = [-1]) it prints the recorder's CPU per step (all
its threads; its CPU at rest, timers and discovery, measured for 2 s before and subtracted) and
the bag's bytes per step. Nothing is written to docs/BENCHMARKS.md in this mode.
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

        from piano_contract.batching import TakenByTimer

        group = TakenByTimer()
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


# -- the recorder node on a batched graph's messages (--recorder) ------------------------------------
STEP_NS = 100_000_000  # sim time between steps (stamps only)


def step_publisher(envs: int, steps: int, rate: float) -> None:
    """Publishes `steps` steps of a graph of `envs` copies; prints `start` and `end` (wall clock)."""
    import numpy as np
    import rclpy
    from geometry_msgs.msg import Point, Point32, PolygonStamped, PoseStamped
    from rclpy.node import Node
    from visualization_msgs.msg import Marker, MarkerArray

    from piano_contract import codec, names
    from piano_interfaces.msg import Command, Direction, Observation, Proposal

    rclpy.init()
    node = Node("bench_take_steps")
    qos = codec.STEP_QOS
    pubs = {names.OBSERVATION_TOPIC: node.create_publisher(Observation, names.OBSERVATION_TOPIC, qos),
            names.DIRECTION_TOPIC: node.create_publisher(Direction, names.DIRECTION_TOPIC, qos),
            names.COMMAND_TOPIC: node.create_publisher(Command, names.COMMAND_TOPIC, qos),
            names.POSE_TOPIC: node.create_publisher(PoseStamped, names.POSE_TOPIC, qos),
            names.HEADING_TOPIC: node.create_publisher(PoseStamped, names.HEADING_TOPIC, qos),
            names.FOOTPRINT_TOPIC: node.create_publisher(PolygonStamped, names.FOOTPRINT_TOPIC, qos),
            names.RAYS_TOPIC: node.create_publisher(MarkerArray, names.RAYS_TOPIC, qos)}
    for i in range(4):
        pubs[names.proposal_topic(i)] = node.create_publisher(Proposal, names.proposal_topic(i), qos)
    while any(p.get_subscription_count() == 0 for p in pubs.values()):
        time.sleep(0.05)
    time.sleep(1.0)  # both ends matched
    print("ready", flush=True)
    time.sleep(2.5)  # the recorder's CPU at rest is measured meanwhile
    rng = np.random.default_rng(0)
    copy = np.arange(envs)
    x, y, theta = rng.uniform(0, 300, envs), rng.uniform(0, 300, envs), rng.uniform(-3, 3, envs)
    q = rng.normal(0, 1, (4, envs, 2, 4))
    observation, direction = codec.ObservationWriter(), codec.DirectionWriter()
    command = codec.CommandWriter()
    proposals = [codec.ProposalWriter(i) for i in range(4)]
    pose, heading, footprint = PoseStamped(), PoseStamped(), PolygonStamped()
    for msg in (pose, heading, footprint):
        msg.header.frame_id = names.MAP_FRAME
    footprint.polygon.points = [Point32() for _ in range(4)]
    rays = MarkerArray(markers=[Marker(id=i, ns="rays", type=Marker.LINE_LIST,
                                       points=[Point() for _ in range(10)]) for i in range(4)])
    zero = np.zeros(envs, dtype=bool)
    print("start", flush=True)
    period = 1.0 / rate
    next_at = time.perf_counter()
    for k in range(steps):
        stamp = k * STEP_NS
        push = rng.integers(0, 4, (envs, 4))
        x += 0.7 * np.cos(theta) + rng.normal(0, 0.1, envs)
        y += 0.7 * np.sin(theta) + rng.normal(0, 0.1, envs)
        theta += rng.normal(0, 0.02, envs)
        ranges = np.where(rng.random((envs, 4, 5)) < 0.3, np.inf,
                          rng.uniform(0, 30, (envs, 4, 5))).astype(np.float32)
        collided = rng.random(envs) < 0.05
        batch = codec.ObservationBatch(
            stamp, k == steps - 1, copy, np.full(envs, k // 500), np.full(envs, k % 500), x, y, theta,
            collided, ~collided, zero, zero, zero, ~zero, np.full(envs, 0.7 * (k % 500)),
            np.full(envs, k // 50), ranges)
        pubs[names.OBSERVATION_TOPIC].publish(observation.fill(batch))
        for i, writer in enumerate(proposals):
            q[i] += rng.normal(0, 0.01, q[i].shape)
            pubs[names.proposal_topic(i)].publish(writer.fill(stamp, copy, ranges[:, i, 2] < 5, q[i][:, 0],
                                                              q[i][:, 1]))
        pubs[names.DIRECTION_TOPIC].publish(direction.fill(stamp, copy, theta))
        pubs[names.COMMAND_TOPIC].publish(command.fill(stamp, copy, push, ranges[:, :, 2] < 5))
        for msg in (pose, heading, footprint):
            codec.set_stamp(msg.header.stamp, stamp)
        pose.pose.position.x, pose.pose.position.y = float(x[0]), float(y[0])
        heading.pose.position.x, heading.pose.position.y = float(x[0]), float(y[0])
        for i, point in enumerate(footprint.polygon.points):
            point.x, point.y = float(x[0] + 20 * (i % 2)), float(y[0] + 10 * (i // 2))
        reach = np.minimum(ranges[0], 30.0)
        for i, marker in enumerate(rays.markers):
            for j, point in enumerate(marker.points):
                point.x, point.y = float(x[0] + j), float(y[0] + reach[i, j // 2])
        pubs[names.POSE_TOPIC].publish(pose)
        pubs[names.HEADING_TOPIC].publish(heading)
        pubs[names.FOOTPRINT_TOPIC].publish(footprint)
        pubs[names.RAYS_TOPIC].publish(rays)
        next_at += period
        delay = next_at - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    print("end", flush=True)
    time.sleep(1.0)


def measure_recorder(envs: int, copies: str, steps: int, rate: float, folder) -> dict:
    """The recorder's CPU per step and the bag's bytes per step, `envs` copies, `copies` recorded."""
    from pathlib import Path

    from benchlib import cpu_seconds

    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(150, 230)),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    bag = Path(folder) / f"bag_{envs}_{copies}"
    copies_param = "[-1]" if copies == "all" else f"[{copies}]"
    recorder = subprocess.Popen([sys.executable, "-m", "piano_recorder.recorder_node", "--ros-args",
                                 "-p", f"output:={bag}", "-p", f"copies:={copies_param}"],
                                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    publisher = subprocess.Popen([sys.executable, __file__, "--role", "steps", "--envs", str(envs),
                                  "--steps", str(steps), "--rate", str(rate)],
                                 env=env, stdout=subprocess.PIPE, text=True)
    marks = {}
    try:
        for line in publisher.stdout:
            marks[line.strip()] = (time.perf_counter(), cpu_seconds(recorder.pid))
            if line.strip() == "end":
                break
        publisher.wait(timeout=60)
        time.sleep(1.0)  # the last take
        marks["drained"] = (time.perf_counter(), cpu_seconds(recorder.pid))
    finally:
        recorder.send_signal(2)
        recorder.wait(timeout=60)
    if recorder.returncode != 0 or publisher.returncode != 0 or "start" not in marks:
        raise SystemExit(f"bench_take: recorder {recorder.returncode}, publisher {publisher.returncode}")
    (t_ready, c_ready), (t_start, c_start) = marks["ready"], marks["start"]
    t_end, c_end = marks["drained"]
    rest = (c_start - c_ready) / (t_start - t_ready)  # CPU s per s at rest (timers, discovery)
    cpu = (c_end - c_start) - rest * (t_end - t_start)
    size = sum(p.stat().st_size for p in bag.glob("*.mcap"))
    return {"envs": envs, "copies": copies, "cpu_us_per_step": cpu / steps * 1e6,
            "raw_us_per_step": (c_end - c_start) / steps * 1e6, "rest_share": rest,
            "steps_per_s": steps / (marks["end"][0] - t_start), "bytes_per_step": size / steps}


def filter_cost(envs: int, copies: str, every: int, steps: int = 300) -> float:
    """In this process: CPU us per step of the recorder's filter (episode_filter.py) alone, on the seven
    batch messages of a step of `envs` copies (serialized by rclpy), `copies` kept."""
    import numpy as np
    from rclpy.serialization import serialize_message

    from piano_contract import codec, names
    from piano_recorder.batch import batch_layout
    from piano_recorder.episode_filter import EpisodeFilter
    from piano_recorder.stamp import cdr_leading_stamp_ns

    rng = np.random.default_rng(1)
    copy = np.arange(envs)
    zero = np.zeros(envs, dtype=bool)
    topics = {names.OBSERVATION_TOPIC: "Observation", names.DIRECTION_TOPIC: "Direction",
              names.COMMAND_TOPIC: "Command", **{names.proposal_topic(i): "Proposal" for i in range(4)}}
    messages = []
    for k in range(steps):
        stamp = k * STEP_NS
        x, y, theta, path = (rng.random(envs) for _ in range(4))
        batch = codec.ObservationBatch(
            stamp, False, copy, (k // 50 + copy) % 7, np.full(envs, k % 50), x, y, theta,
            zero, ~zero, zero, zero, zero, ~zero, path, 0 * copy, rng.random((envs, 4, 5)).astype(np.float32))
        step = [(names.OBSERVATION_TOPIC, codec.ObservationWriter().fill(batch))]
        q = rng.random((4, 2, envs, 4))
        step += [(names.proposal_topic(i), codec.ProposalWriter(i).fill(stamp, copy, zero, q[i, 0], q[i, 1]))
                 for i in range(4)]
        step += [(names.DIRECTION_TOPIC, codec.DirectionWriter().fill(stamp, copy, rng.random(envs))),
                 (names.COMMAND_TOPIC, codec.CommandWriter().fill(stamp, copy, np.zeros((envs, 4), np.int64),
                                                                  np.zeros((envs, 4), bool)))]
        for topic, msg in step:
            data = serialize_message(msg)
            messages.append((topic, data, k, cdr_leading_stamp_ns(data)))
    flt = EpisodeFilter(every, [], copies=None if copies == "all" else [int(c) for c in copies.split(",")])
    for topic, name in topics.items():
        flt.add_topic(topic, batch_layout(f"piano_interfaces/msg/{name}"))
    started = time.process_time()
    written = 0
    for message in messages:
        written += len(flt.offer(message))
    return (time.process_time() - started) / steps * 1e6


def recorder_bench(args: argparse.Namespace) -> None:
    import tempfile

    print("The recorder's filter alone, in this process (CPU us per step; the recorder skips it for all "
          "copies and record_every 1):")
    for envs in args.envs:
        for copies in args.copies:
            for every in (1, 10):
                if copies == "all" and every == 1:
                    continue
                print(f"  envs {envs}, copies {copies}, record_every {every}: "
                      f"{statistics.median(filter_cost(envs, copies, every) for _ in range(3)):.0f} us",
                      flush=True)
    where = machine()
    runs: dict[tuple[int, str], list[dict]] = {(e, c): [] for e in args.envs for c in args.copies}
    with tempfile.TemporaryDirectory(prefix="bench_take_") as tmp:
        for rep in range(args.repeats):  # interleaved, the order turned every other time: drift hits all
            order = list(runs) if rep % 2 == 0 else list(reversed(runs))
            for envs, copies in order:
                result = measure_recorder(envs, copies, args.steps, args.rate, f"{tmp}/{rep}")
                runs[envs, copies].append(result)
                print(f"envs {envs}, copies {copies}: {result['cpu_us_per_step']:.0f} us of recorder CPU per "
                      f"step, {result['bytes_per_step']:,.0f} bytes per step", flush=True)
    rows = []
    for each in runs.values():
        row = {k: statistics.median(r[k] for r in each) if isinstance(v, float) else v
               for k, v in each[0].items()}
        row["each"] = [r["cpu_us_per_step"] for r in each]
        rows.append(row)
    print(f"\n{args.steps} steps at {args.rate:g} steps/s, median of {args.repeats}; machine: {where}\n")
    print("| envs | copies | recorder CPU per step (us), at rest subtracted | raw | bag bytes per step |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['envs']} | {r['copies']} | **{r['cpu_us_per_step']:.0f}** "
              f"({', '.join(f'{x:.0f}' for x in r['each'])}) | {r['raw_us_per_step']:.0f} raw | "
              f"{r['bytes_per_step']:,.0f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--role", choices=["bench", "subscriber", "publisher", "steps"], default="bench")
    parser.add_argument("--recorder", action="store_true", help="time the recorder node on batched steps")
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 64],
                        help="copies of the world (--recorder)")
    parser.add_argument("--copies", nargs="+", default=["0", "all"],
                        help="recorder's copies: indices like 0 or 0,3, or all (--recorder)")
    parser.add_argument("--steps", type=int, default=3000, help="steps published (--recorder)")
    parser.add_argument("--rate", type=float, default=200.0, help="steps per second (--recorder)")
    parser.add_argument("--mode", choices=["callback", "batched"], default="batched")
    parser.add_argument("--take-period", type=float, default=0.05)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--write", action="store_true", help="update docs/BENCHMARKS.md")
    args = parser.parse_args()
    if args.role == "subscriber":
        return subscriber(args.mode, args.take_period)
    if args.role == "publisher":
        return publisher()
    if args.role == "steps":
        return step_publisher(args.envs[0], args.steps, args.rate)
    if args.recorder:
        return recorder_bench(args)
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
