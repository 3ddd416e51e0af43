"""Steps per second of the ROS 2 node graph on `mouse`: separate processes, composed, and `piano train`
(in-process) in the same run, for one copy of the world and for a batch (--envs, default 1,64),
with the peak memory (VmHWM) of every process; --profile adds a
cProfile of the composed mode (where the time goes); --write updates the "Node graph" section
of docs/BENCHMARKS.md.

    . scripts/setup.sh && .venv/bin/python bench/bench_graph.py --write

Each mode runs as its own `piano` process with the same options (seed, episodes, max steps); the
steps/s figure is the run's own (summary.json: steps from /piano/start to the last record over
that wall time, so start-up is not counted; start-up is reported apart). Peak memory: VmHWM
from /proc/<pid>/status of every process of the run, sampled every 0.2 s until it exits.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import DOC, ROOT, cpu_seconds, descendants, machine, piano, provenance, write_section

HEADING = "Node graph"
SECTION = f"## {HEADING}"
# env-steps/s the graph is to reach (the targets of docs/BENCHMARKS.md), by (mode, envs)
TARGETS = {("separate", 1): 1000.0, ("composed", 1): 2000.0, ("separate", 64): 20000.0,
           ("composed", 64): 50000.0}


def _status_kib(pid: int, key: str) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _label(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            args = f.read().decode(errors="replace").split("\0")
    except OSError:
        return str(pid)
    node = next((a.split(":=", 1)[1] for a in args if a.startswith("__node:=")), None)
    return (
        node or Path(args[1] if len(args) > 1 and args[0].endswith(("python", "python3")) else args[0]).name
    )


def run_mode(mode: str, envs: int, args: argparse.Namespace, out: Path) -> dict:
    batch = envs > 1
    common = [
        args.scenario,
        "--envs",
        str(envs),
        "--episodes",
        str(args.batch_episodes if batch else args.episodes),
        "--max-steps",
        str(args.batch_max_steps if batch else args.max_steps),
        "--eval-episodes",
        str(args.eval_episodes),
        "--seed",
        str(args.seed),
        "--no-progress",
        "-o",
        str(out),
    ]
    command = [piano(), "train", *common] if mode == "in-process" else \
        [piano(), "run", *common, "--no-record"]
    if mode == "composed":
        command.append("--composed")
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)  # every run picks its own free domain
    started = time.perf_counter()
    process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peaks: dict[str, int] = {}
    cpu: dict[str, float] = {}  # the last CPU seconds read of each process (start-up included)
    labels: dict[int, str] = {}  # each process's label, read while it runs (an exited one's cmdline is empty)
    while process.poll() is None:
        for pid in [process.pid, *descendants(process.pid)]:
            label = labels.get(pid) or ("bringup (piano)" if pid == process.pid else _label(pid))
            if not label or label == str(pid):
                continue  # gone, or a zombie not yet reaped, before it was ever seen running
            labels[pid] = label
            hwm = _status_kib(pid, "VmHWM")
            if hwm is not None:
                peaks[label] = max(peaks.get(label, 0), hwm)
            seconds = cpu_seconds(pid)
            if seconds is not None:
                cpu[label] = max(cpu.get(label, 0.0), seconds)
        time.sleep(0.2)
    stdout, stderr = process.communicate()
    wall = time.perf_counter() - started
    if process.returncode != 0:
        raise SystemExit(f"bench_graph: {mode} failed ({process.returncode}): {stderr.strip()[-500:]}")
    summary = json.loads((out / "summary.json").read_text())
    return {
        "mode": mode,
        "envs": envs,
        "steps_per_s": summary["steps_per_s"],
        "training_steps_per_s": training_rate(out / "metrics.csv"),
        "total_steps": summary["total_steps"],
        "run_s": summary["wall_time_s"],
        "process_s": round(wall, 2),
        "startup_s": (summary.get("graph") or {}).get("startup_s"),
        "peak_kib": peaks,
        "cpu_s": cpu,
        "successes": summary["successes"],
    }


def training_rate(metrics: Path) -> float:
    """Env-steps/s of the training phase: every copy's training steps over the time until the last copy
    ended its training (each copy's episodes follow one another; wall_time_s is an episode's own), before
    the evaluation on copy 0 alone."""
    with open(metrics, newline="") as f:
        rows = [row for row in csv.DictReader(f) if row["phase"] == "train"]
    steps = sum(int(row["steps"]) for row in rows)
    per_copy: dict[str, float] = {}
    for row in rows:
        per_copy[row["copy"]] = per_copy.get(row["copy"], 0.0) + float(row["wall_time_s"])
    return steps / max(per_copy.values()) if per_copy else 0.0


def profile_composed(args: argparse.Namespace, out: Path, top: int = 25) -> str:
    """cProfile of the composed mode in this process: the functions with the most own time."""
    import cProfile
    import io
    import pstats

    from piano_bringup.cli import build_parser, run_config
    from piano_bringup.graph_run import GraphOptions, run_graph
    from piano_sim.world import load

    parsed = build_parser().parse_args(
        [
            "run",
            args.scenario,
            "--episodes",
            str(args.episodes),
            "--max-steps",
            str(args.max_steps),
            "--eval-episodes",
            str(args.eval_episodes),
            "--seed",
            str(args.seed),
        ]
    )
    os.environ.pop("ROS_DOMAIN_ID", None)
    profiler = cProfile.Profile()
    profiler.enable()
    summary = run_graph(
        load(args.scenario), run_config(parsed), out, options=GraphOptions(composed=True, progress=False)
    )
    profiler.disable()
    text = io.StringIO()
    stats = pstats.Stats(profiler, stream=text)
    stats.sort_stats("tottime").print_stats(top)
    print(
        f"profiled composed run: {summary['total_steps']} steps, "
        f"{summary['steps_per_s']} steps/s under cProfile"
    )
    return text.getvalue()


def _verdict(rate: float, target: float) -> str:
    return "meets" if rate >= target else "below"


def section(results: list[dict], args: argparse.Namespace, where: str, notes: str) -> str:
    lines = [
        SECTION,
        "",
        "Written by `bench/bench_graph.py`. Command (repository root, after `. scripts/setup.sh`):",
        "",
        f"    .venv/bin/python bench/bench_graph.py --write{_flags(args)}",
        "",
        "What is timed: `piano train` (in-process), `piano run --no-record` (the node graph as 7 separate "
        "processes) and "
        "`piano run --composed` (all 7 nodes in one process on one EventsExecutor), one after the other, "
        f"on `{args.scenario}` with the same options (one copy: {args.episodes} training episodes, max "
        f"{args.max_steps} steps; a batch of N copies: {args.batch_episodes} episode(s) per copy, max "
        f"{args.batch_max_steps} steps; {args.eval_episodes} evaluation episode(s), seed {args.seed}), so "
        "the same steps. Env-steps/s = steps of every copy / the run's wall time from /piano/start to the "
        "last observation (graph start-up apart); training = the training phase alone (metrics.csv: every "
        "copy's training steps / the time until the last copy's training ended), without the evaluation on "
        "copy 0 alone that ends a batch run. The target is judged on the whole run and, for a batch, on the "
        "training phase too: the evaluation runs one copy (by design), at the one-copy speed. Peak "
        "memory = VmHWM of each process (sampled every 0.2 s).",
        "",
        "| mode | envs | env-steps/s | target | training env-steps/s | steps | run (s) | start-up (s) | "
        "whole process (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        target = TARGETS.get((r["mode"], r["envs"]))
        verdict = "" if target is None else f"{target:,.0f}: " + _verdict(r["steps_per_s"], target)
        if target is not None and r["envs"] > 1:
            verdict += ", training " + _verdict(r["training_steps_per_s"], target)
        startup = "" if r["startup_s"] is None else f"{r['startup_s']:.1f}"
        lines.append(
            f"| {r['mode']} | {r['envs']} | **{r['steps_per_s']:,.0f}** | {verdict or '-'} | "
            f"{r['training_steps_per_s']:,.0f} | {r['total_steps']:,} | "
            f"{r['run_s']:.1f} | {startup or '-'} | {r['process_s']:.1f} |"
        )
    lines += [
        "",
        "Peak memory (VmHWM, MiB) of each process:",
        "",
        "| mode | envs | process | peak MiB |",
        "|---|---|---|---|",
    ]
    for r in results:
        for label, kib in sorted(r["peak_kib"].items()):
            lines.append(f"| {r['mode']} | {r['envs']} | {label} | {kib / 1024:.0f} |")
    lines += ["", "CPU of each process over the whole run, start-up included (sampled every 0.2 s; the "
              "bringup process is the composed graph in composed mode), in microseconds per env-step:", "",
              "| mode | envs | process | CPU us / env-step |", "|---|---|---|---|"]
    for r in results:
        for label, seconds in sorted(r["cpu_s"].items()):
            lines.append(f"| {r['mode']} | {r['envs']} | {label} | {1e6 * seconds / r['total_steps']:,.1f} |")
    total = {f"{r['mode']} (envs {r['envs']})": sum(r["peak_kib"].values()) / 1024 for r in results}
    lines += [
        "",
        "Sum of the peaks: " + ", ".join(f"{m} {v:.0f} MiB" for m, v in total.items()) + ".",
        "",
        provenance(where),
        "",
    ]
    if notes:
        lines += [notes.strip(), ""]
    return "\n".join(lines)


def _flags(args: argparse.Namespace) -> str:
    defaults = build_parser().parse_args([])
    flags = ""
    for name in ("scenario", "episodes", "max_steps", "eval_episodes", "seed", "envs", "batch_episodes",
                 "batch_max_steps"):
        if getattr(args, name) != getattr(defaults, name):
            flags += f" --{name.replace('_', '-')} {getattr(args, name)}"
    return flags + (" --profile" if args.profile else "")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenario", default="mouse")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--max-steps", type=int, default=2000)
    parser.add_argument("--eval-episodes", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--modes", default="in-process,separate,composed")
    parser.add_argument("--envs", default="1,64", help="batch sizes to time, comma separated")
    parser.add_argument("--batch-episodes", type=int, default=4, help="episodes per copy when envs > 1")
    parser.add_argument("--batch-max-steps", type=int, default=500, help="max steps when envs > 1")
    parser.add_argument(
        "--profile", action="store_true", help="also cProfile the composed mode in this process"
    )
    parser.add_argument("--notes", type=Path, help="a Markdown file of notes to put under the table")
    parser.add_argument(
        "--write", action="store_true", help="update the Node graph section of docs/BENCHMARKS.md"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    where = machine()
    results = []
    with tempfile.TemporaryDirectory(prefix="bench_graph_") as tmp:
        runs = [(mode, int(envs)) for envs in args.envs.split(",") for mode in args.modes.split(",")]
        for mode, envs in runs:
            result = run_mode(mode, envs, args, Path(tmp) / f"{mode}_{envs}")
            results.append(result)
            print(
                f"{mode:>10} envs {envs:>3}: {result['steps_per_s']:>9,.0f} env-steps/s "
                f"(training {result['training_steps_per_s']:,.0f}) "
                f"({result['total_steps']} steps in {result['run_s']:.1f} s, start-up {result['startup_s']}, "
                f"process {result['process_s']} s); peak MiB "
                + ", ".join(f"{k} {v / 1024:.0f}" for k, v in sorted(result["peak_kib"].items())),
                flush=True,
            )
        profile = profile_composed(args, Path(tmp) / "profile") if args.profile else ""
    if profile:
        print(profile)
    notes = args.notes.read_text() if args.notes else ""
    text = section(results, args, where, notes)
    if args.write:
        write_section(HEADING, text)
        print(f"wrote the {HEADING} section of {DOC.relative_to(ROOT)}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
