"""`piano experiment CONFIG`: run an experiment config (bringup/experiments/*.yaml) over its
seeds, against the OMPL yardstick, and write results.csv and results.md (piano_training.experiment).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from piano_training.options import argument_type

from .cli_common import UserError, positive_int

# The shipped configs: bringup/experiments/ of the checkout, installed to share/piano_bringup/experiments.
CONFIG_DIRS = ("experiments",)


def resolve_config(name: str) -> Path:
    """A path, or the name of a shipped config (paper, robustness, short_routes, smoke)."""
    path = Path(name)
    if path.exists() or path.suffix in (".yaml", ".yml"):
        return path
    roots = [Path(__file__).resolve().parents[1], Path.cwd() / "bringup"]
    if os.environ.get("PIANO_ROOT"):
        roots.insert(0, Path(os.environ["PIANO_ROOT"]) / "bringup")
    try:
        from ament_index_python.packages import get_package_share_directory

        roots.append(Path(get_package_share_directory("piano_bringup")))
    except Exception:  # noqa: BLE001 - no ament index (source tree): the checkout's folder serves
        pass
    for root in roots:
        for folder in CONFIG_DIRS:
            candidate = root / folder / f"{name}.yaml"
            if candidate.exists():
                return candidate
    return path


def cmd_experiment(args: argparse.Namespace) -> int:
    from piano_training.experiment import ExperimentError, load_config, run_experiment

    path = resolve_config(args.config)
    try:
        config = load_config(path, seeds=args.seeds, episodes=args.episodes, max_steps=args.max_steps,
                             eval_every=args.eval_every, only=args.runs)
    except ExperimentError as exc:
        raise UserError(str(exc)) from None
    output = args.output or Path("runs") / "experiments" / config["name"]
    jobs = sum(len(r["seeds"]) for r in config["runs"])
    print(f"{config['name']}: {len(config['runs'])} runs, {jobs} jobs -> {output}/", flush=True)
    try:
        run_experiment(config, output, jobs=args.jobs, engine=args.engine, address=args.address,
                       log=lambda line: print(line, flush=True))
    except ExperimentError as exc:
        raise UserError(str(exc)) from None
    print((output / "results.md").read_text())
    print(f"wrote {output}/results.csv, results.md, pictures/")
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("experiment", help="run an experiment config over seeds, write a results table")
    parser.add_argument("config", help="experiment YAML, or a shipped config name (paper, robustness, "
                                       "short_routes, smoke)")
    parser.add_argument("--jobs", "-j", type=positive_int,
                        help="jobs at a time: the CPUs of the local Ray (default 1); with --address, "
                             "at most this many in flight (default: as many as the cluster's CPUs take)")
    parser.add_argument("--address", help="join the running Ray cluster at ADDR (host:port of its head, "
                                          "`ray start --head`) instead of starting a local one")
    parser.add_argument("--engine", choices=("ray", "pool"), default="ray",
                        help="ray (default), or pool: the former pool of spawned processes, no Ray")
    parser.add_argument("--output", "-o", type=Path, help="output folder (default runs/experiments/<name>)")
    # the overrides' checks are those of the run options (piano_training.options)
    parser.add_argument("--seeds", type=argument_type("seeds"), nargs="+", help="override every run's seeds")
    parser.add_argument("--episodes", type=argument_type("episodes"),
                        help="override every run's training episodes")
    parser.add_argument("--max-steps", type=argument_type("max_steps"), help="override every run's max steps")
    parser.add_argument("--eval-every", type=argument_type("eval_every"),
                        help="override: frozen greedy evaluation every N episodes")
    parser.add_argument("--runs", nargs="+", help="only these runs of the config (and what they start from)")
    parser.set_defaults(func=cmd_experiment)
