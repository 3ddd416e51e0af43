"""`piano bag info DIR`, `piano bag repair DIR` (piano_recorder's tools), and the trajectories of a
recorded bag for `piano plot BAG_DIR` (read with mcap_ros2, no ROS needed)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from .cli_common import UserError

OBSERVATION_TOPIC = "/piano/observation"


def is_bag(folder: Path) -> bool:
    """A rosbag2 bag folder (metadata.yaml or .mcap files) that is not a run's output folder."""
    from piano_recorder.cli import holds_bag

    folder = Path(folder)
    return holds_bag(folder) and not (folder / "summary.json").exists()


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


def path_key(learning: bool, episode: int, copy: int) -> str:
    """paths.npz's key of a copy's episode: `train_E` / `eval_E` for copy 0, `train_E_copyC` for copy C."""
    return f"{'train' if learning else 'eval'}_{episode}" + (f"_copy{copy}" if copy else "")


def observation_rows(folder: Path):
    """Every copy of every /piano/observation of a bag, in stamp order: (stamp ns, copy, episode,
    step, x, y, theta, learning) rows (mcap_ros2, no ROS needed)."""
    from mcap_ros2.reader import read_ros2_messages

    from piano_recorder.repair import bag_files

    rows = []
    for path in bag_files(Path(folder)):
        for item in read_ros2_messages(str(path), topics=[OBSERVATION_TOPIC]):
            m = item.ros_msg
            stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            rows += [(stamp, int(c), int(e), int(k), float(x), float(y), float(t), bool(learn))
                     for c, e, k, x, y, t, learn in zip(m.copy, m.episode, m.step, m.x, m.y, m.theta,
                                                        m.learning, strict=True)]
    rows.sort(key=lambda row: (row[0], row[1]))
    return rows


def bag_paths(folder: Path) -> dict[str, np.ndarray]:
    """Each recorded episode of each recorded copy -> its (steps + 1, 3) poses, keyed as paths.npz
    (`train_E` / `eval_E` for copy 0, `train_E_copyC` / `eval_E_copyC` for copy C)."""
    episodes: dict[tuple[int, int], list] = {}
    learning: dict[tuple[int, int], bool] = {}
    for _stamp, copy, episode, _step, x, y, theta, learn in observation_rows(folder):
        episodes.setdefault((copy, episode), []).append((x, y, theta))
        learning[copy, episode] = learn
    return {path_key(learning[key], key[1], key[0]): np.array(poses)
            for key, poses in sorted(episodes.items())}


def copy_paths(paths: dict[str, np.ndarray], copy: int) -> dict[str, np.ndarray]:
    """The paths of one copy, keyed `train_E` / `eval_E` (what trajectory_figure draws)."""
    suffix = f"_copy{copy}" if copy else ""
    return {k.removesuffix(suffix): v for k, v in paths.items()
            if (k.endswith(suffix) if copy else "_copy" not in k)}


def path_copies(paths: dict[str, np.ndarray]) -> list[int]:
    return sorted({int(k.rsplit("_copy", 1)[1]) if "_copy" in k else 0 for k in paths})


def plot_bag(folder: Path, scenario_name: str | None = None, copy: int | None = None) -> Path:
    """BAG_DIR/trajectory.png: the recorded paths of one copy (default: the smallest recorded)."""
    from piano_sim.world import WorldError, load
    from piano_training.pictures import trajectory_figure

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
        raise UserError(f"{folder}: no {OBSERVATION_TOPIC} messages in the bag")
    copies = path_copies(paths)
    if copy is None:
        copy = copies[0]
    elif copy not in copies:
        raise UserError(f"{folder}: copy {copy} is not in the bag (recorded copies: "
                        f"{', '.join(map(str, copies))})")
    return trajectory_figure(scenario, copy_paths(paths, copy), Path(folder) / "trajectory.png")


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
