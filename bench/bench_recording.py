"""What recording costs the node graph: steps/s with and without the recorder (and the viz node it
brings), as separate processes and composed, and the bag's bytes per step; --write updates the
"Recording" section of docs/BENCHMARKS.md.

    . scripts/setup.sh && .venv/bin/python bench/bench_recording.py --write

Runs alternate (without, with, without, with, ...) so that a change in the machine's load hits
both sides alike; the figure of each side is the median of its repetitions. Steps/s is the run's
own (summary.json: from /piano/start to the last record, start-up apart). CPU seconds of every
process (utime + stime from /proc, start-up included) are sampled until the run exits.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from benchlib import cpu_seconds, descendants, machine, piano, provenance, thread_cpu_seconds, write_section

SECTION = "Recording"
LIMIT = 0.20  # the budget: recording may slow the graph by at most 20%
SIDE_PROCESSES = ("piano_recorder",)  # its process holds the viz node too (recording_process.py)


def _label(pid: int) -> str:
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return "?"
    for arg in argv:
        if arg.startswith(b"__node:="):
            return arg.split(b"=", 1)[1].decode()
    return "bringup (piano)"


def _busy_loop(duty: float) -> None:
    """Burn `duty` of one core (in 10 ms slices) until killed: the side load of the control runs."""
    while True:
        started = time.perf_counter()
        while time.perf_counter() - started < 0.01 * duty:
            pass
        time.sleep(0.01 * (1.0 - duty))


def run_once(args: argparse.Namespace, composed: bool, record: bool, out: Path,
             side_load: float = 0.0, env: dict[str, str] | None = None, envs: int = 1) -> dict:
    """One run of `envs` copies of the world; `side_load` > 0: a busy loop of that share of a core runs
    beside it (no recording); `env`: the run's environment (default: this one's)."""
    shutil.rmtree(out, ignore_errors=True)
    command = [piano(), "run", args.scenario, "--episodes", str(args.episodes), "--eval-episodes", "0",
               "--max-steps", str(args.max_steps), "--seed", str(args.seed), "--no-progress", "--no-pictures",
               "-o", str(out), *(["--composed"] if composed else []),
               *(["--envs", str(envs)] if envs > 1 else []),
               *(["--record-every", "1"] if record else ["--no-record"])]
    burner = (subprocess.Popen([sys.executable, __file__, "--busy-loop", f"{side_load:.3f}"])
              if side_load > 0 else None)
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(process.stderr), daemon=True)
    reader.start()
    cpu: dict[str, float] = {}
    threads: dict[str, float] = {}  # the bringup process's threads (the graph's own, composed)
    at_start: dict[str, float] | None = None  # CPU when the bringup announced the first step
    try:
        while process.poll() is None:
            if at_start is None and any("; starting " in line for line in lines):
                at_start = dict(cpu)
            # the most each thread reached: threads that end at shutdown take their CPU with them
            for name, seconds in thread_cpu_seconds(process.pid).items():
                threads[name] = max(seconds, threads.get(name, 0.0))
            for pid in [process.pid, *descendants(process.pid)]:
                seconds = cpu_seconds(pid)
                if seconds is not None:
                    cpu[_label(pid)] = seconds
            time.sleep(0.3)
    finally:
        if burner is not None:
            burner.kill()
            burner.wait()
    reader.join(timeout=5.0)
    if process.returncode != 0:
        raise SystemExit(f"bench_recording: {' '.join(command)} failed ({process.returncode}): "
                         f"{''.join(lines)[-500:]}")
    summary = json.loads((out / "summary.json").read_text())
    bag = out / "bag"
    bag_bytes = sum(p.stat().st_size for p in bag.iterdir()) if record else 0
    during = {name: seconds - (at_start or {}).get(name, 0.0) for name, seconds in cpu.items()}
    return {"steps_per_s": summary["steps_per_s"], "steps": summary["total_steps"], "bag_bytes": bag_bytes,
            "cpu": cpu, "cpu_run": during, "threads": threads,
            "wall": summary["total_steps"] / summary["steps_per_s"]}


def _side_share(result: dict) -> float:
    """The share of a core the recorder and the viz node used during a recorded run's steps."""
    side = sum(seconds for name, seconds in result["cpu_run"].items() if name in SIDE_PROCESSES)
    return min(1.0, side / result["wall"])


