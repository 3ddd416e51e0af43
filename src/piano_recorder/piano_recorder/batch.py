"""Batch messages cut down to some of their copies, on their CDR bytes. No rclpy here.

piano_interfaces' step messages (Observation, Proposal, Direction, Command) each hold a batch of
copies of the world: a top-level `uint16[] copy` field names the copies held, and every other
sequence field after it holds the same number of values per copy, copy-major (Observation's
`ranges`: 20 per copy; Command's `push`: 4). `BatchLayout` reads where each field lies in a
serialized message without deserializing it; `Batch.select(rows)` writes the message again with only
those rows (copies) of every per-copy field, the fields before `copy` (the header, Proposal's corner,
Observation's done) byte for byte, and the scalars after it (range_max, force) unchanged.

The layout comes from the type's .msg text (schema.msg_text, through the ament index). Classic CDR
as ROS 2 (Fast DDS, Cyclone) serializes it, little or big endian: each primitive aligned to its
size (at most 8) counted from the end of the 4-byte encapsulation header; a string is a uint32
length (with the NUL) and its bytes; a sequence a uint32 count, then its elements, aligned to the
element's size only when there is one (as Fast CDR does). Bytes after the last field (a
serializer's padding) are ignored. A message that does not fit its layout raises BatchError.
"""

from __future__ import annotations

import functools
import struct
from dataclasses import dataclass

import numpy as np

from .schema import PRIMITIVE_TYPES, msg_text, split_type_name

COPY_FIELD = "copy"
_SIZES = {"bool": 1, "byte": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2, "int32": 4,
          "uint32": 4, "float32": 4, "int64": 8, "uint64": 8, "float64": 8}
_DTYPES = {"bool": "u1", "byte": "u1", "char": "u1", "int8": "i1", "uint8": "u1", "int16": "i2",
           "uint16": "u2", "int32": "i4", "uint32": "u4", "float32": "f4", "int64": "i8", "uint64": "u8",
           "float64": "f8"}
_ENDIAN = {0x00: ">", 0x01: "<"}  # CDR_BE, CDR_LE (the encapsulation's second byte)
_UINT32 = {">": struct.Struct(">I"), "<": struct.Struct("<I")}


class BatchError(ValueError):
    """A message that does not fit its type's layout; str() is the one-line reason."""


@dataclass(frozen=True, slots=True)
class Field:
    name: str
    type: str  # primitive name, "string", or the nested type "pkg/msg/Type"
    size: int  # primitive size in bytes (0 for a string or a nested type)
    array: int | None  # None: a scalar; -1: a sequence (bounded or not); n >= 0: a fixed array of n
    nested: tuple[Field, ...] = ()


def _parse_fields(type_name: str, depth: int = 0) -> tuple[Field, ...]:
    if depth > 20:
        raise BatchError(f"{type_name} nests too deeply")
    package = split_type_name(type_name)[0]
    fields = []
    for raw in msg_text(type_name).splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) < 2 or "=" in parts[1] or (len(parts) > 2 and parts[2].startswith("=")):
            continue  # a constant (TYPE NAME=VALUE)
        spelled, name = parts[0], parts[1]
        array = None
        if "[" in spelled:
            spelled, bound = spelled.split("[", 1)
            bound = bound.rstrip("]")
            array = -1 if not bound or bound.startswith("<=") else int(bound)
        base = spelled.split("<=", 1)[0]  # string<=10
        if base in ("string", "wstring"):
            if base == "wstring":
                raise BatchError(f"{type_name}.{name}: wstring is not supported")
            fields.append(Field(name, "string", 0, array))
        elif base in PRIMITIVE_TYPES:
            fields.append(Field(name, base, _SIZES[base], array))
        else:
            if "/" in base:
                nested_package, short = base.split("/")[0], base.split("/")[-1]
            else:  # a bare name is of the same package; bare Header is std_msgs' (rosidl's rule)
                nested_package, short = ("std_msgs", base) if base == "Header" else (package, base)
            full = f"{nested_package}/msg/{short}"
            fields.append(Field(name, full, 0, array, _parse_fields(full, depth + 1)))
    return tuple(fields)


def _skip_ops(fields: tuple[Field, ...]) -> list[tuple]:
    """The fields before `copy` as flat skip operations: (0, size) a primitive, (1,) a string, (2, size)
    a sequence of primitives, (3, size, n) a fixed array of them; nested messages inline; (9, field)
    for the rest (arrays of strings or of messages), walked one element at a time."""
    ops: list[tuple] = []
    for field in fields:
        if field.array is None:
            if field.size:
                ops.append((0, field.size))
            elif field.type == "string":
                ops.append((1,))
            else:
                ops += _skip_ops(field.nested)
        elif field.size:
            ops.append((2, field.size) if field.array < 0 else (3, field.size, field.array))
        else:
            ops.append((9, field))
    return ops


