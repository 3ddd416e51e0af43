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
import re
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for _pkg in [ROOT / "bringup", *sorted((ROOT / "src").iterdir())]:
    if (_pkg / "package.xml").exists() and str(_pkg) not in sys.path:
        sys.path.insert(0, str(_pkg))

import numba  # noqa: E402
import numpy as np  # noqa: E402

from piano_bringup.trainer import InProcessRun, RunConfig  # noqa: E402
from piano_sim.world import load  # noqa: E402

TARGET = 10_000
DOC = ROOT / "docs" / "BENCHMARKS.md"
SECTION = "Training in one process"
HEADER = """# Benchmarks

Each section below is written by a script in `bench/`, which states the command that produced it;
re-run that command (with `--write`) to refresh the section. Figures are from this project's
development machine unless the section says otherwise.
"""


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
    ("corner states (quantise, bits, index)", ("trainer.py", "corner_states")),
    ("intermediate choose (256 candidates)", ("selector.py", "choose")),
    ("  sector candidates", ("selector.py", "candidates")),
    ("  summed Q", ("selector.py", "summed_q")),
    ("four Q updates (CornerLearner.update)", ("qlearning.py", "update")),
    ("four proposals (CornerLearner.action_values)", ("qlearning.py", "action_values")),
    ("training direction (8 neighbours)", ("td.py", "direction")),
    ("training TD update", ("td.py", "update")),
    ("intermediate observe", ("selector.py", "observe")),
]


def profile(scenario, cfg: RunConfig
            ) -> tuple[list[tuple[str, float, int]], list[tuple[str, float, float]], int]:
    """cProfile a training run: (parts: label, us/step cumulative, calls), (top by own time), steps."""
    profiler = cProfile.Profile()
    run = InProcessRun(scenario, cfg)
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


# -- prototype of faster agents (this file only; the packages are not changed) ---------------------
# Proposals for the agents' owners, measured by --prototype: the same results bit for bit (checked),
# with the per-step numpy calls on tiny arrays replaced by one compiled kernel each.

@numba.njit(cache=True)
def _corner_states(ranges32, scale, levels_count, out):
    """quantise + obstacle_bits + peer_bits + state_index of the four corners, in one pass."""
    top = levels_count - 1
    n_rays = ranges32.shape[1]
    bits = np.zeros(4, dtype=np.int64)
    for i in range(4):
        index = 0
        digit = 1
        lowest = top
        for k in range(n_rays):
            level = np.floor(np.float64(ranges32[i, k]) * scale)
            if level > top:
                level = top
            value = np.int64(level)
            lowest = min(lowest, value)
            index += value * digit
            digit *= levels_count
        out[i] = index
        bits[i] = 1 if lowest < top else 0
    total = bits.sum()
    for i in range(4):
        if total - bits[i] > 0:
            out[i] += digit


@numba.njit(cache=True)
def _choose_kernel(proposals, actions, ux, uy, translates, moves, tried, cos_rel, sin_rel, cos_narrow,
                   cos_wide, start_level, deadlock, best):
    """IntermediateAgent.candidates + choose up to the tie-break: (number of best, level, cleared)."""
    n = actions.shape[0]
    values = np.empty(n)
    for j in range(n):
        values[j] = (proposals[0, actions[j, 0]] + proposals[1, actions[j, 1]] + proposals[2, actions[j, 2]]
                     + proposals[3, actions[j, 3]])
    mask = np.zeros(n, dtype=np.bool_)
    level = start_level
    cleared = False
    while True:
        found = False
        for j in range(n):
            if level == 2:
                m = moves[j]
            else:
                m = translates[j] and (ux[j] * cos_rel + uy[j] * sin_rel) >= (cos_narrow if level == 0
                                                                             else cos_wide)
            if deadlock and tried[j]:
                m = False
            mask[j] = m
            found = found or m
        if found or not deadlock:
            break
        if level == 2:
            cleared = True
            for j in range(n):
                mask[j] = moves[j]
            break
        level += 1
    top = -np.inf
    for j in range(n):
        if mask[j] and values[j] > top:
            top = values[j]
    count = 0
    for j in range(n):
        if mask[j] and values[j] == top:
            best[count] = j
            count += 1
    return count, level, cleared


