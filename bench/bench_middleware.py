"""What the graph's Fast DDS profile (piano_contract/config/fastdds_profile.xml) does: steps/s with
and without recording, composed and as separate processes, with the profile and without it (Fast
DDS's defaults); --write updates the "Middleware profile" section of docs/BENCHMARKS.md.

    . scripts/setup.sh && .venv/bin/python bench/bench_middleware.py --write

Each repetition runs, in this order, without the profile (not recorded, recorded) and then with it
(not recorded, recorded), so that the machine's drift falls on every side alike. A run is
bench_recording's (`piano run mouse --episodes 1 --eval-episodes 0 --max-steps 3000`). Also the CPU
of the composed graph process's Fast DDS event threads (`dds.ev.*`) in its last recorded run: the
threads that the profile's nack suppression keeps asleep.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

from bench_recording import add_run_arguments, run_once
from benchlib import machine, provenance, write_section

from piano_contract.middleware import PROFILE_ENV, profile_path

SECTION = "Middleware profile"
PROFILES = ("none", "shipped")


def environment(profile: str) -> dict[str, str]:
    """This process's environment with the profile named (shipped) or Fast DDS's defaults (none:
    the variable set empty, which `piano run` reads as no profile)."""
    return {**os.environ, PROFILE_ENV: str(profile_path()) if profile == "shipped" else ""}


def event_thread_seconds(result: dict) -> float:
    return sum(seconds for name, seconds in result["threads"].items() if name.startswith("dds.ev"))


def measure(args: argparse.Namespace, composed: bool, tmp: Path) -> dict:
    mode = "composed" if composed else "separate"
    runs: dict[tuple[str, bool], list[dict]] = {(p, r): [] for p in PROFILES for r in (False, True)}
    for rep in range(args.repeats):
        for profile in PROFILES:
            for record in (False, True):
                result = run_once(args, composed, record, tmp / f"{mode[0]}{rep}{profile}{int(record)}",
                                  env=environment(profile))
                runs[profile, record].append(result)
                print(f"{mode}, profile {profile}, {'with' if record else 'without'} recording: "
                      f"{result['steps_per_s']:.1f} steps/s", file=sys.stderr)
    rows = []
    for profile in PROFILES:
        off, on = runs[profile, False], runs[profile, True]
        paired = [1.0 - b["steps_per_s"] / a["steps_per_s"] for a, b in zip(off, on, strict=True)]
        rows.append({"mode": mode, "profile": profile,
                     "without": statistics.median(r["steps_per_s"] for r in off),
                     "with": statistics.median(r["steps_per_s"] for r in on),
                     "each_without": [r["steps_per_s"] for r in off],
                     "each_with": [r["steps_per_s"] for r in on],
                     "paired": paired, "paired_slowdown": statistics.median(paired),
                     "event_threads": event_thread_seconds(on[-1]) if composed else None})
    return {"mode": mode, "rows": rows}


def section(results: list[dict], args: argparse.Namespace, where: str) -> str:
    flags = f" --repeats {args.repeats}" if args.repeats != build_parser().parse_args([]).repeats else ""
    lines = [
        f"## {SECTION}", "",
        "Written by `bench/bench_middleware.py`. Command (repository root, after `. scripts/setup.sh`):", "",
        f"    .venv/bin/python bench/bench_middleware.py --write{flags}", "",
        f"What is timed: `piano run {args.scenario} --episodes {args.episodes} --eval-episodes 0 --max-steps "
        f"{args.max_steps}` with `--no-record` and with `--record-every 1`, without the graph's Fast DDS "
        f"profile ({PROFILE_ENV} set empty: Fast DDS's defaults) and with it (what `piano run` uses), "
        f"{args.repeats} times each, interleaved. Steps/s: the median of the repetitions; recording's "
        "slow-down: the median of each repetition's recorded run against the run without just before "
        "it. Event threads: CPU seconds of the composed graph process's `dds.ev.*` threads in its last "
        "recorded run.", "",
        "| mode | profile | without recording (steps/s) | with recording (steps/s) | recording's slow-down "
        "(each) | event threads (s) |",
        "|---|---|---|---|---|---|",
    ]
    for result in results:
        for row in result["rows"]:
            def each(values: list[float]) -> str:
                return ", ".join(f"{v:.0f}" for v in values)
            threads = "-" if row["event_threads"] is None else f"{row['event_threads']:.2f}"
            lines.append(
                f"| {row['mode']} | {row['profile']} | **{row['without']:.0f}** "
                f"({each(row['each_without'])}) | **{row['with']:.0f}** ({each(row['each_with'])}) | "
                f"**{-row['paired_slowdown']:+.0%}** "
                f"({', '.join(f'{-x:+.0%}' for x in row['paired'])}) | {threads} |")
    lines += ["", provenance(where), ""]
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_run_arguments(parser, ["composed", "separate"])
    parser.add_argument("--repeats", type=int, default=3, help="runs of each of the four kinds, per mode")
    parser.add_argument("--write", action="store_true", help="update docs/BENCHMARKS.md")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    where = machine()
    with tempfile.TemporaryDirectory(prefix="bench_middleware_") as tmp:
        results = [measure(args, mode == "composed", Path(tmp)) for mode in args.modes]
    text = section(results, args, where)
    print(text)
    if args.write:
        write_section(SECTION, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
