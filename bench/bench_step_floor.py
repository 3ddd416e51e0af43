"""The floor of the graph's step with rclpy alone: the same seven nodes, the same typed messages of the
same size (piano_interfaces, N copies), the same topics, QoS and executor, but no work in any callback
(no decoding, no learning, no physics). What the graph reaches is this floor minus our own work;
--write updates the "Step floor" section of docs/BENCHMARKS.md.

    . scripts/setup.sh && .venv/bin/python bench/bench_step_floor.py --write

One step: the simulator node publishes an Observation; the four corner nodes each answer with a
Proposal, the training node with a Direction; the intermediate node, once it has all five answers of
that stamp, publishes a Command; the simulator, on the Command, publishes the next Observation
(7 publishes, 16 deliveries, 3 hops on the critical path). Separate: seven processes; composed: the
seven nodes in one process on one EventsExecutor. Two patterns: `typed`, rclpy's message objects
(what the graph's nodes took before piano_contract.cdr), and `raw`, what they take now: raw
subscriptions (the callback gets the serialized bytes) and publishes of bytes serialized once, each
answer carrying its observation's stamp (bytes 4..12 of the message, the header's stamp) as the
graph's nodes do. A third, `folded`, is a design measured and not built: `raw` with the command's
pushes and bits carried to the corners by the next observation (8 bytes more per copy), so that the
corners do not take the command (7 publishes, 12 deliveries). Each run steps --steps times after a
warm-up, in a random ROS_DOMAIN_ID (100..200) with localhost-only discovery and the graph's Fast DDS profile.
"""

from __future__ import annotations

import argparse
import os
import random
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from benchlib import DOC, machine, provenance, write_section

HEADING = "Step floor"
ROLES = ["sim", "corner0", "corner1", "corner2", "corner3", "training", "intermediate"]
TARGETS = {("separate", 1): 1000.0, ("composed", 1): 2000.0, ("separate", 64): 20000.0,
           ("composed", 64): 50000.0}


def messages(envs: int):
    """Filled messages of the graph's sizes for a batch of envs copies."""
    from piano_contract import codec

    n = envs
    z = np.zeros
    obs = codec.ObservationWriter().fill(codec.ObservationBatch(
        0, False, np.arange(n), z(n, np.int64), z(n, np.int64), z(n), z(n), z(n),
        *(z(n, bool) for _ in range(6)), z(n), z(n, np.int64), np.full((n, 4, 5), 10.0, dtype=np.float32)))
    proposals = [codec.ProposalWriter(i).fill(0, np.arange(n), z(n), z((n, 4)), z((n, 4))) for i in range(4)]
    direction = codec.DirectionWriter().fill(0, np.arange(n), z(n))
    command = codec.CommandWriter().fill(0, np.arange(n), z((n, 4), np.uint8), z((n, 4), np.uint8))
    return obs, proposals, direction, command


STAMP = slice(4, 12)  # the header's stamp in a serialized message (after the encapsulation header)


class _Typed:
    """rclpy's message objects: an answer carries its observation's stamp."""

    @staticmethod
    def key(msg):
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    @staticmethod
    def answer(template, msg):
        template.header.stamp = msg.header.stamp
        return template

    @staticmethod
    def stamped(template, k: int):
        from piano_contract import codec

        codec.set_stamp(template.header.stamp, k)
        return template


class _Raw:
    """Serialized bytes, as the graph's nodes take and send them: the stamp is bytes 4..12."""

    @staticmethod
    def key(data: bytes) -> bytes:
        return data[STAMP]

    @staticmethod
    def answer(template: bytes, data: bytes) -> bytes:
        return template[:4] + data[STAMP] + template[12:]

    @staticmethod
    def stamped(template: bytes, k: int) -> bytes:
        import struct

        return template[:4] + struct.pack("<iI", k, 0) + template[12:]


def make_node(role: str, envs: int, steps: int, context=None, raw: bool = False, folded: bool = False):
    """The node of one role; the simulator's has `.result` (steps/s) once it has stepped `steps` times."""
    from rclpy.node import Node
    from rclpy.serialization import serialize_message

    from piano_contract import codec, names
    from piano_interfaces.msg import Command, Direction, Observation, Proposal

    pattern = _Raw if raw else _Typed
    obs, proposals, direction, command = messages(envs)
    if raw:
        obs, direction, command = (serialize_message(m) for m in (obs, direction, command))
        proposals = [serialize_message(m) for m in proposals]
    if folded:  # the last command's pushes and bits (two uint8[4] per copy, two sequence lengths)
        obs += bytes(8 + 8 * envs)
    qos = codec.STEP_QOS
    node = Node(f"floor_{role}", context=context)
    node.result = None

    def subscribe(msg_type, topic, callback) -> None:
        node.create_subscription(msg_type, topic, callback, qos, raw=raw)

    if role == "sim":
        pub = node.create_publisher(Observation, names.OBSERVATION_TOPIC, qos)
        state = {"k": 0, "t0": None}

        def on_command(msg) -> None:
            state["k"] += 1
            if state["k"] == 50:  # warm-up done
                state["t0"] = time.perf_counter()
            if state["k"] == 50 + steps:
                node.result = steps * envs / (time.perf_counter() - state["t0"])
                return
            pub.publish(pattern.stamped(obs, state["k"]))

        subscribe(Command, names.COMMAND_TOPIC, on_command)
        node.kick = lambda: pub.publish(obs)
        node.ready = lambda: pub.get_subscription_count() >= 6
    elif role.startswith("corner"):
        i = int(role[-1])
        pub = node.create_publisher(Proposal, names.proposal_topic(i), qos)
        answer = proposals[i]
        subscribe(Observation, names.OBSERVATION_TOPIC, lambda msg: pub.publish(pattern.answer(answer, msg)))
        if not folded:
            subscribe(Command, names.COMMAND_TOPIC, lambda msg: None)
    elif role == "training":
        pub = node.create_publisher(Direction, names.DIRECTION_TOPIC, qos)
        subscribe(Observation, names.OBSERVATION_TOPIC,
                  lambda msg: pub.publish(pattern.answer(direction, msg)))
    else:
        pub = node.create_publisher(Command, names.COMMAND_TOPIC, qos)
        heard: dict = {}

        def arrived(msg) -> None:
            key = pattern.key(msg)
            heard[key] = heard.get(key, 0) + 1
            if heard[key] == 6:  # the observation, four proposals, the direction
                del heard[key]
                pub.publish(pattern.answer(command, msg))

        subscribe(Observation, names.OBSERVATION_TOPIC, arrived)
        subscribe(Direction, names.DIRECTION_TOPIC, arrived)
        for i in range(4):
            subscribe(Proposal, names.proposal_topic(i), arrived)
    return node


