"""Rebuilding a bag folder whose recorder was killed (SIGKILL, power cut) or ran out of disk.

Each .mcap is read record by record from the start; reading stops at the first record that is
cut short or corrupt (chunks are decompressed whole, so a chunk is kept entirely or not at all).
A file that already ends with a footer and summary is kept as it is; any other file is rewritten
(temporary file, fsync, rename) with everything read, plus summary and indexes. metadata.yaml is
rebuilt from the channels, schemas and messages found. No rclpy here.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from .bag import LIBRARY, BagError, RawFile
from .metadata import BagStats, FileStats, TopicStats, dump_info, write_metadata

_INDEX = re.compile(r"_(\d+)\.mcap$")


@dataclass
class FileReport:
    path: Path
    messages: int = 0
    complete: bool = False
    rewritten: bool = False
    stopped: str = ""  # why reading stopped early, "" when the file was whole


@dataclass
class RepairReport:
    folder: Path
    files: list[FileReport] = field(default_factory=list)
    stats: BagStats = field(default_factory=BagStats)

    @property
    def message_count(self) -> int:
        return self.stats.message_count


def bag_files(folder: Path) -> list[Path]:
    """The .mcap files of a bag folder in split order (<name>_0.mcap, _1 ...)."""
    files = [p for p in folder.iterdir() if p.suffix == ".mcap" and p.is_file()]

    def key(path: Path) -> tuple[int, str]:
        match = _INDEX.search(path.name)
        return (int(match.group(1)) if match else 1 << 30, path.name)

    return sorted(files, key=key)


def _scan(path: Path, file_stats: FileStats, stats: BagStats, on_record=None) -> FileReport:
    """Read every intact record of `path`, add its channels and messages to `stats`."""
    report = FileReport(path=path)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    seen_footer = False
    with open(path, "rb") as stream:
        try:
            for record in StreamReader(stream, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                    schema = schemas.get(record.schema_id)
                    if record.topic not in stats.topics and schema is not None:
                        stats.topics[record.topic] = TopicStats(
                            name=record.topic, type=schema.name,
                            offered_qos_profiles=record.metadata.get("offered_qos_profiles", ""),
                            type_description_hash=record.metadata.get("topic_type_hash", ""),
                            serialization_format=record.message_encoding)
                elif isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if channel is None or channel.topic not in stats.topics:
                        continue
                    stats.topics[channel.topic].message_count += 1
                    file_stats.add(record.log_time)
                    report.messages += 1
                elif isinstance(record, Footer):
                    seen_footer = True
                if on_record is not None:
                    on_record(record, schemas, channels)
        except Exception as err:  # noqa: BLE001 - any unreadable tail ends the scan
            report.stopped = f"{type(err).__name__}: {err}".splitlines()[0][:200]
    report.complete = seen_footer and not report.stopped
    return report


def _rewrite(path: Path, chunk_size: int, serialized_metadata: str) -> None:
    """Copy the readable records of `path` into a new complete .mcap, then replace `path`."""
    tmp = path.with_name(path.name + ".repair.tmp")
    if tmp.exists():
        tmp.unlink()
    out = RawFile(tmp, fsync=True)
    writer = Writer(out, chunk_size=chunk_size, compression=CompressionType.ZSTD)
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    started = False

    def copy(record, schemas, channels) -> None:
        nonlocal started
        if isinstance(record, Header):
            writer.start(profile=record.profile or "ros2", library=record.library or LIBRARY)
            started = True
            return
        if not started:
            writer.start(profile="ros2", library=LIBRARY)
            started = True
        if isinstance(record, Schema) and record.id not in schema_map:
            schema_map[record.id] = writer.register_schema(record.name, record.encoding, record.data)
        elif isinstance(record, Channel) and record.id not in channel_map:
            channel_map[record.id] = writer.register_channel(
                record.topic, record.message_encoding, schema_map.get(record.schema_id, 0),
                dict(record.metadata))
        elif isinstance(record, Message) and record.channel_id in channel_map:
            writer.add_message(channel_map[record.channel_id], record.log_time, record.data,
                               record.publish_time, record.sequence)
        elif isinstance(record, Metadata) and record.name != "rosbag2":
            writer.add_metadata(record.name, dict(record.metadata))

    try:
        _scan(path, FileStats(path=path.name), BagStats(), on_record=copy)
        if not started:
            writer.start(profile="ros2", library=LIBRARY)
        writer.add_metadata("rosbag2", {"serialized_metadata": serialized_metadata})
        writer.finish()
        out.flush()
    finally:
        out.close()
    os.replace(tmp, path)


def repair_bag(folder: str | os.PathLike, *, chunk_size: int = 1024 * 1024,
               ros_distro: str = "jazzy") -> RepairReport:
    """Make a bag folder whole again: every .mcap complete with summary, metadata.yaml rebuilt."""
    folder = Path(folder)
    if not folder.is_dir():
        raise BagError(f"{folder} is not a bag folder")
    files = bag_files(folder)
    if not files:
        raise BagError(f"{folder} holds no .mcap file")
    report = RepairReport(folder=folder, stats=BagStats(ros_distro=ros_distro))
    for path in files:
        if path.stat().st_size < 8:  # not even the magic: nothing to keep
            report.files.append(FileReport(path=path, stopped="empty file"))
            path.unlink()
            continue
        file_stats = FileStats(path=path.name)
        report.files.append(_scan(path, file_stats, report.stats))
        report.stats.files.append(file_stats)
    if not report.stats.files:
        raise BagError(f"{folder}: no readable .mcap file")
    serialized = dump_info(report.stats.info())
    for file_report in report.files:
        if file_report.path.exists() and not file_report.complete:
            _rewrite(file_report.path, chunk_size, serialized)
            file_report.rewritten = True
    write_metadata(folder, report.stats)
    return report


def read_bag_stats(folder: str | os.PathLike) -> BagStats:
    """Counts and topics of a bag folder by reading its files (without changing anything)."""
    folder = Path(folder)
    stats = BagStats()
    for path in bag_files(folder):
        file_stats = FileStats(path=path.name)
        _scan(path, file_stats, stats)
        stats.files.append(file_stats)
    return stats


__all__ = ["FileReport", "RepairReport", "bag_files", "dump_info", "read_bag_stats", "repair_bag"]
