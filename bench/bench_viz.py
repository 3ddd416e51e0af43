"""The viz node's CPU per step (an observation and its direction, published by another process).

Arms: its input taken in batches by a timer (`take_period` 0.05 s, the default, on the
SingleThreadedExecutor) against one executor callback per message (`take_period` 0 on the
SingleThreadedExecutor; and rclpy's EventsExecutor, as every node of the graph runs). --write
updates the "Viz node" section of docs/BENCHMARKS.md.

    . scripts/setup.sh && .venv/bin/python bench/bench_viz.py --write
    .venv/bin/python bench/bench_viz.py --steps 300 --repeats 1     # a short run

A feeder process publishes the observations of a random walk on mouse (`--copies` copies of the
world in each, the viz node drawing copy 0) and a direction answering each, about as fast as the
graph makes them (150 steps a second), and subscribes to the rays as a recorder would (raw). CPU
seconds of the viz node's process (all its threads), from the first observation to the last rays,
divided by the steps. Each run on a private ROS domain, with the graph's Fast DDS profile (as
`piano run`).
"""

from __future__ import annotations

import argparse
import copy as copying
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from benchlib import cpu_seconds, machine, provenance, write_section

from piano_contract.middleware import with_profile

SECTION = "Viz node"
ARMS = {"batched (take_period 0.05 s)": ["-p", "take_period:=0.05"],
        "callback per message (take_period 0)": ["-p", "take_period:=0.0"],
        "callback per message, EventsExecutor": ["-p", "take_period:=0.0", "--events-executor"]}


def _events_viz() -> int:
    """The viz node on the EventsExecutor (a callback per message): the arm to compare against."""
    from piano_contract import names, runtime
    from piano_sim.viz_node import VizNode

    sys.argv.remove("--events-executor")
    return runtime.run_node(VizNode, names.VIZ_NODE)


def _messages(steps: int, copies: int) -> list[tuple]:
    """(observation, direction) of each step of a random walk on mouse, every copy the same walk."""
    import numpy as np

    from piano_contract import codec
    from piano_sim.env import PianoEnv
    from piano_sim.world import load

    walk = PianoEnv(load("mouse"))
    walk.reset(seed=0)
    observations, directions = codec.ObservationWriter(walk.params.sensor_range), codec.DirectionWriter()
    rng, index, out = np.random.default_rng(0), np.arange(copies), []

    def rows(value, dtype):
        return np.full(copies, value, dtype=dtype)

    for k in range(steps):
        obs, *_ = walk.step(int(rng.integers(0, 256)))
        stamp = k * codec.period_ns(0.01)
        batch = codec.ObservationBatch(
            stamp, False, index, rows(0, np.int64), rows(k, np.int64), rows(obs.x, np.float64),
            rows(obs.y, np.float64), rows(obs.theta, np.float64), rows(False, bool), rows(True, bool),
            rows(False, bool), rows(False, bool), rows(False, bool), rows(True, bool),
            path_length=rows(0.0, np.float64), collisions=rows(0, np.int64),
            ranges=np.repeat(np.asarray(obs.ranges, np.float32)[None], copies, axis=0),
            range_max=walk.params.sensor_range)
        out.append((copying.deepcopy(observations.fill(batch)),
                    copying.deepcopy(directions.fill(stamp, index, rng.uniform(-np.pi, np.pi, copies)))))
    return out


