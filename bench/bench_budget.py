"""In-process training speed, side by side: the fused compiled loop against the step-by-step loops,
one copy on one core and 64 copies on every core, paper agents and planner + heading.

    .venv/bin/python bench/bench_budget.py [--world mouse] [--steps 300000] [--copies 64] [--write]

Each case trains from fresh tables (learning on, `piano train`'s code: InProcessRun for one copy,
BatchRun for many) until at least --steps environment steps were made, after a warm-up run (numba's
cache, compilation); the best of --repeats runs is reported. One-copy cases run pinned to one core,
the many-copy cases on every core of the machine (numba's threads: NUMBA_NUM_THREADS is set to the
machine's cores unless given). With --write the table goes into
the "Training speed: fused loop" section of docs/BENCHMARKS.md (only that section is touched).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from benchlib import ROOT, machine, provenance, write_section

# The many-copy cases run on every core: piano_training.fused takes numba's threads only when asked
# (NUMBA_NUM_THREADS), read when it is imported.
os.environ.setdefault("NUMBA_NUM_THREADS", str(os.cpu_count() or 1))

for _pkg in [ROOT / "bringup", *sorted((ROOT / "src").iterdir())]:
    if (_pkg / "package.xml").exists() and str(_pkg) not in sys.path:
        sys.path.insert(0, str(_pkg))

import numba  # noqa: E402

from piano_sim.world import load  # noqa: E402
from piano_training.batch_run import BatchRun  # noqa: E402
from piano_training.follower import RunFollower  # noqa: E402
from piano_training.trainer import InProcessRun, RunConfig  # noqa: E402

SECTION = "Training speed: fused loop"
AGENTS = {"paper": ("paper", "paper"), "planner + heading": ("planner", "heading")}
TARGETS = {("paper", 1): 150_000, ("planner + heading", 1): 30_000, ("paper", 64): 600_000,
           ("planner + heading", 64): 100_000}


def timed(scenario, agents: str, copies: int, steps: int, max_steps: int,
          compiled: bool) -> tuple[float, int]:
    """(seconds, env steps) of training episodes until `steps` env steps, from fresh tables."""
    training, intermediate = AGENTS[agents]
    episodes = max(1, steps // (max_steps * copies) + 1)
    config = RunConfig(episodes=episodes, eval_episodes=0, max_steps=max_steps, seed=0,
                       training_agent=training, intermediate_agent=intermediate, envs=copies)
    started = time.perf_counter()
    if copies == 1:
        run = InProcessRun(scenario, config, compiled=compiled)
        for episode in range(episodes):
            run.run_episode(episode, learning=True)
            if run.total_steps >= steps:
                break
        total = run.total_steps
    else:
        follower = RunFollower(config, copies)
        BatchRun(scenario, config, compiled=compiled).run(follower)
        total = follower.total_steps
    return time.perf_counter() - started, total


def measure(scenario, agents: str, copies: int, steps: int, max_steps: int, compiled: bool,
            repeats: int) -> tuple[float, list[float]]:
    pinned = copies == 1
    cores = os.sched_getaffinity(0)
    if pinned:
        os.sched_setaffinity(0, {min(cores)})
    try:
        timed(scenario, agents, copies, min(steps, 20_000), max_steps, compiled)  # warm-up
        runs = [timed(scenario, agents, copies, steps, max_steps, compiled) for _ in range(repeats)]
    finally:
        os.sched_setaffinity(0, cores)
    rates = [s / t for t, s in runs]
    return max(rates), rates


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--world", default="mouse")
    parser.add_argument("--steps", type=int, default=300_000, help="env steps per timed run (at least)")
    parser.add_argument("--reference-steps", type=int, default=60_000,
                        help="env steps per timed run of the step-by-step loops (slower)")
    parser.add_argument("--max-steps", type=int, default=5000)
    parser.add_argument("--copies", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args(argv)
    where = machine()
    scenario = load(args.world)
    rows = []
    for agents in AGENTS:
        for copies in (1, args.copies):
            for compiled in (True, False):
                steps = args.steps if compiled else args.reference_steps
                best, rates = measure(scenario, agents, copies, steps, args.max_steps, compiled, args.repeats)
                target = TARGETS.get((agents, copies if copies == 1 else 64))
                loop = "fused" if compiled else "step by step"
                rows.append((agents, copies, loop, best, target if compiled else None))
                print(f"{agents:18s} {copies:3d} copies  {loop:26s} {best:12,.0f} env-steps/s  "
                      f"(runs {', '.join(f'{r:,.0f}' for r in rates)})" + (f"  target {target:,}" if target
                                                                             and compiled else ""))
    if args.write:
        command = "python bench/bench_budget.py --write" + "".join(
            f" --{k.replace('_', '-')} {getattr(args, k)}" for k, d in
            (("world", "mouse"), ("steps", 300_000), ("copies", 64)) if getattr(args, k) != d)
        lines = []
        for agents, copies, loop, best, target in rows:
            cores = "1 core" if copies == 1 else f"{os.cpu_count()} cores"
            verdict = f"{target:,} ({'met' if best >= target else 'not met'})" if target else ""
            lines.append(f"| {agents} | {copies} | {cores} | {loop} | **{best:,.0f}** | {verdict} |")
        table = "\n".join(lines)
        text = f"""Written by `bench/bench_budget.py`. Command (repository root, after `. scripts/setup.sh`):

    {command}

Training from fresh tables on `{scenario.name}` (learning on, max {args.max_steps:,} steps per episode),
`piano train`'s code: InProcessRun for one copy, BatchRun for {args.copies} copies (`--envs {args.copies}`).
"fused" is piano_training.fused (paper agents) and piano_training.fused_planner (planner + heading): the
whole step of every copy in one numba kernel, returning to Python when an episode ends; "step by
step" the loops they replace (compiled=False), which give the same traces. Best of {args.repeats}
runs of at least {args.steps:,} env steps ({args.reference_steps:,} for the step-by-step loops) after
a warm-up. numba {numba.__version__}, {numba.config.NUMBA_NUM_THREADS}
threads.

| agents | copies | cores | loop | env-steps/s | target |
|---|---|---|---|---|---|
{table}

{provenance(where)}
"""
        write_section(SECTION, text)
        print(f"wrote the {SECTION!r} section of docs/BENCHMARKS.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
