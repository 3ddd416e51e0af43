"""The viz node's CPU per step record, as a process fed by another: its input taken in batches by a
timer (`take_period` 0.05 s, the default, on the SingleThreadedExecutor) against one executor
callback per record (`take_period` 0 on the SingleThreadedExecutor; and rclpy's EventsExecutor, as
every node of the graph runs). --write updates the "Viz node" section of docs/BENCHMARKS.md.

    . scripts/setup.sh && .venv/bin/python bench/bench_viz.py --write

A feeder process publishes the step records of a random walk on mouse, about as fast as the graph
makes them (150 a second), and subscribes to the rays as a recorder would (raw). CPU seconds of the
viz node's process (all its threads), from the first record to the last rays, divided by the
records. Each run on a private ROS domain, with the graph's Fast DDS profile (as `piano run`).
"""

from __future__ import annotations

import argparse
import copy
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
        "callback per record (take_period 0)": ["-p", "take_period:=0.0"],
        "callback per record, EventsExecutor": ["-p", "take_period:=0.0", "--events-executor"]}


def _events_viz() -> int:
    """The viz node on the EventsExecutor (a callback per record): the arm to compare against."""
    from piano_contract import codec, names, runtime
    from piano_sim.viz_node import VizNode

    sys.argv.remove("--events-executor")
    return runtime.run_node(VizNode, names.VIZ_NODE)


def feed(records: int, rate: float, viz_args: list[str], domain: int) -> float:
    """Microseconds of the viz process's CPU per record."""
    import numpy as np
    import rclpy
    from sensor_msgs.msg import JointState
    from visualization_msgs.msg import MarkerArray

    from piano_contract import codec, names
    from piano_sim.env import PianoEnv
    from piano_sim.world import load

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
        pub = node.create_publisher(JointState, names.STEP_TOPIC, codec.STEP_QOS)
        node.create_subscription(MarkerArray, names.RAYS_TOPIC, lambda _m: rays.__setitem__(0, rays[0] + 1),
                                 codec.QoSProfile(depth=records, reliability=codec.STEP_QOS.reliability),
                                 raw=True)
        walk = PianoEnv(load("mouse"))
        walk.reset(seed=0)
        writer, rng, messages = codec.StepRecordWriter(), np.random.default_rng(0), []
        for k in range(records):
            obs, *_ = walk.step(int(rng.integers(0, 256)))
            stamp = codec.observation_stamp_ns(k, codec.period_ns(0.01))
            record = writer.fill(stamp, 0, k, obs.x, obs.y, obs.theta, False, True, False, False, False,
                                 True, False, 0.0, 0)
            messages.append(copy.deepcopy(record))
        deadline = time.monotonic() + 60.0
        while (pub.get_subscription_count() < 1 or node.count_publishers(names.RAYS_TOPIC) < 1) \
                and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        time.sleep(2.0)  # start-up done
        before, started = cpu_seconds(viz.pid), time.monotonic()
        for i, message in enumerate(messages):
            pub.publish(message)
            rclpy.spin_once(node, timeout_sec=0)
            time.sleep(max(0.0, started + (i + 1) / rate - time.monotonic()))
        deadline = time.monotonic() + 30.0
        while rays[0] < records and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        if rays[0] < records:
            raise SystemExit(f"bench_viz: {rays[0]} rays of {records} records arrived")
        return (cpu_seconds(viz.pid) - before) / records * 1e6
    finally:
        viz.kill()
        viz.wait()
        node.destroy_node()
        rclpy.try_shutdown()


def section(results: dict[str, list[float]], args: argparse.Namespace) -> str:
    lines = [f"## {SECTION}", "", "Written by `bench/bench_viz.py`. Command (repository root, after "
             "`. scripts/setup.sh`):", "", "    .venv/bin/python bench/bench_viz.py --write", "",
             f"What is timed: CPU of the viz node's process per step record, {args.records:,} records of a "
             f"random walk on mouse at {args.rate:g} a second from another process, which also takes "
             f"the rays (all arrived). Median of {args.repeats} runs per arm, alternating (the runs in "
             "brackets), microseconds.", "",
             "| input | CPU per record (us) |", "|---|---|"]
    for arm, values in results.items():
        lines.append(f"| {arm} | **{statistics.median(values):.0f}** "
                     f"({', '.join(f'{v:.0f}' for v in values)}) |")
    lines += ["", provenance(machine()), ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    if "--viz" in sys.argv:
        sys.argv.remove("--viz")
        return _events_viz()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=int, default=3000)
    parser.add_argument("--rate", type=float, default=150.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--write", action="store_true", help="update docs/BENCHMARKS.md")
    args = parser.parse_args(argv)
    results: dict[str, list[float]] = {arm: [] for arm in ARMS}
    for _ in range(args.repeats):
        for i, (arm, viz_args) in enumerate(ARMS.items()):
            code = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import bench_viz; "
                    f"print(bench_viz.feed({args.records}, {args.rate}, {viz_args!r}, {90 + i}))")
            out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False,
                                 env=with_profile(os.environ))  # the Fast DDS profile of `piano run`
            if out.returncode != 0:
                raise SystemExit(f"bench_viz: {arm} failed: {out.stderr.strip()[-400:]}")
            results[arm].append(float(out.stdout.strip().splitlines()[-1]))
            print(f"{arm}: {results[arm][-1]:.0f} us per record", file=sys.stderr)
    text = section(results, args)
    print(text)
    if args.write:
        write_section(SECTION, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
