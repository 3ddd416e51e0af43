"""Soak of the node graph: a long `piano run` (separate processes), every process's RSS sampled.

  python bench/bench_soak.py [--scenario mouse] [--episodes 1000] [--max-steps 200] [--every 10]
                             [--output runs/soak] [--json runs/soak/soak.json]

Starts `piano run` (no recording, no pictures), finds its node processes, samples VmRSS from
/proc/<pid>/status of the bringup and of every node every `--every` seconds, and at the end checks
that no step was lost: the simulator's "run done: N episodes, K observations" equals the records
the bringup saw (sum of the episodes' steps + one reset record per episode). Prints a table of RSS
(first sample after the first minute, last, max, growth per hour by a least-squares line over the
samples after the first minute) and writes it all to --json. Needs `. scripts/setup.sh`.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

from benchlib import ROOT, descendants


def rss_kib(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def node_name(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            args = f.read().decode(errors="replace").split("\0")
    except OSError:
        return str(pid)
    for a in args:
        if a.startswith("__node:="):
            return a.split(":=", 1)[1]
    return str(pid)


def slope_per_hour(samples: list[tuple[float, int]]) -> float:
    if len(samples) < 3:
        return float("nan")
    n = len(samples)
    mt = sum(t for t, _ in samples) / n
    mv = sum(v for _, v in samples) / n
    var = sum((t - mt) ** 2 for t, _ in samples)
    if var == 0:
        return float("nan")
    return sum((t - mt) * (v - mv) for t, v in samples) / var * 3600.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="mouse")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--max-steps", type=int, default=200)
    parser.add_argument("--every", type=float, default=10.0, help="seconds between RSS samples")
    parser.add_argument("--output", type=Path, default=ROOT / "runs" / "soak")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    out = args.output
    command = [str(ROOT / "piano"), "run", args.scenario, "--episodes", str(args.episodes), "--max-steps",
               str(args.max_steps), "--eval-episodes", "1", "--no-progress", "--no-pictures", "-o", str(out)]
    help_text = subprocess.run([str(ROOT / "piano"), "run", "--help"], capture_output=True, text=True).stdout
    if "--no-record" in help_text:
        command.append("--no-record")
    out.mkdir(parents=True, exist_ok=True)
    err_path = out / "soak_stderr.txt"
    started = time.monotonic()
    with open(err_path, "w") as err:
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=err, text=True)
    series: dict[str, list[tuple[float, int]]] = {}
    pids: dict[int, str] = {process.pid: "piano run (bringup)"}
    while process.poll() is None:
        for kid in descendants(process.pid, recursive=False):  # the bringup's node processes
            pids.setdefault(kid, node_name(kid))
        now = time.monotonic() - started
        for pid, name in pids.items():
            value = rss_kib(pid)
            if value is not None:
                series.setdefault(name, []).append((round(now, 1), value))
        try:
            process.wait(timeout=args.every)
        except subprocess.TimeoutExpired:
            pass
    wall = time.monotonic() - started
    stdout = process.stdout.read() if process.stdout else ""
    errors = err_path.read_text()
    with open(out / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    steps = sum(int(r["steps"]) for r in rows)
    records_expected = steps + len(rows)
    sim_log = (out / "logs" / "piano_sim.log").read_text()
    m = re.search(r"run done: (\d+) episodes, (\d+) observations", sim_log)
    observations = int(m.group(2)) if m else None
    table = {}
    for name, samples in series.items():
        settled = [s for s in samples if s[0] >= 60.0] or samples
        table[name] = {"first_kib": settled[0][1], "last_kib": samples[-1][1],
                       "max_kib": max(v for _, v in samples), "samples": len(samples),
                       "growth_kib_per_h": round(slope_per_hour(settled), 1)}
    result = {"command": " ".join(command), "returncode": process.returncode, "wall_s": round(wall, 1),
              "episodes": len(rows), "steps": steps, "steps_per_s": round(steps / wall, 1),
              "sim_observations": observations, "records_expected": records_expected,
              "no_lost_steps": observations == records_expected, "machine": platform.node(),
              "cpus": os.cpu_count(), "date": time.strftime("%Y-%m-%d %H:%M"), "rss": table,
              "series": series, "stdout": stdout.strip()[-500:], "stderr_tail": errors.strip()[-500:]}
    (args.json or out / "soak.json").write_text(json.dumps(result, indent=1) + "\n")
    print(f"{result['command']}\nexit {process.returncode}; {len(rows)} episodes, {steps} steps in "
          f"{wall:.0f} s "
          f"({result['steps_per_s']} steps/s); sim observations {observations}, records expected "
          f"{records_expected}: {'no lost steps' if result['no_lost_steps'] else 'MISMATCH'}")
    print(f"{'process':<22} {'RSS@1min MiB':>12} {'last MiB':>9} {'max MiB':>8} {'growth MiB/h':>13}")
    for name, row in sorted(table.items()):
        print(f"{name:<22} {row['first_kib'] / 1024:>12.1f} {row['last_kib'] / 1024:>9.1f} "
              f"{row['max_kib'] / 1024:>8.1f} {row['growth_kib_per_h'] / 1024:>13.2f}")
    return 0 if process.returncode == 0 and result["no_lost_steps"] else 1


if __name__ == "__main__":
    sys.exit(main())