def _skip(ops: list[tuple], data, pos: int, u32) -> int:
    """Position after the fields of `ops` (classic CDR; alignment from the end of the 4-byte header)."""
    end = len(data)
    for op in ops:
        kind = op[0]
        if kind == 0 or kind == 3:
            size = op[1]
            rel = (pos - 4) % size
            if rel:
                pos += size - rel
            pos += size if kind == 0 else size * op[2]
        elif kind == 1 or kind == 2:
            rel = (pos - 4) & 3
            if rel:
                pos += 4 - rel
            if pos + 4 > end:
                raise BatchError("cut short: the message ends inside a length")
            count = u32.unpack_from(data, pos)[0]
            pos += 4
            if kind == 2 and count:
                size = op[1]
                rel = (pos - 4) % size
                if rel:
                    pos += size - rel
                pos += count * size
            elif kind == 1:
                pos += count
        else:
            field = op[1]
            element = Field(field.name, field.type, field.size, None, field.nested)
            if field.array < 0:
                rel = (pos - 4) & 3
                if rel:
                    pos += 4 - rel
                if pos + 4 > end:
                    raise BatchError("cut short: the message ends inside a length")
                count = u32.unpack_from(data, pos)[0]
                pos += 4
            else:
                count = field.array
            element_ops = _skip_ops((element,))
            for _ in range(count):
                pos = _skip(element_ops, data, pos, u32)
        if pos > end:
            raise BatchError("cut short: a field runs past the message's end")
    return pos


