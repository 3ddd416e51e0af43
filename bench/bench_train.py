"""Training throughput of the in-process trainer: steps/s on one core, and peak memory.

    .venv/bin/python bench/bench_train.py [--world mouse] [--episodes 20] [--max-steps 5000] [--write]

Runs `InProcessRun` (simulator core, four corner learners, training agent, intermediate agent,
learning on, greedy) for a number of training episodes from fresh tables, after a warm-up run
(numba's cache loaded, kernels compiled), pinned to one core (os.sched_setaffinity, like
`taskset -c 0`). Then profiles a shorter run with cProfile and reports where a step's time goes,
in microseconds per step. With --write the figures, the command, machine and versions go into
the "Training in one process" section of docs/BENCHMARKS.md (only that section is touched).
"""

from __future__ import annotations

import argparse
import cProfile
import datetime as dt
import os
import platform
import pstats
import resource
import sys
import time
from pathlib import Path

from benchlib import DOC, ROOT, cpu_model, write_section

for _pkg in [ROOT / "bringup", *sorted((ROOT / "src").iterdir())]:
    if (_pkg / "package.xml").exists() and str(_pkg) not in sys.path:
        sys.path.insert(0, str(_pkg))

import numba  # noqa: E402
import numpy as np  # noqa: E402

from piano_sim.world import load  # noqa: E402
from piano_training.trainer import InProcessRun, RunConfig  # noqa: E402

TARGET = 10_000
SECTION = "Training in one process"


def config(args: argparse.Namespace, episodes: int, max_steps: int) -> RunConfig:
    return RunConfig(episodes=episodes, eval_episodes=0, max_steps=max_steps, seed=args.seed)


def run_training(scenario, cfg: RunConfig) -> tuple[float, int, int, int]:
    """(seconds, steps, collisions, successes) of cfg.episodes training episodes from fresh tables."""
    run = InProcessRun(scenario, cfg)
    collisions = successes = 0
    started = time.perf_counter()
    for episode in range(cfg.episodes):
        result = run.run_episode(episode, learning=True)
        collisions += result.collisions
        successes += result.reached
    return time.perf_counter() - started, run.total_steps, collisions, successes


# Where a step's time goes: (label, function name as pstats keys it (file suffix, name)).
PARTS = [
    ("whole step loop (run_episode)", ("trainer.py", "run_episode")),
    ("simulator step (physics + swept collision)", ("env.py", "step")),
    ("  swept collision kernel (numba)", ("collision.py", "sweep_blocked")),
    ("simulator observe (20 rays + float32 copy)", ("env.py", "observe")),
    ("  ray kernel (numba)", ("collision.py", "cast_rays")),
    ("corner states kernel (quantise, bits, index)", ("qlearning.py", "corner_states")),
    ("intermediate choose (256 candidates, tie-break)", ("selector.py", "choose_from_tables")),
    ("  candidates + summed Q + argmax kernel", ("selector.py", "_choose_kernel")),
    ("four Q updates kernel (update_corners)", ("qlearning.py", "update_corners")),
    ("training direction (8 neighbours)", ("td.py", "direction")),
    ("  cell + neighbours kernel", ("td.py", "_best_neighbours")),
    ("training TD update", ("td.py", "update")),
    ("  TD kernel", ("td.py", "_td_update")),
    ("intermediate observe", ("selector.py", "observe")),
]


def profile(scenario, cfg: RunConfig
            ) -> tuple[list[tuple[str, float, int]], list[tuple[str, float, float]], int]:
    """cProfile a training run of the step-by-step loop (the fused loop is one compiled call per episode,
    opaque to cProfile): (parts: label, us/step cumulative, calls), (top by own time), steps."""
    profiler = cProfile.Profile()
    run = InProcessRun(scenario, cfg, compiled=False)
    profiler.enable()
    for episode in range(cfg.episodes):
        run.run_episode(episode, learning=True)
    profiler.disable()
    steps = run.total_steps
    stats = pstats.Stats(profiler).stats  # {(file, line, name): (cc, nc, tottime, cumtime, callers)}
    parts = []
    for label, (suffix, name) in PARTS:
        hits = [(v[1], v[3]) for (file, _, fn), v in stats.items() if fn == name and file.endswith(suffix)]
        if hits:
            calls = sum(c for c, _ in hits)
            parts.append((label, sum(t for _, t in hits) / steps * 1e6, calls))
    own = sorted(stats.items(), key=lambda kv: kv[1][2], reverse=True)[:12]
    top = [(f"{Path(file).name}:{line}({fn})" if file != "~" else fn, v[2] / steps * 1e6, v[1] / steps)
           for (file, line, fn), v in own]
    return parts, top, steps


