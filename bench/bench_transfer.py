"""Transfer, measured: frozen tables drive the MuJoCo object through the robot driver.

    . scripts/setup.sh
    python bench/bench_transfer.py --worlds open room --agents planner paper -o runs/transfer
    python bench/bench_transfer.py --worlds room@metres room -o runs/transfer-metres   # room in metres

Per world and agent pair: train the tables with `piano train` (or take `--tables DIR/<world>-<agent>/
tables.npz` given), evaluate them frozen in the project's own simulator (`piano train --init tables.npz
--episodes 0`), then run the whole chain: `piano run WORLD --external sim --init tables.npz --episodes 0`,
the MuJoCo stand-in (piano_mujoco mujoco_node) and the robot driver (piano_driver driver_node, joined
with `-r __node:=piano_sim --params-file <run>/params.yaml`) as subprocesses, in a private
ROS_DOMAIN_ID with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST. Collects the run's summary.json and
metrics.csv, stops every process it started (SIGINT, then SIGTERM, then SIGKILL, by process group),
also on failure, and prints the table (and writes it to OUT/transfer.md and OUT/transfer.json).
`--online N` instead trains N episodes through the driver (learning on) from the given tables.

A world `NAME@metres` is the shipped world NAME in metres: the bench writes its copy (metres_copy: map
resolution, origin and every coordinate and length x 0.04, the object 1.6 x 0.8 m; a nav2 map_server map
and a scenario YAML) to OUT/worlds/NAME@metres/ and runs it like any world, with `scale` 1 in both nodes
(the scenario is already in metres; its lengths follow the object: a step of 0.16 m).

The physical parameters (MUJOCO, DRIVER; docs/mujoco.md "Driving it with piano_driver") make a unanimous
push move the centre about step_length (4 units, 0.16 m) per step: scale 0.04 m per unit for the shipped
worlds (a 1.6 x 0.8 m object) and 1 for a world in metres (the same object, the same MuJoCo world), 1 kg,
friction 0.5, damping 200 N s/m, 21 N per corner for 0.4 s of physics.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import random
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
PIANO = str(ROOT / "piano")
INSTALL = ROOT / "install"

SCALE = 0.04  # m per world unit: the 40 x 20 object is 1.6 x 0.8 m
# the MuJoCo stand-in: physics 10x faster than wall time, ticks at 200 Hz (5 ms wall, 50 ms physics)
MUJOCO = {"scale": SCALE, "damping": 200.0, "friction": 0.5, "real_time_factor": 10.0, "rate": 200.0,
          "scan_angle_min": -1.5707963267948966, "scan_angle_max": 1.5707963267948966, "scan_count": 5,
          "command_timeout": 0.5}
# the driver: 50 Hz control, pushes for 2 periods (40 ms wall = 0.4 s physics), 2 settle periods
DRIVER = {"scale": SCALE, "push_force": 21.0, "rate": 50.0, "push_periods": 2, "settle_periods": 2,
          "auto_reset": True, "sensor_timeout": 0.5}


METRES = "@metres"  # a world spec NAME@metres: the shipped world NAME scaled to metres (metres_copy)


@dataclass(frozen=True)
class World:
    """A world of the bench: its name (names the output folders), what the commands and the MuJoCo node
    load (a shipped world's name or a scenario YAML), and both nodes' `scale` (metres per world unit)."""

    name: str
    scenario: str
    scale: float


def _scaled(value: float, scale: float) -> float:
    """value x scale, rounded to 12 significant digits: the numbers a user would write (460 -> 18.4)."""
    return float(f"{value * scale:.12g}")


def metres_copy(world: str, directory: Path, scale: float = SCALE) -> Path:
    """The shipped world (or scenario YAML) `world` scaled to metres, as a nav2 map_server map (the same
    image, resolution and origin x scale) and a scenario YAML (start, goal, its half size and the object
    x scale: a 1.6 x 0.8 m object for the paper's 40 x 20; the mass and the angles kept; lengths set by the
    file x scale, the others follow the object). Written to `directory`; returns the scenario's path."""
    from piano_sim.world import resolve_scenario

    source = resolve_scenario(world)
    data = yaml.safe_load(source.read_text())
    map_source = source.parent / data["map"]
    map_data = yaml.safe_load(map_source.read_text())
    image = map_source.parent / map_data["image"]
    directory.mkdir(parents=True, exist_ok=True)
    (directory / image.name).write_bytes(image.read_bytes())
    ox, oy, yaw = map_data["origin"]
    map_data.update(image=image.name, resolution=_scaled(map_data["resolution"], scale),
                    origin=[_scaled(ox, scale), _scaled(oy, scale), yaw])
    map_name = f"{source.stem}_map.yaml"
    (directory / map_name).write_text(yaml.safe_dump(map_data, sort_keys=False))
    name = data.get("name") or source.stem
    scenario = {"name": f"{name}{METRES}",
                "description": f"The world {name} scaled x {scale:g} to metres by bench/bench_transfer.py "
                               f"(metres_copy). In the original's units: {data.get('description', '')}"
                               .strip(),
                "map": map_name}
    start = data["start"]
    scenario["start"] = {"x": _scaled(start["x"], scale), "y": _scaled(start["y"], scale),
                         "theta": float(start.get("theta", 0.0))}
    goal = data["goal"]
    scenario["goal"] = {"x": _scaled(goal["x"], scale), "y": _scaled(goal["y"], scale)}
    if "half_size" in goal:
        scenario["goal"]["half_size"] = _scaled(goal["half_size"], scale)
    obj = data.get("object") or {}
    scenario["object"] = {"length": _scaled(obj.get("length", 40.0), scale),
                          "width": _scaled(obj.get("width", 20.0), scale)}
    if "mass" in obj:
        scenario["object"]["mass"] = float(obj["mass"])
    if data.get("lengths"):
        scenario["lengths"] = {key: _scaled(value, scale) for key, value in data["lengths"].items()}
    scenario["units"] = "m"  # the pictures' axes and piano check say metres
    path = directory / f"{source.stem}.yaml"
    path.write_text(yaml.safe_dump(scenario, sort_keys=False, width=110))
    return path


def resolve_world(spec: str, out: Path) -> World:
    """A world of --worlds: NAME (a shipped world or a scenario YAML in the paper's units, both nodes'
    scale 0.04) or NAME@metres (metres_copy of it written under OUT/worlds/, scale 1)."""
    if spec.endswith(METRES):
        path = metres_copy(spec[: -len(METRES)], out / "worlds" / spec)
        return World(spec, str(path), 1.0)
    return World(spec, spec, SCALE)


def ros_args(params: dict) -> list[str]:
    out = []
    for key, value in params.items():
        text = str(value).lower() if isinstance(value, bool) else repr(value) if isinstance(value, float) \
            else str(value)
        out += ["-p", f"{key}:={text}"]
    return out


@dataclass
class Proc:
    """A child in its own process group, its output to a log file (and lines kept for parsing)."""

    name: str
    argv: list[str]
    env: dict
    log: Path
    keep_lines: bool = False
    lines: list[str] = field(default_factory=list)
    popen: subprocess.Popen | None = None

    def start(self) -> Proc:
        self.log.parent.mkdir(parents=True, exist_ok=True)
        self.popen = subprocess.Popen(self.argv, env=self.env, stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT, text=True, start_new_session=True, cwd=ROOT)
        threading.Thread(target=self._pump, daemon=True).start()
        return self

    def _pump(self) -> None:
        with open(self.log, "w") as out:
            for line in self.popen.stdout:
                out.write(line)
                out.flush()
                if self.keep_lines:
                    self.lines.append(line.rstrip("\n"))

    def running(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def stop(self, grace: float = 5.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL to the child's process group (only ours)."""
        if self.popen is None:
            return None
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.popen.poll() is not None:
                break
            try:
                os.killpg(self.popen.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.popen.wait(grace)
            except subprocess.TimeoutExpired:
                continue
        return self.popen.wait()


def exe(package: str, name: str) -> str:
    return str(INSTALL / package / "lib" / package / name)


def agent_flags(agent: str) -> list[str]:
    return ["--training-agent", "planner", "--intermediate-agent", "heading"] if agent == "planner" else []


def train(world: str, agent: str, episodes: int, seed: int, out: Path) -> Path:
    if not (out / "tables.npz").exists():
        subprocess.run([PIANO, "train", world, "--episodes", str(episodes), "--eval-episodes", "1", "--seed",
                        str(seed), "-o", str(out), "--no-progress", "--no-pictures", *agent_flags(agent)],
                       check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return out / "tables.npz"


def own_sim(world: str, agent: str, tables: Path, eval_episodes: int, max_steps: int, seed: int,
            out: Path) -> dict:
    """The same frozen tables in the project's own simulator."""
    started = time.perf_counter()
    subprocess.run([PIANO, "train", world, "--init", str(tables), "--episodes", "0", "--eval-episodes",
                    str(eval_episodes), "--max-steps", str(max_steps), "--seed", str(seed), "-o", str(out),
                    "--no-progress", "--no-pictures", *agent_flags(agent)], check=True, cwd=ROOT,
                   stdout=subprocess.DEVNULL)
    summary = json.loads((out / "summary.json").read_text())
    summary["metrics"] = metrics(out)
    summary["bench_wall_s"] = time.perf_counter() - started
    return summary


JOIN = re.compile(r"join with: (.*)$")


def parse_join(line: str) -> tuple[dict, Path]:
    """The environment and the params file of `piano run`'s join line."""
    words = shlex.split(JOIN.search(line).group(1))
    env = {}
    for w in words:
        if "=" in w and not w.startswith("-") and w.split("=", 1)[0].isupper():
            key, value = w.split("=", 1)
            env[key] = value
        else:
            break
    params = Path(words[words.index("--params-file") + 1])
    return env, params


def chain(world: str, agent: str, tables: Path | None, out: Path, episodes: int, eval_episodes: int,
          max_steps: int, seed: int, timeout: float, mujoco: dict | None = None,
          driver: dict | None = None) -> dict:
    """One `piano run --external sim` with the driver and the MuJoCo node; the run's summary (plus
    bench_wall_s, the whole chain's wall time, and metrics rows). Raises RuntimeError on failure."""
    mujoco = {**MUJOCO, **(mujoco or {})}
    driver = {**DRIVER, **(driver or {})}
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = env.get("PIANO_BENCH_DOMAIN", str(random.randint(150, 230)))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["PYTHONUNBUFFERED"] = "1"
    init = ["--init", str(tables)] if tables is not None else []  # None: the agents' initial tables
    argv = [PIANO, "run", world, "--external", "sim", *init, "--episodes", str(episodes),
            "--eval-episodes", str(eval_episodes), "--max-steps", str(max_steps), "--seed", str(seed),
            "-o", str(out), "--no-record", "--no-pictures", "--no-progress", "--step-timeout", "60",
            "--startup-timeout", "120", *agent_flags(agent)]
    run = Proc("piano run", argv, env, out / "bench_piano_run.log", keep_lines=True)
    procs = [run]
    started = time.perf_counter()
    try:
        run.start()
        join = None
        while join is None:
            if not run.running():
                raise RuntimeError(f"piano run exited ({run.popen.returncode}) before its join line: "
                                   f"{run.log}")
            join = next((line for line in run.lines if "join with:" in line), None)
            if time.perf_counter() - started > 180:
                raise RuntimeError(f"no join line from piano run within 180 s: {run.log}")
            time.sleep(0.1)
        join_env, params = parse_join(join)
        child_env = {**env, **join_env}
        mujoco_argv = [exe("piano_mujoco", "mujoco_node"), "--ros-args", "-p", f"world:={world}",
                       *ros_args(mujoco)]
        driver_argv = [exe("piano_driver", "driver_node"), "--ros-args", "-r", "__node:=piano_sim",
                       "--params-file", str(params), *ros_args(driver)]
        procs.append(Proc("mujoco", mujoco_argv, child_env, out / "bench_mujoco.log").start())
        procs.append(Proc("driver", driver_argv, child_env, out / "bench_driver.log").start())
        deadline = started + timeout
        while run.running():
            for p in procs[1:]:
                if not p.running():
                    raise RuntimeError(f"{p.name} exited ({p.popen.returncode}) during the run: {p.log}")
            if time.perf_counter() > deadline:
                raise RuntimeError(f"the chain did not finish within {timeout:g} s: {run.log}")
            time.sleep(0.2)
        wall = time.perf_counter() - started
        if run.popen.returncode != 0:
            tail = "\n".join(run.lines[-5:])
            raise RuntimeError(f"piano run exited {run.popen.returncode}: {tail}")
    finally:
        for p in reversed(procs):  # the robots' side first: they stop (zero wrench) when asked
            p.stop()
    summary = json.loads((out / "summary.json").read_text())
    summary["metrics"] = metrics(out)
    summary["bench_wall_s"] = wall
    return summary


def metrics(out: Path) -> list[dict]:
    with open(out / "metrics.csv") as f:
        return list(csv.DictReader(f))


def row(world: str, agent: str, where: str, summary: dict, wall: float, phase: str = "eval",
        digits: int = 0) -> dict:
    """One line of the table from a run's metrics.csv rows (summary["metrics"]) or its summary; path lengths
    shown with `digits` decimals (0 for the paper's units, 2 for metres), kept with one more."""
    metrics = summary.get("metrics")
    if metrics is not None:
        episodes = [m for m in metrics if m["phase"] == phase]
        reached = sum(int(m["reached"]) for m in episodes)
        lengths = [float(m["path_length"]) for m in episodes if int(m["reached"])]
        steps = [int(m["steps"]) for m in episodes]
        collisions = [int(m["collisions"]) for m in episodes]
    else:
        reached = summary["eval_reached"]
        lengths = [x for x in summary["eval_path_length"] if x == x]
        steps, collisions = summary["eval_steps"], []
    return {"world": world, "agents": agent, "where": where, "eval_episodes": len(steps),
            "reached": reached, "path_lengths": [round(x, digits + 1) for x in lengths], "steps": steps,
            "collisions": collisions, "wall_s": round(wall, 1), "digits": digits}


def table(rows: list[dict]) -> str:
    lines = ["| world | agents | where | reached | path length (reached episodes) | mean | steps per episode "
             "| wall s |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        d = r.get("digits", 0)
        mean = f"{sum(r['path_lengths']) / len(r['path_lengths']):.{d}f}" if r["path_lengths"] else "-"
        lines.append(f"| {r['world']} | {r['agents']} | {r['where']} | {r['reached']}/{r['eval_episodes']} | "
                     f"{', '.join(f'{x:.{d}f}' for x in r['path_lengths']) or '-'} | {mean} | "
                     f"{', '.join(map(str, r['steps']))} | {r['wall_s']:.0f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worlds", nargs="+", default=["open", "room"],
                    help=f"shipped worlds or scenario YAMLs in the paper's units; NAME{METRES}: NAME scaled "
                         "to metres (written to OUT/worlds/)")
    ap.add_argument("--agents", nargs="+", default=["planner", "paper"], choices=["planner", "paper"])
    ap.add_argument("--train-episodes", type=int, default=100)
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--max-steps", type=int, nargs=2, default=[600, 200], metavar=("PLANNER", "PAPER"),
                    help="steps per episode of the planner pair and of the paper's agents (both simulators)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tables", type=Path, help="folder of <world>-<agent>/tables.npz (else trained)")
    ap.add_argument("--online", type=int, default=0,
                    help="train this many episodes through the driver instead")
    ap.add_argument("--online-eval", type=int, default=1, help="evaluation episodes after --online training")
    ap.add_argument("--from-scratch", action="store_true", help="with --online: no tables, the initial ones")
    ap.add_argument("--skip-own", action="store_true", help="do not evaluate in the project's simulator")
    ap.add_argument("--timeout", type=float, default=1800.0, help="s per chain run")
    ap.add_argument("-o", "--output", type=Path, default=ROOT / "runs" / "transfer")
    args = ap.parse_args(argv)
    out = args.output.resolve()
    rows = []
    for spec in args.worlds:
        world = resolve_world(spec, out)
        digits = 2 if world.scale == 1.0 else 0  # path lengths in metres, or in the paper's units
        for agent in args.agents:
            name = f"{world.name}-{agent}"
            max_steps = args.max_steps[0] if agent == "planner" else args.max_steps[1]
            if args.online and args.from_scratch:
                tables = None
            elif args.tables:
                tables = args.tables / name / "tables.npz"
            else:
                tables = train(world.scenario, agent, args.train_episodes, args.seed, out / name / "train")
            if not args.skip_own and not args.online:
                own = own_sim(world.scenario, agent, tables, args.eval_episodes, max_steps, args.seed,
                              out / name / "own")
                rows.append(row(world.name, agent, "piano_sim", own, own["bench_wall_s"], digits=digits))
                print(table(rows[-1:]).splitlines()[-1], flush=True)
            tag = f"online{args.online}" + ("-scratch" if tables is None else "") if args.online else "mujoco"
            try:
                got = chain(world.scenario, agent, tables, out / name / tag, args.online,
                            args.online_eval if args.online else args.eval_episodes, max_steps, args.seed,
                            args.timeout, mujoco={"scale": world.scale}, driver={"scale": world.scale})
            except RuntimeError as exc:
                print(f"{name}: {exc}", file=sys.stderr, flush=True)
                rows.append({"world": world.name, "agents": agent, "where": f"MuJoCo ({tag}): FAILED {exc}",
                             "eval_episodes": args.eval_episodes, "reached": "-", "path_lengths": [],
                             "steps": [], "wall_s": 0.0})
                continue
            if args.online:
                start = "initial tables" if tables is None else "the frozen tables"
                rows.append(row(world.name, agent, f"MuJoCo via driver, training from {start}", got,
                                got["bench_wall_s"], "train", digits))
                if args.online_eval:
                    rows.append(row(world.name, agent, "MuJoCo via driver, evaluation after it", got,
                                    got["bench_wall_s"], "eval", digits))
            else:
                rows.append(row(world.name, agent, "MuJoCo via driver", got, got["bench_wall_s"],
                                digits=digits))
            print(table(rows[-1:]).splitlines()[-1], flush=True)
    text = table(rows)
    print(text)
    out.mkdir(parents=True, exist_ok=True)
    (out / "transfer.md").write_text(text + "\n")
    (out / "transfer.json").write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