def measure(args: argparse.Namespace, composed: bool, tmp: Path, envs: int = 1) -> dict:
    runs: dict[bool, list[dict]] = {False: [], True: []}
    mode = "composed" if composed else "separate"
    tmp = tmp / f"n{envs}"
    control: list[dict] = []  # without recording, a busy loop of the recorded run's side CPU beside it
    for rep in range(args.repeats):
        for record in (False, True):
            result = run_once(args, composed, record, tmp / f"{mode[0]}{rep}{int(record)}", envs=envs)
            runs[record].append(result)
            print(f"{mode} N={envs} {'with' if record else 'without'} recording: "
                  f"{result['steps_per_s']:.1f} steps/s", file=sys.stderr)
        if args.control:
            share = _side_share(runs[True][-1])
            result = run_once(args, composed, False, tmp / f"{mode[0]}{rep}b", side_load=share, envs=envs)
            result["side_load"] = share
            control.append(result)
            print(f"{mode} without recording, busy loop of {share:.0%} of a core beside it: "
                  f"{result['steps_per_s']:.1f} steps/s", file=sys.stderr)
    without = statistics.median(r["steps_per_s"] for r in runs[False])
    with_ = statistics.median(r["steps_per_s"] for r in runs[True])
    # Each repetition's recorded run against the run just before it: the machine's drift over the
    # benchmark (it can halve the steps/s here) then falls on both sides of each pair.
    paired = [1.0 - on["steps_per_s"] / off["steps_per_s"]
              for off, on in zip(runs[False], runs[True], strict=True)]
    recorded = runs[True][-1]
    return {"mode": mode, "envs": envs, "without": without, "with": with_, "paired": paired,
            "paired_slowdown": statistics.median(paired),
            "slowdown": 1.0 - with_ / without, "runs": runs, "bag_bytes": recorded["bag_bytes"],
            # per step of the batch (an observation of every copy; the bag keeps copy 0's rows)
            "bytes_per_step": recorded["bag_bytes"] / max(1, recorded["steps"] / envs + args.episodes),
            "cpu_with": recorded["cpu"], "cpu_without": runs[False][-1]["cpu"],
            "cpu_run_with": recorded["cpu_run"], "cpu_run_without": runs[False][-1]["cpu_run"],
            "control": control,
            "control_median": statistics.median(r["steps_per_s"] for r in control) if control else None}