BASELINE_SCRIPT = """
import sys, time
sys.path[:0] = sys.argv[1].split("|")
from piano_training.trainer import InProcessRun, RunConfig
from piano_sim.world import load
scenario = load(sys.argv[2])
def go(episodes, max_steps):
    run = InProcessRun(scenario, RunConfig(episodes=episodes, eval_episodes=0, max_steps=max_steps,
                                           seed=int(sys.argv[5])))
    t = time.perf_counter()
    for e in range(episodes):
        run.run_episode(e, learning=True)
    return time.perf_counter() - t, run.total_steps
go(1, 2000)
print(*go(int(sys.argv[3]), int(sys.argv[4])))
"""


def export_commit(commit: str) -> Path:
    """The commit's bringup/ and src/ in a temporary directory (git archive; the tree is untouched)."""
    import subprocess
    import tempfile

    out = Path(tempfile.mkdtemp(prefix="bench_train_baseline_"))
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "bringup", "src"], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(out)], input=archive, check=True)
    return out


def time_baseline(tree: Path, args: argparse.Namespace) -> tuple[float, int]:
    """(seconds, steps) of the same training run with the code in tree, in a child process (same core)."""
    import subprocess

    paths = [tree / "bringup", *sorted(p for p in (tree / "src").iterdir() if (p / "package.xml").exists())]
    done = subprocess.run([sys.executable, "-c", BASELINE_SCRIPT, "|".join(map(str, paths)), args.world,
                           str(args.episodes), str(args.max_steps), str(args.seed)],
                          capture_output=True, text=True, check=True)
    seconds, steps = done.stdout.split()
    return float(seconds), int(steps)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--world", default="mouse")
    parser.add_argument("--episodes", type=int, default=20, help="timed training episodes")
    parser.add_argument("--max-steps", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=2, help="timed runs; the best is reported")
    parser.add_argument("--profile-episodes", type=int, default=3, help="episodes of the cProfile run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--core", type=int, default=0)
    parser.add_argument("--write", action="store_true", help="update docs/BENCHMARKS.md")
    parser.add_argument("--baseline", default="",
                        help="a git commit to compare with: its code is exported to a temporary directory "
                             "and timed the same way, each of its runs right after one of this tree's")
    parser.add_argument("--check", action="store_true",
                        help="also check bench/reference_trace.json (identical traces and tables)")
    args = parser.parse_args(argv)

    try:
        os.sched_setaffinity(0, {args.core})
        pinned = f"pinned to core {args.core}"
    except (AttributeError, OSError) as exc:
        pinned = f"not pinned ({exc})"
    scenario = load(args.world)
    t0 = time.perf_counter()
    run_training(scenario, config(args, 1, 2000))  # warm-up: numba cache / compilation, imports
    warmup = time.perf_counter() - t0
    baseline_runs: list[tuple[float, int]] = []
    baseline_dir = export_commit(args.baseline) if args.baseline else None
    runs = []
    for _ in range(args.repeats):
        runs.append(run_training(scenario, config(args, args.episodes, args.max_steps)))
        if baseline_dir is not None:
            baseline_runs.append(time_baseline(baseline_dir, args))
    seconds, steps, collisions, successes = min(runs)
    rate = steps / seconds
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    verdict = "meets" if rate >= TARGET else "BELOW"
    print(f"training: {rate:,.0f} steps/s on {scenario.name} ({args.episodes} episodes, {steps:,} steps, "
          f"{successes} reached, best of {args.repeats}: {', '.join(f'{r[0]:.2f}' for r in runs)} s, "
          f"{pinned}); "
          f"peak RSS {peak_mib:.0f} MiB; {verdict} the {TARGET:,} target")

    baseline_line = ""
    if baseline_runs:
        b_seconds, b_steps = min(baseline_runs)
        b_rate = b_steps / b_seconds
        baseline_line = (f"commit {args.baseline[:12]} (before): {b_rate:,.0f} steps/s "
                         f"({1e6 / b_rate:.1f} us/step; "
                         f"runs {', '.join(f'{r[0]:.2f}' for r in baseline_runs)} s), timed alternately with "
                         f"this tree under the same load; this tree x{rate / b_rate:.2f}")
        print(baseline_line)

    parts, top, prof_steps = profile(scenario, config(args, args.profile_episodes, args.max_steps))
    print(f"\ncProfile of {args.profile_episodes} episodes ({prof_steps:,} steps), us per step (cumulative):")
    for label, us, calls in parts:
        print(f"  {us:8.1f}  {label}  ({calls / prof_steps:.0f} calls/step)")
    print("top by own time, us per step:")
    for name, us, per in top:
        print(f"  {us:8.1f}  {name}  ({per:.1f} calls/step)")

    check_line = ""
    if args.check:
        import subprocess

        done = subprocess.run([sys.executable, str(ROOT / "bench" / "reference_trace.py"), "--check",
                               str(ROOT / "bench" / "reference_trace.json")], capture_output=True, text=True)
        check_line = (done.stdout.strip().splitlines() or ["no output"])[-1]
        print(f"reference trace: {check_line}")
        if done.returncode != 0:
            print("bench: the results differ from bench/reference_trace.json", file=sys.stderr)
            return 1

    if args.write:
        command = "taskset -c 0 .venv/bin/python bench/bench_train.py --write" + (
            " --check" if args.check else "") + (f" --baseline {args.baseline}" if args.baseline else "")
        defaults = {"world": "mouse", "episodes": 20, "max_steps": 5000}
        for key, value in defaults.items():
            if getattr(args, key) != value:
                command += f" --{key.replace('_', '-')} {getattr(args, key)}"
        part_rows = "\n".join(f"| {label.strip()} | {us:.1f} | {calls / prof_steps:.0f} |"
                              for label, us, calls in parts)
        top_rows = "\n".join(f"| `{name}` | {us:.1f} | {per:.1f} |" for name, us, per in top)
        text = f"""Written by `bench/bench_train.py`. Command (repository root, after `. scripts/setup.sh`):

    {command}

What is timed: `InProcessRun.run_episode` with learning on, as `piano train` runs it (since the fused
loop, piano_training.fused, one compiled call per episode; bench/bench_budget.py compares it with the
step-by-step loop side by side): simulator step and 20 rays, the corners' states, proposals and Q
updates, the training agent's direction and TD update, the intermediate agent's choice among 256
joint actions; {args.episodes} training episodes of at most {args.max_steps:,} steps on
`{scenario.name}` from fresh tables (seed {args.seed}), after a warm-up run ({warmup:.1f} s: numba
cache); best of {args.repeats} runs, process pinned to one core.
Peak memory is the process's maximum resident set size (`ru_maxrss`) at the end of the timed runs.

| figure | value |
|---|---|
| steps per second | **{rate:,.0f}** (target {TARGET:,}: {verdict.lower()}) |
| microseconds per step | {1e6 / rate:.1f} |
| steps in a run | {steps:,} ({successes} of {args.episodes} episodes reached, {collisions:,} collisions) |
| all runs (s) | {", ".join(f"{r[0]:.2f}" for r in runs)} |
| peak memory (RSS) | {peak_mib:.0f} MiB |
| machine | {cpu_model()}, {os.cpu_count()} cores, {pinned}; load avg {os.getloadavg()[0]:.2f} |
| date | {dt.date.today().isoformat()} |
| versions | Python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__} |

Where the time goes in the step-by-step loop (`compiled=False`, which the fused loop replaces; the
fused loop itself is one compiled call, opaque to cProfile): cProfile of {args.profile_episodes} episodes
({prof_steps:,} steps; profiling inflates Python-level calls, so the sum exceeds the unprofiled
1e6 / rate). Cumulative time per step:

| part | us per step | calls per step |
|---|---|---|
{part_rows}

{("Before: " + baseline_line + ".") if baseline_line else ""}
{("Same results: `bench/reference_trace.py --check bench/reference_trace.json`: " + check_line + ".")
 if check_line else ""}

Top entries by own time:

| function | us per step | calls per step |
|---|---|---|
{top_rows}
"""
        write_section(SECTION, text)  # only that section is touched
        print(f"bench: wrote the {SECTION} section of {DOC.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
