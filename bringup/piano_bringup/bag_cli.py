"""`piano bag info DIR`, `piano bag repair DIR` (piano_recorder's tools), and the trajectories of a
recorded bag for `piano plot BAG_DIR` (read with mcap_ros2, no ROS needed)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from .cli import UserError

STEP_TOPIC = "/piano/step"


def is_bag(folder: Path) -> bool:
    """A rosbag2 bag folder (metadata.yaml or .mcap files) that is not a run's output folder."""
    folder = Path(folder)
    return folder.is_dir() and not (folder / "summary.json").exists() and (
        (folder / "metadata.yaml").exists() or any(folder.glob("*.mcap")))


def bag_scenario_name(folder: Path) -> str | None:
    """The scenario of the run a bag belongs to: the run folder around <output>/bag tells it."""
    run = Path(folder).resolve().parent
    summary = run / "summary.json"
    if summary.exists():
        data = json.loads(summary.read_text())
        return data.get("scenario_path") or data.get("scenario")
    params = run / "params.yaml"
    if params.exists():
        import yaml

        doc = yaml.safe_load(params.read_text()) or {}
        return (doc.get("/piano_sim", {}).get("ros__parameters", {}) or {}).get("scenario")
    return None


def step_records(folder: Path):
    """The /piano/step records of a bag in log-time order: (episode, step, x, y, theta, learning) rows."""
    from mcap_ros2.reader import read_ros2_messages

    from piano_contract import names
    from piano_recorder.repair import bag_files

    index = {name: i for i, name in enumerate(names.STEP_FIELDS)}
    rows = []
    for path in bag_files(Path(folder)):
        for item in read_ros2_messages(str(path), topics=[STEP_TOPIC]):
            p = item.ros_msg.position
            rows.append((int(p[index["episode"]]), int(p[index["step"]]), p[index["x"]], p[index["y"]],
                         p[index["theta"]], bool(p[index["learning"]])))
    return rows


def bag_paths(folder: Path) -> dict[str, np.ndarray]:
    """`train_E` / `eval_E` -> (steps + 1, 3) poses of each recorded episode (as paths.npz holds)."""
    episodes: dict[int, list] = {}
    learning: dict[int, bool] = {}
    for episode, _step, x, y, theta, learn in step_records(folder):
        episodes.setdefault(episode, []).append((x, y, theta))
        learning[episode] = learn
    return {f"{'train' if learning[e] else 'eval'}_{e}": np.array(poses) for e, poses in episodes.items()}


def plot_bag(folder: Path, scenario_name: str | None = None) -> Path:
    from piano_sim.world import WorldError, load

    from .pictures import trajectory_figure

    name = scenario_name or bag_scenario_name(folder)
    if not name:
        raise UserError(f"{folder}: cannot tell the bag's scenario (no summary.json or params.yaml next to "
                        "it): give --scenario")
    try:
        scenario = load(name)
    except WorldError as exc:
        raise UserError(f"scenario {name}: {exc}") from None
    paths = bag_paths(folder)
    if not paths:
        raise UserError(f"{folder}: no {STEP_TOPIC} records in the bag")
    return trajectory_figure(scenario, paths, Path(folder) / "trajectory.png")


def cmd_bag(args: argparse.Namespace) -> int:
    from piano_recorder.bag import BagError
    from piano_recorder.cli import info, repair

    try:
        print(info(args.folder) if args.bag_command == "info" else repair(args.folder))
    except (BagError, OSError, ValueError, KeyError, TypeError) as err:
        message = str(err).splitlines()[0] if str(err) else type(err).__name__
        print(f"piano bag {args.bag_command}: error: {message}", file=sys.stderr)
        return 1
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    bag = sub.add_parser("bag", help="look at or repair a recorded bag folder (docs/recording.md)")
    bag_sub = bag.add_subparsers(dest="bag_command", required=True)
    for name, text in (("info", "files, duration, topics with their types and message counts"),
                       ("repair", "rebuild the summary and metadata.yaml after a kill or a full disk")):
        command = bag_sub.add_parser(name, help=text)
        command.add_argument("folder", type=Path, help="bag folder (e.g. runs/main/bag)")
    bag.set_defaults(func=cmd_bag)
