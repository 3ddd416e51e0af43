"""`bag info DIR` and `bag repair DIR`: look at or rebuild a recorded bag folder. No rclpy."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .bag import BagError
from .metadata import METADATA_FILE, read_metadata
from .repair import bag_files, read_bag_stats, repair_bag


def _fmt_ns(ns: int) -> str:
    return f"{ns / 1e9:.3f} s"


def holds_bag(folder: Path) -> bool:
    """A folder with a metadata.yaml or an .mcap file: a bag's (rosbag2's layout)."""
    return folder.is_dir() and ((folder / METADATA_FILE).exists() or bool(bag_files(folder)))


def _check_bag_folder(folder: Path) -> None:
    """A bag's folder; else one line saying so (and where a run's bag is, for the run's output folder)."""
    if not folder.is_dir():
        raise BagError(f"{folder} is not a bag folder")
    if holds_bag(folder):
        return
    inner = folder / "bag"
    hint = f" (the run's bag is {inner})" if holds_bag(inner) else ""
    raise BagError(f"{folder} is not a bag folder: no {METADATA_FILE} and no .mcap file{hint}")


def info(folder: Path) -> str:
    _check_bag_folder(folder)
    if (folder / METADATA_FILE).exists():
        data = read_metadata(folder)
        source = METADATA_FILE
    else:
        data = read_bag_stats(folder).info()
        source = "the .mcap files (no metadata.yaml: run `bag repair`)"
    lines = [
        f"Bag:         {folder}  (from {source})",
        f"Storage:     {data.get('storage_identifier', '?')}, version {data.get('version', '?')}, "
        f"ros_distro {data.get('ros_distro', '?')}",
        f"Files:       {', '.join(data.get('relative_file_paths', []))}",
        f"Duration:    {_fmt_ns(int(data['duration']['nanoseconds']))}",
        f"Start:       {int(data['starting_time']['nanoseconds_since_epoch'])} ns",
        f"Messages:    {data['message_count']}",
        "Topics:",
    ]
    topics = data.get("topics_with_message_count", [])
    width = max((len(t["topic_metadata"]["name"]) for t in topics), default=0)
    for topic in topics:
        meta = topic["topic_metadata"]
        lines.append(f"  {meta['name']:<{width}}  {meta['type']}  {topic['message_count']} msgs  "
                     f"{meta.get('serialization_format', '')}")
    return "\n".join(lines)


def repair(folder: Path) -> str:
    _check_bag_folder(folder)
    report = repair_bag(folder)
    lines = []
    for f in report.files:
        state = "rewritten" if f.rewritten else ("removed" if not f.path.exists() else "complete, kept")
        note = f" (read stopped: {f.stopped})" if f.stopped else ""
        lines.append(f"{f.path.name}: {f.messages} messages, {state}{note}")
    lines.append(f"{folder}/{METADATA_FILE}: {report.message_count} messages on "
                 f"{len(report.stats.topics)} topics")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bag", description="Inspect or repair a recorded rosbag2 MCAP bag.")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, text in (("info", "topics, counts and duration"),
                       ("repair", "rebuild summary and metadata.yaml after a crash or a full disk")):
        command = sub.add_parser(name, help=text)
        command.add_argument("folder", type=Path, help="bag folder")
    args = parser.parse_args(argv)
    try:
        print(info(args.folder) if args.command == "info" else repair(args.folder))
    except (BagError, OSError, ValueError, KeyError, TypeError) as err:
        message = str(err).splitlines()[0] if str(err) else type(err).__name__
        print(f"bag {args.command}: error: {message}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
