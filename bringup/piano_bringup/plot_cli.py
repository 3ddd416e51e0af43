"""`piano plot RUN_DIR`: the pictures of a run (trajectory, learning curves, value map)."""

from __future__ import annotations

import argparse
from pathlib import Path

from .cli_common import UserError


def cmd_plot(args: argparse.Namespace) -> int:
    from piano_training.pictures import run_pictures

    run_dir: Path = args.run
    from .bag_cli import is_bag, plot_bag

    if is_bag(run_dir):  # a recorded bag: its trajectories
        print(plot_bag(run_dir, args.scenario, args.copy))
        return 0
    missing = [name for name in ("summary.json", "metrics.csv", "paths.npz", "tables.npz")
               if not (run_dir / name).exists()]
    if missing:
        raise UserError(f"{run_dir}: not a run folder (missing {', '.join(missing)})")
    for path in run_pictures(run_dir):
        print(path)
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    plot = sub.add_parser("plot", help="draw the pictures of a run folder")
    plot.add_argument("run", type=Path, help="a run's output folder (of piano train or piano run), or a "
                      "bag folder (piano run --record): then the recorded trajectories")
    plot.add_argument("--scenario", help="a bag's scenario, when no run folder around it tells")
    plot.add_argument("--copy", type=int, help="a bag's copy of the world to draw (default: the smallest "
                      "recorded; piano run --envs)")
    plot.set_defaults(func=cmd_plot)
