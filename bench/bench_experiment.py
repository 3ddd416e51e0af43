"""The same small experiment on the two engines of `piano experiment`: Ray (a local Ray started by the
command, `--jobs` CPUs) against the former process pool (`--engine pool`, one spawned process per job,
`--jobs` at a time). Wall time of the whole command (Ray's start and stop included) and the
experiment's own wall time (results.md), side by side; the engines alternate, so a change in the
machine's load falls on both. --write updates the "Experiments: Ray vs process pool" section of
docs/BENCHMARKS.md.

    . scripts/setup.sh && .venv/bin/python bench/bench_experiment.py --write

Every run is in a fresh output folder (the yardstick is planned each time) and in a network namespace
whose only interface is loopback (`unshare --net --pid`, as root): Ray talks over 127.0.0.1 only, and
the pool runs under the same conditions. The tables of the two engines are compared (the columns that
do not depend on time): the same seeds must give the same results.
"""

from __future__ import annotations

import argparse
import csv
import os
import re
import secrets
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import DOC, machine, piano, provenance, write_section

HEADING = "Experiments: Ray vs process pool"
NS = ["unshare", "--net", "--pid", "--fork", "--mount-proc", "--kill-child"]
TIMED = {"wall_time_s_median", "steps_per_s_median", "wall_s_to_1_5x_ompl", "ompl_length", "ratio_to_ompl",
         "episodes_to_1_5x_ompl"}  # the yardstick has a wall-time budget; the rest is the learning


def run_once(engine: str, args: argparse.Namespace, scratch: Path) -> tuple[float, float, list[dict]]:
    """(command wall s, experiment wall s from results.md, the table without its timed columns)."""
    out = Path(tempfile.mkdtemp(prefix=f"{engine}-", dir=scratch))
    command = [piano(), "experiment", *options(args), "--engine", engine, "-o", str(out)]
    env = {**os.environ, "RAY_AUTH_TOKEN": secrets.token_hex(32), "RAY_TMPDIR": str(scratch),
           "RAY_USAGE_STATS_ENABLED": "0"}
    script = 'ip link set lo up && exec "$@"'
    started = time.perf_counter()
    result = subprocess.run([*NS, "bash", "-c", script, "bash", *command], env=env, capture_output=True,
                            text=True)
    wall = time.perf_counter() - started
    if result.returncode != 0:
        raise SystemExit(f"{engine}: exit {result.returncode}\n{result.stdout[-2000:]}\n"
                         f"{result.stderr[-2000:]}")
    found = re.search(r"experiment wall time (\d+) s", (out / "results.md").read_text())
    with open(out / "results.csv", newline="") as f:
        table = [{k: v for k, v in row.items() if k not in TIMED} for row in csv.DictReader(f)]
    return wall, float(found.group(1)) if found else float("nan"), table


def options(args: argparse.Namespace) -> list[str]:
    """The experiment's options, the same on both engines."""
    extra = ["--seeds", *args.seeds] if args.seeds else []
    extra += ["--episodes", str(args.episodes)] if args.episodes else []
    return [args.config, *extra, "--jobs", str(args.jobs)]


def section(rows: list[tuple[str, int, float, float]], same: bool, args: argparse.Namespace,
            where: str) -> str:
    lines = ["Written by `bench/bench_experiment.py`. Command (repository root, after `. scripts/setup.sh`):",
             "", f"    .venv/bin/python bench/bench_experiment.py {' '.join(sys.argv[1:])}".rstrip(), "",
             f"`piano experiment {' '.join(options(args))} --engine ENGINE`, each run in a fresh folder, "
             "in a loopback-only network namespace; the engines alternate. Command wall: from the "
             "command's start to its exit (Ray's start and stop included); experiment wall: what "
             "results.md states (from the experiment's start, the engine's included, to its table).", "",
             "| engine | run | command wall s | experiment wall s |", "|---|---|---|---|"]
    lines += [f"| {engine} | {k} | {wall:.1f} | {exp:.0f} |" for engine, k, wall, exp in rows]
    lines += ["", "| engine | command wall s, min | median | experiment wall s, min | median |",
              "|---|---|---|---|---|"]
    for engine in dict.fromkeys(r[0] for r in rows):
        walls = [r[2] for r in rows if r[0] == engine]
        exps = [r[3] for r in rows if r[0] == engine]
        lines.append(f"| {engine} | **{min(walls):.1f}** | {statistics.median(walls):.1f} | "
                     f"{min(exps):.0f} | {statistics.median(exps):.0f} |")
    load = f" Load avg {os.getloadavg()[0]:.2f} at the end: the machine is shared with other jobs."
    lines += ["", f"Same results table on both engines (columns that do not depend on time): "
                  f"{'yes' if same else 'NO'}.", "", provenance(where) + load]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="smoke", help="experiment config (default smoke)")
    parser.add_argument("--seeds", nargs="+", help="override every run's seeds")
    parser.add_argument("--episodes", type=int, help="override every run's episodes")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3, help="runs of each engine (default 3)")
    parser.add_argument("--engines", default="pool,ray")
    parser.add_argument("--write", action="store_true", help=f"update the {HEADING} section of {DOC.name}")
    args = parser.parse_args()
    if os.geteuid() != 0 or shutil.which("unshare") is None:
        raise SystemExit("needs root and unshare (Ray on loopback only, in a network namespace)")
    where = machine()
    scratch = Path(tempfile.mkdtemp(prefix="bexp"))
    rows, tables = [], {}
    try:
        for k in range(1, args.repeats + 1):
            for engine in args.engines.split(","):
                wall, exp, table = run_once(engine, args, scratch)
                tables.setdefault(engine, table)
                rows.append((engine, k, wall, exp))
                print(f"{engine:>5} run {k}: command {wall:.1f} s, experiment {exp:.0f} s", flush=True)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    same = len({repr(t) for t in tables.values()}) == 1
    text = section(rows, same, args, where)
    if args.write:
        write_section(HEADING, text)
        print(f"wrote the {HEADING} section of {Path(DOC).name}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
