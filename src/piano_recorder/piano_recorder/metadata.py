"""metadata.yaml of a rosbag2 bag folder (`rosbag2_bagfile_information`, version 9 as in Jazzy)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .qos import load_profiles

METADATA_VERSION = 9
METADATA_FILE = "metadata.yaml"


@dataclass
class TopicStats:
    name: str
    type: str
    offered_qos_profiles: str = ""  # the YAML string of the MCAP channel
    type_description_hash: str = ""
    serialization_format: str = "cdr"
    message_count: int = 0


@dataclass
class FileStats:
    path: str  # relative to the bag folder
    message_count: int = 0
    start_ns: int | None = None
    end_ns: int | None = None

    def add(self, log_time_ns: int) -> None:
        self.message_count += 1
        if self.start_ns is None or log_time_ns < self.start_ns:
            self.start_ns = log_time_ns
        if self.end_ns is None or log_time_ns > self.end_ns:
            self.end_ns = log_time_ns

    @property
    def duration_ns(self) -> int:
        if self.start_ns is None or self.end_ns is None:
            return 0
        return self.end_ns - self.start_ns


@dataclass
class BagStats:
    files: list[FileStats] = field(default_factory=list)
    topics: dict[str, TopicStats] = field(default_factory=dict)
    custom_data: dict[str, str] = field(default_factory=dict)
    ros_distro: str = "jazzy"

    @property
    def message_count(self) -> int:
        return sum(f.message_count for f in self.files)

    @property
    def start_ns(self) -> int:
        starts = [f.start_ns for f in self.files if f.start_ns is not None]
        return min(starts) if starts else 0

    @property
    def end_ns(self) -> int:
        ends = [f.end_ns for f in self.files if f.end_ns is not None]
        return max(ends) if ends else 0

    def info(self) -> dict[str, Any]:
        """The mapping under `rosbag2_bagfile_information`, keys in rosbag2's order."""
        start = self.start_ns
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": max(0, self.end_ns - start)},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self.message_count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.type,
                        "serialization_format": t.serialization_format,
                        "offered_qos_profiles": load_profiles(t.offered_qos_profiles),
                        "type_description_hash": t.type_description_hash,
                    },
                    "message_count": t.message_count,
                }
                for t in self.topics.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [f.path for f in self.files],
            "files": [
                {
                    "path": f.path,
                    "starting_time": {"nanoseconds_since_epoch": f.start_ns or 0},
                    "duration": {"nanoseconds": f.duration_ns},
                    "message_count": f.message_count,
                }
                for f in self.files
            ],
            "custom_data": dict(self.custom_data) or None,
            "ros_distro": self.ros_distro,
        }


def dump_info(info: dict[str, Any]) -> str:
    return yaml.safe_dump(info, sort_keys=False, default_flow_style=False, width=1000)


def write_metadata(folder: str | os.PathLike, stats: BagStats) -> Path:
    """Write metadata.yaml atomically (temporary file, fsync, rename)."""
    path = Path(folder) / METADATA_FILE
    text = yaml.safe_dump({"rosbag2_bagfile_information": stats.info()}, sort_keys=False,
                          default_flow_style=False, width=1000)
    tmp = path.with_name(METADATA_FILE + ".tmp")
    with open(tmp, "w", encoding="utf-8") as stream:
        stream.write(text)
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(tmp, path)
    return path


def read_metadata(folder: str | os.PathLike) -> dict[str, Any]:
    """The `rosbag2_bagfile_information` mapping of a bag folder."""
    path = Path(folder) / METADATA_FILE
    with open(path, encoding="utf-8") as stream:
        data = yaml.safe_load(stream)
    if not isinstance(data, dict) or "rosbag2_bagfile_information" not in data:
        raise ValueError(f"{path} has no rosbag2_bagfile_information")
    return data["rosbag2_bagfile_information"]
