"""Where a step of the composed node graph goes, callback by callback: `piano run mouse --composed` in
this process with every hot callback of every node (and rclpy's Publisher.publish) timed, for one copy
and for a batch. --write updates the "Node graph: callbacks" section of docs/BENCHMARKS.md.

    . scripts/setup.sh && .venv/bin/python bench/bench_callbacks.py --write

Each callback's wall time (time.perf_counter around it) summed over the run, per step (a step: one
command taken by the simulator); a publish is timed inside the callback that makes it, and shown apart.
What the callbacks leave of a step's wall time is the executor's (taking each message, calling the
callback) and the timers'. The timing itself costs about 0.3 us a call. Each batch size runs in a child
process of its own (one rclpy context per run).
"""

from __future__ import annotations

import argparse
import collections
import json
import subprocess
import sys
import time

from benchlib import machine, provenance, write_section

HEADING = "Node graph: callbacks"
# (module, class, method, label): the callbacks of a step, by node
CALLBACKS = [
    ("piano_sim.sim_node", "SimNode", "_on_command", "piano_sim: command"),
    ("learning_agents.corner_node", "CornerNode", "_on_observation", "corner (x4): observation"),
    ("learning_agents.corner_node", "CornerNode", "_on_command", "corner (x4): command"),
    ("training_agent.training_node", "TrainingNode", "_on_observation", "training_agent: observation"),
    ("intermediate_agent.intermediate_node", "IntermediateNode", "_on_observation",
     "intermediate_agent: observation"),
    ("intermediate_agent.intermediate_node", "IntermediateNode", "_on_direction",
     "intermediate_agent: direction"),
    ("piano_bringup.graph_run", "_BringupNode", "_on_step", "bringup: observation"),
    ("piano_bringup.graph_run", "_BringupNode", "_on_command", "bringup: command"),
]
PROPOSALS = "intermediate_agent: proposals (x4)"


def _timed(function, label: str, totals: collections.Counter, calls: collections.Counter):
    clock = time.perf_counter

    def timed(*args):
        start = clock()
        try:
            return function(*args)
        finally:
            totals[label] += clock() - start
            calls[label] += 1

    return timed


def child(envs: int, episodes: int, max_steps: int) -> dict:
    """One run with the callbacks timed -> per-step figures (microseconds)."""
    import importlib

    import rclpy.publisher

    totals, calls = collections.Counter(), collections.Counter()
    for module, cls, method, label in CALLBACKS:
        owner = getattr(importlib.import_module(module), cls)
        setattr(owner, method, _timed(getattr(owner, method), label, totals, calls))
    from intermediate_agent.intermediate_node import IntermediateNode

    factory = IntermediateNode._proposal_callback
    IntermediateNode._proposal_callback = lambda self, corner: _timed(factory(self, corner), PROPOSALS,
                                                                      totals, calls)
    publish = rclpy.publisher.Publisher.publish
    rclpy.publisher.Publisher.publish = _timed(publish, "publish", totals, calls)
    from piano_bringup.cli import main

    out = f"/tmp/bench_callbacks_{envs}"
    argv = ["run", "mouse", "--composed", "--no-record", "--no-progress", "--episodes", str(episodes),
            "--max-steps", str(max_steps), "--eval-episodes", "0", "--envs", str(envs), "--output", out]
    if main(argv) != 0:
        raise SystemExit(f"piano {' '.join(argv)} failed")
    with open(f"{out}/summary.json") as f:
        summary = json.load(f)
    steps = calls["piano_sim: command"]
    return {"envs": envs, "steps": steps, "steps_per_s": summary["steps_per_s"],
            "per_step": {k: totals[k] / steps * 1e6 for k in totals},
            "calls": {k: calls[k] / steps for k in calls}}


def table(result: dict) -> str:
    per_step, calls = result["per_step"], result["calls"]
    step_us = 1e6 / (result["steps_per_s"] / result["envs"])
    labels = [label for *_, label in CALLBACKS]
    labels.insert(labels.index("intermediate_agent: direction"), PROPOSALS)
    rows = [f"| {label} | {calls.get(label, 0):.1f} | {per_step.get(label, 0):,.1f} |" for label in labels]
    callbacks = sum(per_step.get(label, 0) for label in labels)
    return "\n".join([
        f"**{result['envs']} cop{'y' if result['envs'] == 1 else 'ies'}**: {result['steps_per_s']:,.0f} "
        f"env-steps/s, {step_us:,.0f} us a step; the callbacks {callbacks:,.0f} us of it, of which the "
        f"{calls.get('publish', 0):.0f} publishes {per_step.get('publish', 0):,.0f} us; the executor and "
        f"the timers the other {step_us - callbacks:,.0f} us.",
        "",
        "| callback | calls a step | us a step (publishes in it included) |",
        "|---|---|---|",
        *rows])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", default="1,64", help="batch sizes, comma-separated")
    parser.add_argument("--steps", type=int, default=8000, help="steps of the simulator per run")
    parser.add_argument("--write", action="store_true")
    parser.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child is not None:
        max_steps = 2000 if args.child == 1 else 500
        print(json.dumps(child(args.child, max(1, args.steps // max_steps), max_steps)))
        return 0
    where = machine()
    results = []
    for envs in (int(e) for e in args.envs.split(",")):
        done = subprocess.run([sys.executable, __file__, "--child", str(envs), "--steps", str(args.steps)],
                              capture_output=True, text=True, check=False)
        if done.returncode != 0:
            print(done.stderr[-2000:], file=sys.stderr)
            return 1
        results.append(json.loads(done.stdout.strip().splitlines()[-1]))
        print(table(results[-1]), "\n")
    if args.write:
        write_section(HEADING, "\n".join([
            "Written by `bench/bench_callbacks.py`. Command (repository root, after `. scripts/setup.sh`):",
            "", "    .venv/bin/python bench/bench_callbacks.py --write", "",
            "`piano run mouse --composed --no-record` (training agents `paper`; one copy: episodes of 2,000 "
            "steps; a batch: 500) in one process with every node's step callbacks timed (module docstring). "
            "A callback's time holds the publishes it makes; the four corners' callbacks are summed.", "",
            *(table(r) + "\n" for r in results), provenance(where)]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
