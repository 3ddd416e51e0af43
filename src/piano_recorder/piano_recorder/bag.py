"""A rosbag2 bag folder in MCAP storage, written without rosbag2. No rclpy here.

Layout (what rosbag2's MCAP storage plugin writes in Jazzy):
    <folder>/<folder name>_0.mcap, _1.mcap ... (a new file on each split)
    <folder>/metadata.yaml                    (rosbag2_bagfile_information, version 9)
Each .mcap: profile `ros2`; one Schema per type (name `pkg/msg/Type`, encoding `ros2msg`, data the
full definition text, see schema.py); one Channel per topic (message encoding `cdr`, metadata
`offered_qos_profiles` and `topic_type_hash`); zstd chunks with message indexes; a Metadata record
`rosbag2` holding `serialized_metadata`; summary with statistics and chunk indexes.

Every write goes straight to the operating system (no user-space buffer), so a chunk that was
written survives a SIGKILL of the process; `flush()` closes the open chunk early.
"""

from __future__ import annotations

import errno
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn, Protocol

from mcap.writer import CompressionType, Writer

from . import __version__
from .metadata import BagStats, FileStats, TopicStats, dump_info, write_metadata
from .schema import message_definition, type_hash

LIBRARY = f"piano_recorder/{__version__}"
DEFAULT_CHUNK_SIZE = 1024 * 1024
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE,
                "": CompressionType.NONE}


class BagError(RuntimeError):
    """A bag could not be written or read; the message is one line, fit for a user."""


class DiskFullError(BagError):
    """ENOSPC while writing: the writer has stopped; what was written is recoverable by repair."""


class OutputStream(Protocol):
    def write(self, data: bytes) -> int: ...
    def tell(self) -> int: ...
    def flush(self) -> None: ...
    def close(self) -> None: ...