@dataclass(slots=True)
class Batch:
    """One serialized batch message, read: its copies and where each field from `copy` on lies."""

    layout: BatchLayout
    data: bytes
    order: str
    copy: np.ndarray  # (N,) int64
    spans: list[tuple[int, int, int]]  # per field from `copy` on: (position of its count or value,
    #                                    count, position of its values); only up to `upto` if read so
    next_at: int  # where the first field not read yet begins (the end once all are read)

    def __len__(self) -> int:
        return len(self.copy)

    @property
    def complete(self) -> bool:
        return len(self.spans) == len(self.layout.tail)

    def finish(self) -> Batch:
        """Read the fields not read yet (after a read with `upto`); returns self."""
        if not self.complete:
            self.layout._read_tail(self)
        return self

    def values(self, name: str) -> np.ndarray:
        """A per-copy sequence field as numpy, shape (N,) or (N, k)."""
        index = self.layout.index(name)
        if index >= len(self.spans):
            self.finish()
        field = self.layout.tail[index]
        _, count, start = self.spans[index]
        values = np.frombuffer(self.data, self.order + _DTYPES[field.type], count, start)
        per = count // len(self.copy)
        return values if per == 1 else values.reshape(len(self.copy), per)

    def select(self, rows) -> bytes:
        """The message with only these rows (indices into `copy`, ascending, at least one) of every
        per-copy field; the message itself when all rows are kept."""
        n = len(self.copy)
        rows = np.asarray(rows, dtype=np.int64)
        kept = len(rows)
        if kept == n:
            return self.data
        if not kept:
            raise ValueError("select needs at least one row")
        self.finish()
        # the rows as runs of consecutive copies [a, b): byte slices beat numpy for a few runs
        first, last = int(rows[0]), int(rows[-1])
        if last - first + 1 == kept:
            runs = [(first, last + 1)]
        else:
            breaks = np.flatnonzero(np.diff(rows) != 1) + 1
            runs = None if len(breaks) >= 8 else [
                (int(rows[a]), int(rows[b - 1]) + 1) for a, b in zip(np.r_[0, breaks], np.r_[breaks, kept],
                                                                     strict=True)]
        pack = _UINT32[self.order].pack
        data = self.data
        out = bytearray(data[:self.spans[0][0]])
        for (_, size, scalar), (_, count, start) in zip(self.layout._plan, self.spans, strict=True):
            if scalar:  # a scalar after `copy`: its bytes, aligned anew
                rel = (len(out) - 4) % size
                if rel:
                    out += bytes(size - rel)
                out += data[start:start + size]
                continue
            width = count // n * size  # bytes per copy
            rel = (len(out) - 4) & 3
            if rel:
                out += bytes(4 - rel)
            out += pack(count // n * kept)
            if not width:
                continue
            rel = (len(out) - 4) % size
            if rel:
                out += bytes(size - rel)
            if runs is not None:
                for a, b in runs:
                    out += data[start + a * width:start + b * width]
            else:
                out += np.frombuffer(data, np.uint8, count * size, start).reshape(n, width)[rows].tobytes()
        return bytes(out)


class BatchLayout:
    """Where the fields of a batch type lie; `read(data)` -> Batch. Built by `batch_layout`."""

    def __init__(self, type_name: str, fields: tuple[Field, ...]):
        names = [f.name for f in fields]
        if COPY_FIELD not in names:
            raise BatchError(f"{type_name} has no {COPY_FIELD} field")
        at = names.index(COPY_FIELD)
        copy = fields[at]
        if copy.type != "uint16" or copy.array != -1:
            raise BatchError(f"{type_name}.{COPY_FIELD} is not a uint16[]")
        self.type_name = type_name
        self.head = fields[:at]
        self.tail = fields[at:]
        for field in self.tail:
            if not field.size or field.array not in (None, -1):
                raise BatchError(f"{type_name}.{field.name}: after {COPY_FIELD}, only primitives and "
                                 "sequences of primitives can be sliced")
        self._index = {f.name: i for i, f in enumerate(self.tail)}
        self._head_ops = _skip_ops(self.head)
        self._plan = [(f.name, f.size, f.array is None) for f in self.tail]

    def index(self, name: str) -> int:
        return self._index[name]

    def has(self, name: str) -> bool:
        """True when `name` is a per-copy sequence of this type."""
        return name in self._index and self.tail[self._index[name]].array == -1

    def read(self, data: bytes, upto: str | None = None) -> Batch:
        """Read a serialized message: to the end, or only up to field `upto` (Batch.finish reads on)."""
        if len(data) < 4:
            raise BatchError("cut short: no encapsulation header")
        order = _ENDIAN.get(data[1]) if data[0] == 0 else None
        if order is None:
            raise BatchError(f"encapsulation {bytes(data[:2]).hex()} is not plain CDR")
        pos = _skip(self._head_ops, data, 4, _UINT32[order])
        batch = Batch(self, data, order, np.zeros(0, np.int64), [], pos)
        self._read_tail(batch, upto)
        return batch

    def _read_tail(self, batch: Batch, upto: str | None = None) -> None:
        data, spans, pos = batch.data, batch.spans, batch.next_at
        end = len(data)
        unpack = _UINT32[batch.order].unpack_from
        n = len(batch.copy)
        for name, size, scalar in self._plan[len(spans):]:
            if scalar:
                rel = (pos - 4) % size
                if rel:
                    pos += size - rel
                spans.append((pos, 1, pos))
                pos += size
                if pos > end:
                    raise BatchError(f"cut short: {name} runs past the message's end")
            else:
                rel = (pos - 4) & 3
                if rel:
                    pos += 4 - rel
                if pos + 4 > end:
                    raise BatchError(f"cut short: the message ends inside the length of {name}")
                count = unpack(data, pos)[0]
                start = pos + 4
                if count:
                    rel = (start - 4) % size
                    if rel:
                        start += size - rel
                if not spans:  # the copy field
                    if not count:
                        raise BatchError("copy is empty: a batch holds at least one copy")
                    if start + 2 * count > end:
                        raise BatchError(f"cut short: {name} has {count} values, more than the message holds")
                    n = count
                    batch.copy = copy = np.frombuffer(data, batch.order + "u2", n, start).astype(np.int64)
                    if n > 1 and not (copy[1:] > copy[:-1]).all():
                        raise BatchError("copy must be strictly ascending")
                elif count % n:
                    raise BatchError(f"{name} has {count} values, not a multiple of the {n} copies")
                spans.append((pos, count, start))
                pos = start + count * size
                if pos > end:
                    raise BatchError(f"cut short: {name} has {count} values, more than the message holds")
            if name == upto:
                break
        batch.next_at = pos

    def copies(self, data: bytes) -> np.ndarray:
        """Only the copies a serialized message holds."""
        return self.read(data, upto=COPY_FIELD).copy


@functools.cache
def batch_layout(type_name: str) -> BatchLayout | None:
    """The layout of a batch type (a piano_interfaces message with a `uint16[] copy`), None for any
    other type. Raises LookupError when the type's .msg is not installed."""
    package, _, _ = split_type_name(type_name)
    if package != "piano_interfaces":
        return None
    fields = _parse_fields(type_name)
    if not any(f.name == COPY_FIELD and f.array == -1 for f in fields):
        return None
    return BatchLayout(type_name, fields)
