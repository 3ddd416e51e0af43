"""Simulator steps per second: PianoEnv.step (physics, swept collision, all 20 rays) on one core.

    .venv/bin/python bench/bench_sim.py [--world mouse] [--steps 200000] [--write] [--profile]

A fixed pseudo-random joint-action sequence (seeded) drives the object from the world's start;
an episode restarts at the goal or after max_steps. Numba compilation is warmed up first, the
process is pinned to one core (os.sched_setaffinity, like `taskset -c 0`). With --write the
figure, command, machine and versions go into the "Simulator" section of docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import cProfile
import datetime as dt
import io
import os
import platform
import pstats
import sys
import time

from benchlib import DOC, ROOT, cpu_model, write_section

for _pkg in [ROOT / "bringup", *sorted((ROOT / "src").iterdir())]:
    if (_pkg / "package.xml").exists() and str(_pkg) not in sys.path:
        sys.path.insert(0, str(_pkg))

import numba  # noqa: E402
import numpy as np  # noqa: E402

from piano_sim.env import PianoEnv  # noqa: E402
from piano_sim.params import SimParams  # noqa: E402
from piano_sim.world import Goal, OccupancyMap, Pose2D, Scenario, load  # noqa: E402

TARGET = 20_000


def maze_fallback(size: int = 800, seed: int = 0) -> Scenario:
    """A generated 800 x 800 maze (corridors 60 wide, walls 4 thick) for when a world is missing."""
    rng = np.random.default_rng(seed)
    occ = np.zeros((size, size), dtype=bool)
    occ[:4, :] = occ[-4:, :] = occ[:, :4] = occ[:, -4:] = True
    for k in range(100, size - 50, 100):
        gap = int(rng.integers(40, size - 100))
        occ[k:k + 4, :] = True
        occ[k:k + 4, gap:gap + 60] = False
    return Scenario("maze", "<generated>", "<generated>", OccupancyMap(occ, 1.0), Pose2D(400.0, 50.0, 0.0),
                    Goal(400.0, 750.0, 20.0))


def load_world(name: str) -> Scenario:
    try:
        return load(name)
    except Exception as exc:  # noqa: BLE001 - any failure: say so and fall back
        print(f"bench: world {name!r} unavailable ({exc}); using a generated 800x800 maze", file=sys.stderr)
        return maze_fallback()


def run(env: PianoEnv, actions: np.ndarray) -> tuple[float, int, int]:
    """Seconds for len(actions) steps; (seconds, collisions, episodes)."""
    env.reset(seed=0)
    step = env.step
    collisions = episodes = 0
    start = time.perf_counter()
    for joint in actions.tolist():
        _, _, terminated, truncated, info = step(joint)
        collisions += info.collided
        if terminated or truncated:
            episodes += 1
            env.reset()
    return time.perf_counter() - start, collisions, episodes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--world", default="mouse")
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--repeats", type=int, default=3, help="timed runs; the best is reported")
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--core", type=int, default=0)
    parser.add_argument("--write", action="store_true", help="update docs/BENCHMARKS.md")
    parser.add_argument("--profile", action="store_true", help="cProfile one run and print the top entries")
    args = parser.parse_args(argv)

    try:
        os.sched_setaffinity(0, {args.core})
        pinned = f"pinned to core {args.core}"
    except (AttributeError, OSError) as exc:
        pinned = f"not pinned ({exc})"
    scenario = load_world(args.world)
    env = PianoEnv(scenario, SimParams())
    actions = np.random.default_rng(args.seed).integers(0, 256, size=args.steps)
    run(env, actions[:5_000])  # warm-up: numba compilation / cache load
    times = []
    for _ in range(args.repeats):
        seconds, collisions, episodes = run(env, actions)
        times.append(seconds)
    best = min(times)
    rate = args.steps / best
    verdict = "meets" if rate >= TARGET else "BELOW"
    line = (f"simulator: {rate:,.0f} steps/s on {scenario.name} ({args.steps:,} steps, "
            f"best of {args.repeats}, {collisions:,} collisions, {episodes} episode ends, {pinned}); "
            f"{verdict} the {TARGET:,} target")
    print(line)

    profile_text = ""
    if args.profile or rate < TARGET:
        profiler = cProfile.Profile()
        profiler.enable()
        run(env, actions[: min(args.steps, 50_000)])
        profiler.disable()
        out = io.StringIO()
        pstats.Stats(profiler, stream=out).sort_stats("tottime").print_stats(12)
        profile_text = out.getvalue()
        print(profile_text)

    if args.write:
        command = "taskset -c 0 .venv/bin/python bench/bench_sim.py --write"
        if args.world != "mouse":
            command += f" --world {args.world}"
        text = f"""Written by `bench/bench_sim.py`. Command (repository root, after `. scripts/setup.sh`):

    {command}

What is timed: `PianoEnv.step` (quasi-static physics, swept collision of the rectangle against the
map, all 20 range rays of `observe()`), {args.steps:,} steps of a fixed pseudo-random joint-action
sequence (numpy seed {args.seed}) from the `{scenario.name}` world's start, restarting the episode at the
goal or after max_steps; after a warm-up of 5,000 steps (numba compilation), best of {args.repeats} runs,
process pinned to one core.

| figure | value |
|---|---|
| steps per second | **{rate:,.0f}** (target {TARGET:,}: {verdict.lower()}) |
| all runs (s) | {", ".join(f"{t:.2f}" for t in times)} |
| collisions in a run | {collisions:,} of {args.steps:,} steps |
| machine | {cpu_model()}, {os.cpu_count()} cores, {pinned}; load avg {os.getloadavg()[0]:.2f} |
| date | {dt.date.today().isoformat()} |
| versions | Python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__} |
"""
        write_section("Simulator", text)
        print(f"bench: wrote the Simulator section of {DOC.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