class RawFile:
    """A write-only file without user-space buffering: each write is handed to the kernel at once."""

    def __init__(self, path: str | os.PathLike, *, fsync: bool = False):
        self.name = os.fspath(path)
        self._fd = os.open(self.name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._position = 0
        self._fsync = fsync

    def write(self, data: bytes | memoryview) -> int:
        view = memoryview(data).cast("B")
        while view:
            written = os.write(self._fd, view)
            self._position += written
            view = view[written:]
        return len(data)

    def tell(self) -> int:
        return self._position

    def flush(self) -> None:
        if self._fsync and self._fd >= 0:
            os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            fd, self._fd = self._fd, -1
            os.close(fd)


class _File:
    """One open .mcap of the bag."""

    def __init__(self, path: Path, stream: OutputStream, writer: Writer, stats: FileStats):
        self.path = path
        self.stream = stream
        self.writer = writer
        self.stats = stats
        self.schema_ids: dict[str, int] = {}
        self.channel_ids: dict[str, int] = {}
        self.pending = 0  # bytes of messages since the stream last grew (an open chunk)
        self.last_position = 0


class BagWriter:
    """Writes a rosbag2 bag folder (MCAP storage).

    `write()` raises DiskFullError (one line naming the file) when the disk is full, and BagError
    after that or after close(); close() is idempotent and writes the summary and metadata.yaml.
    """

    def __init__(self, folder: str | os.PathLike, *, compression: str = "zstd",
                 chunk_size: int = DEFAULT_CHUNK_SIZE, max_bag_size: int = 0, max_bag_duration_ns: int = 0,
                 ros_distro: str = "jazzy", fsync: bool = False,
                 opener: Callable[[Path], OutputStream] | None = None):
        if compression not in _COMPRESSION:
            raise BagError(f"unknown compression {compression!r} (zstd, lz4 or none)")
        if max_bag_size < 0 or max_bag_duration_ns < 0:
            raise BagError("max_bag_size and max_bag_duration must not be negative")
        self.folder = Path(folder)
        if self.folder.exists() and (not self.folder.is_dir() or any(self.folder.iterdir())):
            raise BagError(f"output {self.folder} already exists and is not an empty folder")
        self.folder.mkdir(parents=True, exist_ok=True)
        self._compression = _COMPRESSION[compression]
        self._chunk_size = chunk_size
        self.max_bag_size = max_bag_size
        self.max_bag_duration_ns = max_bag_duration_ns
        self._opener = opener or (lambda path: RawFile(path, fsync=fsync))
        self.stats = BagStats(ros_distro=ros_distro)
        self._definitions: dict[str, str] = {}
        self._current: _File | None = None
        self._error: str | None = None
        self.closed = False

    # ---- topics -------------------------------------------------------------------------------
    def add_topic(self, name: str, type_name: str, offered_qos_profiles_yaml: str = "", *,
                  definition: str | None = None, type_description_hash: str | None = None) -> None:
        """Declare a topic; its schema text and type hash come from the installed interfaces."""
        self._check_open()
        if name in self.stats.topics:
            known = self.stats.topics[name]
            if known.type != type_name:
                raise BagError(f"topic {name} already recorded as {known.type}, not {type_name}")
            return
        topic = TopicStats(name=name, type=type_name, offered_qos_profiles=offered_qos_profiles_yaml,
                           type_description_hash=type_hash(type_name) if type_description_hash is None
                           else type_description_hash)
        self._definitions[type_name] = message_definition(type_name) if definition is None else definition
        self.stats.topics[name] = topic
        if self._current is not None:
            self._guard(lambda: self._register(self._current, topic))

    def _register(self, current: _File, topic: TopicStats) -> None:
        schema_id = current.schema_ids.get(topic.type)
        if schema_id is None:
            schema_id = current.writer.register_schema(
                name=topic.type, encoding="ros2msg", data=self._definitions[topic.type].encode("utf-8"))
            current.schema_ids[topic.type] = schema_id
        current.channel_ids[topic.name] = current.writer.register_channel(
            topic=topic.name, message_encoding=topic.serialization_format, schema_id=schema_id,
            metadata={"offered_qos_profiles": topic.offered_qos_profiles,
                      "topic_type_hash": topic.type_description_hash})

    # ---- files --------------------------------------------------------------------------------
    def _file_path(self, index: int) -> Path:
        return self.folder / f"{self.folder.name}_{index}.mcap"

    def _open_file(self) -> None:
        path = self._file_path(len(self.stats.files))
        try:
            stream = self._opener(path)
        except OSError as err:
            self._fail(path, err)
            raise
        writer = Writer(stream, chunk_size=self._chunk_size, compression=self._compression)
        stats = FileStats(path=path.name)
        self.stats.files.append(stats)
        current = _File(path, stream, writer, stats)
        self._current = current
        self._guard(lambda: writer.start(profile="ros2", library=LIBRARY))
        for topic in self.stats.topics.values():
            self._guard(lambda t=topic: self._register(current, t))
        current.last_position = stream.tell()

    def _finish_file(self) -> None:
        current = self._current
        if current is None:
            return
        serialized = dump_info(self.stats.info())
        self._guard(lambda: current.writer.add_metadata("rosbag2", {"serialized_metadata": serialized}))
        self._guard(current.writer.finish)
        self._guard(current.stream.flush)
        self._current = None
        current.stream.close()

    def _split_due(self, log_time_ns: int) -> bool:
        current = self._current
        if current is None or current.stats.message_count == 0:
            return False
        if self.max_bag_size and current.stream.tell() + current.pending >= self.max_bag_size:
            return True
        start = current.stats.start_ns
        return bool(self.max_bag_duration_ns and start is not None
                    and log_time_ns - start >= self.max_bag_duration_ns)

    # ---- messages -----------------------------------------------------------------------------
    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one serialized (CDR) message; log time = receive time, publish time = its stamp."""
        self._check_open()
        info = self.stats.topics.get(topic)
        if info is None:
            raise BagError(f"topic {topic} was not added to the bag")
        if self._current is None:
            self._open_file()
        elif self._split_due(log_time_ns):
            self._finish_file()
            self._open_file()
        current = self._current
        assert current is not None
        self._guard(lambda: current.writer.add_message(
            channel_id=current.channel_ids[topic], log_time=int(log_time_ns), data=data,
            publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
            sequence=info.message_count))
        info.message_count += 1
        current.stats.add(int(log_time_ns))
        position = current.stream.tell()
        if position != current.last_position:
            current.last_position, current.pending = position, 0
        else:
            current.pending += len(data) + 31

    def flush(self) -> None:
        """Close the open chunk now, so that it survives a crash (smaller chunks compress less)."""
        if self.closed or self._error or self._current is None:
            return
        current = self._current
        self._guard(current.writer.flush)
        current.last_position, current.pending = current.stream.tell(), 0

    def close(self) -> None:
        """Finish the open file (summary, indexes) and write metadata.yaml. Idempotent.

        After a write error only the file descriptor is closed: run repair_bag() on the folder."""
        if self.closed:
            return
        self.closed = True
        if self._error:
            if self._current is not None:
                try:
                    self._current.stream.close()
                except OSError:
                    pass
                self._current = None
            return
        if self._current is None:
            self._open_file()  # an empty bag still gets a valid file
        self._finish_file()
        try:
            write_metadata(self.folder, self.stats)
        except OSError as err:
            self._fail(self.folder / "metadata.yaml", err)

    @property
    def error(self) -> str | None:
        return self._error

    @property
    def file_paths(self) -> list[Path]:
        return [self.folder / f.path for f in self.stats.files]

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ---- errors -------------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._error:
            raise BagError(f"bag writer stopped after an error: {self._error}")
        if self.closed:
            raise BagError(f"bag {self.folder} is closed")

    def _guard(self, action: Callable[[], Any]) -> Any:
        try:
            return action()
        except OSError as err:
            path = self._current.path if self._current is not None else self.folder
            self._fail(path, err)

    def _fail(self, path: Path, err: OSError) -> NoReturn:
        if err.errno == errno.ENOSPC:
            self._error = (f"disk full writing {path}: recording stopped; what was written is "
                           f"recoverable with `bag repair {self.folder}`")
            raise DiskFullError(self._error) from err
        self._error = f"cannot write {path}: {err.strerror or err}"
        raise BagError(self._error) from err