def install_prototype() -> None:
    """Patch InProcessRun.corner_states, TDTrainingAgent.direction and IntermediateAgent.choose."""
    import math

    from intermediate_agent.selector import IntermediateAgent
    from training_agent.td import NEIGHBOUR_ANGLES, NEIGHBOURS, TDTrainingAgent

    def corner_states(self, ranges):
        p = self.config.learner
        out = np.empty(4, dtype=np.int64)
        _corner_states(ranges, (p.sensor_levels - 1) / p.sensor_range, p.sensor_levels, out)
        return out.tolist()

    offsets = [(int(dr) + 1, int(dc) + 1) for dc, dr in NEIGHBOURS]
    angles = NEIGHBOUR_ANGLES.tolist()

    def direction(self, x, y):
        row, col = self.grid.cell(x, y)
        block = self._padded[row:row + 3, col:col + 3].tolist()
        values = [block[dr][dc] for dr, dc in offsets]
        top = max(values)
        best = [k for k, v in enumerate(values) if v == top]
        k = best[0] if len(best) == 1 else best[int(self.rng.integers(len(best)))]
        self._target = (row + int(NEIGHBOURS[k][1]), col + int(NEIGHBOURS[k][0]))
        return angles[k]

    def choose(self, proposals, direction, theta):
        p = self.params
        if not hasattr(self, "_proto"):
            self._proto = (np.ascontiguousarray(self.corner_actions, dtype=np.int64), np.empty(256, np.int64),
                           math.cos(p.sector) - 1e-9, math.cos(p.wide_sector) - 1e-9)
        actions, best, cos_narrow, cos_wide = self._proto
        relative = direction - theta
        start = 0 if (not p.deadlock_rule or self.still_steps < p.widen_after) else (
            1 if self.still_steps < p.any_after else 2)
        count, self.last_level, cleared = _choose_kernel(
            np.asarray(proposals, dtype=np.float64), actions, self._ux, self._uy, self.translates, self.moves,
            self.tried, math.cos(relative), math.sin(relative), cos_narrow, cos_wide, start, p.deadlock_rule,
            best)
        if cleared:
            self.tried[:] = False
        return int(best[0] if count == 1 else best[int(self.rng.integers(count))])

    InProcessRun.corner_states = corner_states
    TDTrainingAgent.direction = direction
    IntermediateAgent.choose = choose