def serve(role: str, envs: int, steps: int, raw: bool = False, folded: bool = False) -> None:
    """A process of one role (separate mode): spin until SIGTERM."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from piano_contract import runtime

    rclpy.init()
    node = make_node(role, envs, steps, raw=raw, folded=folded)
    executor = runtime.make_executor()
    executor.add_node(node)
    try:
        runtime.spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


def _step(executor, node, timeout: float) -> float:
    deadline = time.monotonic() + timeout
    while not node.ready():
        executor.spin_once(timeout_sec=0.05)
        if time.monotonic() > deadline:
            raise SystemExit("bench_step_floor: the graph did not match")
    time.sleep(1.0)  # let every reader match at the middleware level too
    from piano_contract import runtime

    node.kick()
    while node.result is None:  # in slices, as the graph's bringup and nodes spin
        runtime.spin_slice(executor, 0.05)
        if time.monotonic() > deadline + 120:
            raise SystemExit("bench_step_floor: the steps did not finish")
    return node.result


def run(mode: str, envs: int, steps: int, raw: bool = False, folded: bool = False) -> float:
    import rclpy

    from piano_contract import middleware

    os.environ.update(middleware.with_profile(os.environ))
    context = rclpy.Context()
    rclpy.init(context=context)
    children = []
    try:
        if mode == "separate":
            children = [subprocess.Popen([sys.executable, __file__, "--serve", role, "--envs", str(envs),
                                          "--steps", str(steps), *(["--raw"] if raw else []),
                                          *(["--folded"] if folded else [])])
                        for role in ROLES[1:]]
            nodes = [make_node("sim", envs, steps, context, raw, folded)]
        else:
            nodes = [make_node(role, envs, steps, context, raw, folded) for role in ROLES]
        from rclpy.experimental import EventsExecutor

        executor = EventsExecutor(context=context)
        for node in nodes:
            executor.add_node(node)
        return _step(executor, nodes[0], 60.0)
    finally:
        for child in children:
            child.terminate()
        for child in children:
            child.wait(timeout=10)
        rclpy.try_shutdown(context=context)


def section(results: list[tuple[str, str, int, float]], steps: int, where: str) -> str:
    lines = [f"## {HEADING}", "",
             "Written by `bench/bench_step_floor.py`. Command (repository root, after `. scripts/setup.sh`):",
             "", "    .venv/bin/python bench/bench_step_floor.py --write", "",
             "The graph's step with rclpy alone (module docstring): seven nodes, the typed messages of the "
             "graph's size, no work in the callbacks. `typed`: rclpy's message objects; `raw`: raw "
             "subscriptions and publishes of serialized bytes, as the graph's nodes take and send them now; "
             "`folded`: `raw` with the corners not taking the command, whose pushes and bits the next "
             "observation would carry (a design measured, not built: 12 deliveries a step instead of 16). "
             f"Env-steps/s over {steps} steps after 50 of warm-up; compare with the \"Node graph\" section.",
             "", "| mode | envs | pattern | env-steps/s (floor) | graph target |", "|---|---|---|---|---|"]
    for mode, pattern, envs, rate in results:
        target = TARGETS.get((mode, envs))
        lines.append(f"| {mode} | {envs} | {pattern} | **{rate:,.0f}** | "
                     f"{f'{target:,.0f}' if target else '-'} |")
    lines += ["", provenance(where), ""]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--serve", choices=ROLES[1:], help=argparse.SUPPRESS)
    parser.add_argument("--envs", default="1,64")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--modes", default="separate,composed")
    parser.add_argument("--patterns", default="typed,raw,folded",
                        help="typed, raw, folded (comma separated)")
    parser.add_argument("--raw", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--folded", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--write", action="store_true", help=f"update the {HEADING} section of {DOC.name}")
    args = parser.parse_args()
    if args.serve:
        serve(args.serve, int(args.envs), args.steps, args.raw, args.folded)
        return 0
    os.environ["ROS_DOMAIN_ID"] = str(random.randint(100, 200))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    where = machine()
    results = []
    for envs in [int(n) for n in args.envs.split(",")]:
        for mode in args.modes.split(","):
            for pattern in args.patterns.split(","):
                folded = pattern == "folded"
                rate = run(mode, envs, args.steps, raw=folded or pattern == "raw", folded=folded)
                results.append((mode, pattern, envs, rate))
                print(f"{mode:>9} envs {envs:>3} {pattern:>5}: {rate:,.0f} env-steps/s (floor)", flush=True)
    text = section(results, args.steps, where)
    if args.write:
        write_section(HEADING, text)
        print(f"wrote the {HEADING} section of {Path(DOC).name}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