def section(results: list[dict], args: argparse.Namespace, where: str) -> str:
    defaults = build_parser().parse_args([])
    def shown(value) -> str:
        return " ".join(map(str, value)) if isinstance(value, list) else str(value)

    flags = "".join(f" --{k.replace('_', '-')} {shown(getattr(args, k))}"
                    for k in ("scenario", "episodes", "max_steps", "repeats", "envs")
                    if getattr(args, k) != getattr(defaults, k))
    lines = [
        f"## {SECTION}",
        "",
        "Written by `bench/bench_recording.py`. Command (repository root, after `. scripts/setup.sh`):",
        "",
        f"    .venv/bin/python bench/bench_recording.py --write{flags}",
        "",
        f"What is timed: `piano run {args.scenario} --episodes {args.episodes} --eval-episodes 0 --max-steps "
        f"{args.max_steps}` (`--envs N` for N copies of the world: env-steps/s, the bag keeps copy 0, "
        "bytes per step of the batch) with `--no-record` and with `--record-every 1` (the recorder and the "
        "viz node), "
        f"alternating, {args.repeats} times each, as separate processes and `--composed` (where the "
        "recorder and the viz node still run beside the graph, in one process of their own). Steps/s: "
        "the run's own, the median "
        "of the repetitions. Slow-down: of the medians; paired: the median of each repetition's recorded "
        "run against its run without, just before it (the machine's drift during the benchmark falls on "
        f"both sides of a pair), which decides. The budget: at most {LIMIT:.0%} slower.",
        "",
        "| mode | N | without recording (steps/s) | with recording (steps/s) | slow-down | paired (each) | "
        "within 20% | bag (bytes) | bytes per step |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        def each(record: bool, r: dict = r) -> str:
            return ", ".join(f"{x['steps_per_s']:.0f}" for x in r["runs"][record])
        lines.append(
            f"| {r['mode']} | {r['envs']} | **{r['without']:.0f}** ({each(False)}) | "
            f"**{r['with']:.0f}** ({each(True)}) | "
            f"{-r['slowdown']:+.0%} | **{-r['paired_slowdown']:+.0%}** "
            f"({', '.join(f'{-x:+.0%}' for x in r['paired'])}) | "
            f"{'yes' if r['paired_slowdown'] <= LIMIT else 'no'} | {r['bag_bytes']:,} | "
            f"{r['bytes_per_step']:,.0f} |")
    if any(r["control"] for r in results):
        lines += ["", "Control: the same run without recording, with a busy loop beside it that burns the "
                  "share of a core the recorder and the viz node used during the last recorded run's steps "
                  "(it shares nothing with the graph but the machine):", "",
                  "| mode | N | busy loop (share of a core) | steps/s | "
                  "slow-down against without recording |",
                  "|---|---|---|---|---|"]
        for r in results:
            if r["control"]:
                shares = ", ".join(f"{c['side_load']:.0%}" for c in r["control"])
                each = ", ".join(f"{c['steps_per_s']:.0f}" for c in r["control"])
                lines.append(f"| {r['mode']} | {r['envs']} | {shares} | "
                             f"**{r['control_median']:.0f}** ({each}) | "
                             f"**{r['control_median'] / r['without'] - 1.0:+.0%}** |")
    lines += ["", "CPU seconds of each process in the last recorded run and the last one without: the whole "
              "run, and from the first step on (start-up excluded):", "",
              "| mode | N | process | with recording (s) | during the steps | without (s) | "
              "during the steps |",
              "|---|---|---|---|---|---|---|"]
    for r in results:
        for name in sorted(r["cpu_with"], key=lambda n: -r["cpu_with"][n]):
            without, during = r["cpu_without"].get(name), r["cpu_run_without"].get(name)
            lines.append(f"| {r['mode']} | {r['envs']} | {name} | {r['cpu_with'][name]:.1f} | "
                         f"{r['cpu_run_with'][name]:.1f} | "
                         f"{'-' if without is None else f'{without:.1f}'} | "
                         f"{'-' if during is None else f'{during:.1f}'} |")
    lines += ["", provenance(where), ""]
    return "\n".join(lines)


def add_run_arguments(parser: argparse.ArgumentParser, modes: list[str]) -> None:
    """What run_once reads of its `args` (the run timed), and the modes to time, in this order."""
    parser.add_argument("--scenario", default="mouse")
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--max-steps", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--modes", nargs="+", default=modes, choices=["separate", "composed"])


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_run_arguments(parser, ["separate", "composed"])
    parser.add_argument("--repeats", type=int, default=5, help="runs with and without recording, each")
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 64],
                        help="copies of the world (piano run --envs), one measurement each")
    parser.add_argument("--no-control", dest="control", action="store_false",
                        help="skip the control runs (a busy loop beside the graph instead of recording)")
    parser.add_argument("--write", action="store_true", help="update docs/BENCHMARKS.md")
    parser.add_argument("--busy-loop", type=float, help=argparse.SUPPRESS)  # the control's side load
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.busy_loop is not None:
        _busy_loop(args.busy_loop)
    where = machine()
    with tempfile.TemporaryDirectory(prefix="bench_recording_") as tmp:
        results = [measure(args, mode == "composed", Path(tmp), envs) for envs in args.envs
                   for mode in args.modes]
    text = section(results, args, where)
    print(text)
    if args.write:
        write_section(SECTION, text)
    return 0 if all(r["paired_slowdown"] <= LIMIT for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