def trajectories(scenario, cfg: RunConfig) -> list[tuple]:
    run = InProcessRun(scenario, cfg)
    out = []
    for episode in range(cfg.episodes):
        r = run.run_episode(episode, learning=True, keep_path=True)
        out.append((r.steps, r.collisions, r.reached, r.path_length, r.path.tobytes(), r.actions.tobytes()))
    return out + [tuple(q.tobytes() for q in run.agents.q_tables()) + (run.agents.training.v.tobytes(),)]


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def write_section(text: str) -> None:
    """Replace (or append) only the '## Training in one process' section of docs/BENCHMARKS.md."""
    doc = DOC.read_text() if DOC.exists() else HEADER
    section = f"## {SECTION}\n\n" + text.strip() + "\n"
    pattern = re.compile(rf"^## {re.escape(SECTION)}\n.*?(?=^## |\Z)", re.S | re.M)
    if pattern.search(doc):
        doc = pattern.sub(lambda _: section + "\n", doc, count=1).rstrip() + "\n"
    else:
        doc = doc.rstrip() + "\n\n" + section
    DOC.parent.mkdir(parents=True, exist_ok=True)
    DOC.write_text(doc)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="mouse")
    parser.add_argument("--episodes", type=int, default=20, help="timed training episodes")
    parser.add_argument("--max-steps", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=2, help="timed runs; the best is reported")
    parser.add_argument("--profile-episodes", type=int, default=3, help="episodes of the cProfile run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--core", type=int, default=0)
    parser.add_argument("--write", action="store_true", help="update docs/BENCHMARKS.md")
    parser.add_argument("--prototype", action="store_true",
                        help="also time the compiled-kernel prototype (checked bit-identical first)")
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
    runs = [run_training(scenario, config(args, args.episodes, args.max_steps)) for _ in range(args.repeats)]
    seconds, steps, collisions, successes = min(runs)
    rate = steps / seconds
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    verdict = "meets" if rate >= TARGET else "BELOW"
    print(f"training: {rate:,.0f} steps/s on {scenario.name} ({args.episodes} episodes, {steps:,} steps, "
          f"{successes} reached, best of {args.repeats}: {', '.join(f'{r[0]:.2f}' for r in runs)} s, "
          f"{pinned}); "
          f"peak RSS {peak_mib:.0f} MiB; {verdict} the {TARGET:,} target")

    parts, top, prof_steps = profile(scenario, config(args, args.profile_episodes, args.max_steps))
    print(f"\ncProfile of {args.profile_episodes} episodes ({prof_steps:,} steps), us per step (cumulative):")
    for label, us, calls in parts:
        print(f"  {us:8.1f}  {label}  ({calls / prof_steps:.0f} calls/step)")
    print("top by own time, us per step:")
    for name, us, per in top:
        print(f"  {us:8.1f}  {name}  ({per:.1f} calls/step)")

    proto_line = ""
    if args.prototype:
        check = config(args, 2, args.max_steps)
        reference = trajectories(scenario, check)
        install_prototype()
        run_training(scenario, config(args, 1, 2000))  # compile the prototype kernels
        same = trajectories(scenario, check) == reference
        proto_runs = [run_training(scenario, config(args, args.episodes, args.max_steps))
                      for _ in range(args.repeats)]
        p_seconds, p_steps, _, _ = min(proto_runs)
        proto_rate = p_steps / p_seconds
        proto_line = (f"prototype (compiled corner states, direction in Python, compiled candidate choice): "
                      f"{proto_rate:,.0f} steps/s, x{proto_rate / rate:.2f}; identical paths, actions and "
                      f"tables over 2 episodes: {'yes' if same else 'NO'}")
        print(proto_line)
        if not same:
            print("bench: the prototype changed the results; not reported", file=sys.stderr)
            proto_line = ""

    if args.write:
        command = "taskset -c 0 .venv/bin/python bench/bench_train.py --write" + (
            " --prototype" if args.prototype else "")
        defaults = {"world": "mouse", "episodes": 20, "max_steps": 5000}
        for key, value in defaults.items():
            if getattr(args, key) != value:
                command += f" --{key.replace('_', '-')} {getattr(args, key)}"
        part_rows = "\n".join(f"| {label.strip()} | {us:.1f} | {calls / prof_steps:.0f} |"
                              for label, us, calls in parts)
        top_rows = "\n".join(f"| `{name}` | {us:.1f} | {per:.1f} |" for name, us, per in top)
        text = f"""Written by `bench/bench_train.py`. Command (repository root, after `. scripts/setup.sh`):

    {command}

What is timed: `InProcessRun.run_episode` with learning on, as `piano train` runs it (simulator
step and 20 rays, the corners' states, proposals and Q updates, the training agent's direction and
TD update, the intermediate agent's choice among 256 joint actions), {args.episodes} training
episodes of at most {args.max_steps:,} steps on `{scenario.name}` from fresh tables (seed {args.seed}),
after a warm-up run ({warmup:.1f} s: numba cache); best of {args.repeats} runs, process pinned to one core.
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

Where the time goes: cProfile of {args.profile_episodes} episodes ({prof_steps:,} steps; profiling
inflates Python-level calls, so the sum exceeds the unprofiled 1e6 / rate). Cumulative time per step:

| part | us per step | calls per step |
|---|---|---|
{part_rows}

{("Prototype (`--prototype`, in this bench file only, agents unchanged): " + proto_line + ".") if proto_line
 else ""}

Top entries by own time:

| function | us per step | calls per step |
|---|---|---|
{top_rows}
"""
        write_section(text)
        print(f"bench: wrote the {SECTION} section of {DOC.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