def feed(steps: int, rate: float, viz_args: list[str], domain: int, copies: int = 1) -> float:
    """Microseconds of the viz process's CPU per step."""
    import rclpy
    from visualization_msgs.msg import MarkerArray

    from piano_contract import codec, names
    from piano_interfaces.msg import Direction, Observation

    env_vars = {**os.environ, "ROS_DOMAIN_ID": str(domain)}
    events = "--events-executor" in viz_args
    command = ([sys.executable, __file__, "--viz"] if events else
               [str(Path(os.environ["PIANO_ROOT"]) / "install/piano_sim/lib/piano_sim/viz_node")])
    command += ["--ros-args", "-p", "scenario:=mouse", "-p", "use_sim_time:=false",
                *[a for a in viz_args if a != "--events-executor"]]
    if events:
        command.append("--events-executor")
    viz = subprocess.Popen(command, env=env_vars, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    rclpy.init()
    node = rclpy.create_node("viz_feeder")
    rays = [0]
    try:
        observation_pub = node.create_publisher(Observation, names.OBSERVATION_TOPIC, codec.STEP_QOS)
        direction_pub = node.create_publisher(Direction, names.DIRECTION_TOPIC, codec.STEP_QOS)
        node.create_subscription(MarkerArray, names.RAYS_TOPIC, lambda _m: rays.__setitem__(0, rays[0] + 1),
                                 codec.QoSProfile(depth=steps, reliability=codec.STEP_QOS.reliability),
                                 raw=True)
        messages = _messages(steps, copies)
        deadline = time.monotonic() + 60.0
        while (min(observation_pub.get_subscription_count(), direction_pub.get_subscription_count()) < 1
               or node.count_publishers(names.RAYS_TOPIC) < 1) and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        time.sleep(2.0)  # start-up done
        before, started = cpu_seconds(viz.pid), time.monotonic()
        for i, (observation, direction) in enumerate(messages):
            observation_pub.publish(observation)
            direction_pub.publish(direction)
            rclpy.spin_once(node, timeout_sec=0)
            time.sleep(max(0.0, started + (i + 1) / rate - time.monotonic()))
        deadline = time.monotonic() + 30.0
        while rays[0] < steps and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        if rays[0] < steps:
            raise SystemExit(f"bench_viz: {rays[0]} rays of {steps} observations arrived")
        return (cpu_seconds(viz.pid) - before) / steps * 1e6
    finally:
        viz.kill()
        viz.wait()
        node.destroy_node()
        rclpy.try_shutdown()


def section(results: dict[str, list[float]], args: argparse.Namespace) -> str:
    lines = [f"## {SECTION}", "", "Written by `bench/bench_viz.py`. Command (repository root, after "
             "`. scripts/setup.sh`):", "", "    .venv/bin/python bench/bench_viz.py --write", "",
             f"What is timed: CPU of the viz node's process per step, {args.steps:,} steps of a random walk "
             f"on mouse at {args.rate:g} a second from another process (each an /piano/observation of "
             f"{args.copies} cop{'y' if args.copies == 1 else 'ies'}, copy 0 drawn, and its "
             "/piano/direction), which also takes the rays (all arrived). Median of "
             f"{args.repeats} runs per arm, alternating (the runs in brackets), microseconds.", "",
             "| input | CPU per step (us) |", "|---|---|"]
    for arm, values in results.items():
        lines.append(f"| {arm} | **{statistics.median(values):.0f}** "
                     f"({', '.join(f'{v:.0f}' for v in values)}) |")
    lines += ["", provenance(machine()), ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    if "--viz" in sys.argv:
        sys.argv.remove("--viz")
        return _events_viz()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=3000, help="observations per run (default 3000)")
    parser.add_argument("--copies", type=int, default=1, help="copies of the world in each observation "
                        "(default 1)")
    parser.add_argument("--rate", type=float, default=150.0, help="steps a second (default 150)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per arm (default 3)")
    parser.add_argument("--write", action="store_true", help="update docs/BENCHMARKS.md")
    args = parser.parse_args(argv)
    results: dict[str, list[float]] = {arm: [] for arm in ARMS}
    for _ in range(args.repeats):
        for i, (arm, viz_args) in enumerate(ARMS.items()):
            code = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import bench_viz; "
                    f"print(bench_viz.feed({args.steps}, {args.rate}, {viz_args!r}, {90 + i}, "
                    f"{args.copies}))")
            out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False,
                                 env=with_profile(os.environ))  # the Fast DDS profile of `piano run`
            if out.returncode != 0:
                raise SystemExit(f"bench_viz: {arm} failed: {out.stderr.strip()[-400:]}")
            results[arm].append(float(out.stdout.strip().splitlines()[-1]))
            print(f"{arm}: {results[arm][-1]:.0f} us per step", file=sys.stderr)
    text = section(results, args)
    print(text)
    if args.write:
        write_section(SECTION, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
