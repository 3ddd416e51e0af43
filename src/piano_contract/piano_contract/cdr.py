"""A ROS message's serialized bytes (classic CDR, as rmw_fastrtps and rmw_cyclonedds write them) read
into numpy arrays and written from them, without rclpy's Python message objects.

Why: at a batch of 64 copies, rclpy turns a delivered Observation into a Python object of 17 fields
and our decoder then copies each into numpy (about 80 + 140 us), and a publish converts the object
back (about 100 us); a step makes 7 publishes and 16 deliveries. Nodes subscribe with `raw=True` and
publish bytes instead (docs/interfaces.md, "Middleware"); the messages on the wire are the same
typed messages, so every other reader (ros2 topic echo, a bag, Foxglove) sees no difference.

`layout(MsgClass)` reads the field list from the generated class (its SLOT_TYPES, rosidl's own
definition), once per type. `read(data, slots)` returns a tree of `Fields` (attribute access, as on
the message object: `f.header.stamp.sec`, `f.ranges`), sequences and arrays as read-only numpy views
of `data`. `write(values, slots)` serializes a mapping of the same shape, little endian.

The rules (classic CDR, XCDR1): a 4-byte encapsulation header (0x00 0x01 little endian, 0x00 0x00
big endian; then two option bytes); each primitive aligned to its size (at most 8) counted from the
end of that header; a string is a uint32 length (with its NUL) and its bytes; a sequence a uint32
count, then its elements, aligned to the element size only when there is one (as Fast CDR does).
"""

from __future__ import annotations

import importlib
import struct
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np

_DTYPES = {"boolean": "u1", "octet": "u1", "char": "u1", "uint8": "u1", "int8": "i1", "uint16": "u2",
           "int16": "i2", "uint32": "u4", "int32": "i4", "float": "f4", "uint64": "u8", "int64": "i8",
           "double": "f8"}
_STRUCT = {"u1": "B", "i1": "b", "u2": "H", "i2": "h", "u4": "I", "i4": "i", "f4": "f", "u8": "Q", "i8": "q",
           "f8": "d"}
_ENDIAN = {1: "<", 0: ">"}  # the encapsulation's second byte: CDR_LE, CDR_BE
LITTLE_ENDIAN_HEADER = b"\x00\x01\x00\x00"
SCALAR, STRING, SEQUENCE, ARRAY, NESTED = range(5)
NATIVE = "<" if sys.byteorder == "little" else ">"


class CdrError(ValueError):
    """Bytes that are not a message of the layout; str() is the one-line reason."""


@dataclass(frozen=True, slots=True)
class Slot:
    name: str
    kind: int  # SCALAR, STRING, SEQUENCE (bounded or not), ARRAY (fixed size), NESTED
    dtype: str = ""  # numpy dtype without byte order ("f8"), for SCALAR, SEQUENCE and ARRAY
    length: int = 0  # ARRAY: its size
    nested: tuple[Slot, ...] = ()
    boolean: bool = False  # a bool scalar: read as Python bool


class Fields:
    """Fields of a read message, as attributes (the message object's names)."""

    def __repr__(self) -> str:
        return f"Fields({', '.join(f'{k}={v!r}' for k, v in vars(self).items())})"


def layout(msg_class) -> tuple[Slot, ...]:
    """The slots of a generated message class, in wire order; ValueError for what this module does not
    handle (wide strings, sequences of strings or messages)."""
    from rosidl_parser.definition import (
        AbstractNestedType,
        AbstractString,
        AbstractWString,
        Array,
        BasicType,
        NamespacedType,
    )

    slots = []
    for name, slot_type in zip(msg_class.get_fields_and_field_types(), msg_class.SLOT_TYPES, strict=True):
        where = f"{msg_class.__name__}.{name}"
        if isinstance(slot_type, BasicType):
            slots.append(Slot(name, SCALAR, _dtype(slot_type.typename, where),
                              boolean=slot_type.typename == "boolean"))
        elif isinstance(slot_type, AbstractWString):
            raise ValueError(f"{where}: wstring is not supported")
        elif isinstance(slot_type, AbstractString):
            slots.append(Slot(name, STRING))
        elif isinstance(slot_type, NamespacedType):
            slots.append(Slot(name, NESTED, nested=layout(_message_class(slot_type))))
        elif isinstance(slot_type, AbstractNestedType) and isinstance(slot_type.value_type, BasicType):
            dtype = _dtype(slot_type.value_type.typename, where)
            if isinstance(slot_type, Array):
                slots.append(Slot(name, ARRAY, dtype, length=slot_type.size))
            else:
                slots.append(Slot(name, SEQUENCE, dtype))
        else:
            raise ValueError(f"{where}: arrays of strings or messages are not supported")
    return tuple(slots)


def _dtype(typename: str, where: str) -> str:
    try:
        return _DTYPES[typename]
    except KeyError:
        raise ValueError(f"{where}: type {typename} is not supported") from None


def _message_class(namespaced):
    module = importlib.import_module(".".join(namespaced.namespaces))
    return getattr(module, namespaced.name)


# -- read ------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Entry:
    """Where one field of a serialized message lies (what `walk` finds)."""

    path: str  # dotted, as on the message object: "header.stamp.sec"
    kind: int  # SCALAR, STRING, SEQUENCE or ARRAY
    dtype: str  # numpy dtype without byte order; "" for a string
    count: int  # elements; a string: its bytes, the NUL included
    offset: int  # of its first element, from the start of the data
    length_at: int = -1  # where its uint32 length lies (a string or a sequence); -1: it has none
    boolean: bool = False


def _order(data) -> str:
    if len(data) < 4:
        raise CdrError(f"{len(data)} bytes: too short for a CDR message")
    order = _ENDIAN.get(data[1]) if data[0] == 0 else None
    if order is None:
        raise CdrError(f"encapsulation {bytes(data[:2]).hex()} is not classic CDR")
    return order


def walk(data, slots: tuple[Slot, ...]) -> tuple[str, list[Entry]]:
    """(byte order, where each field lies) of a serialized message; CdrError when it does not fit."""
    order = _order(data)
    entries: list[Entry] = []
    _walk(data, slots, 4, order, len(data), "", entries)
    return order, entries


def _walk(data, slots, pos: int, order: str, end: int, prefix: str, out: list[Entry]) -> int:
    u32 = order + "I"
    for slot in slots:
        path, kind = prefix + slot.name, slot.kind
        if kind == NESTED:
            pos = _walk(data, slot.nested, pos, order, end, path + ".", out)
            continue
        if kind == SCALAR:
            size = int(slot.dtype[1])
            pos += -(pos - 4) % size
            if pos + size > end:
                raise CdrError(f"cut short in {slot.name}")
            out.append(Entry(path, SCALAR, slot.dtype, 1, pos, boolean=slot.boolean))
            pos += size
            continue
        length_at = -1
        if kind == ARRAY:
            count = slot.length
        else:
            pos += -(pos - 4) & 3
            if pos + 4 > end:
                raise CdrError(f"cut short in the length of {slot.name}")
            length_at = pos
            count = struct.unpack_from(u32, data, pos)[0]
            pos += 4
        if kind == STRING:
            if count == 0 or pos + count > end:
                raise CdrError(f"{slot.name}: a string of {count} bytes does not fit")
            out.append(Entry(path, STRING, "", count, pos, length_at))
            pos += count
            continue
        size = int(slot.dtype[1])
        if count:
            pos += -(pos - 4) % size
        if pos + count * size > end:
            raise CdrError(f"{slot.name}: {count} values run past the message's end")
        out.append(Entry(path, kind, slot.dtype, count, pos, length_at))
        pos += count * size
    return pos


def read(data, slots: tuple[Slot, ...]) -> Fields:
    """The fields of a serialized message (bytes); CdrError when it does not fit the layout."""
    order, entries = walk(data, slots)
    root = Fields()
    for entry in entries:
        *parents, name = entry.path.split(".")
        node = root
        for parent in parents:
            child = getattr(node, parent, None)
            if child is None:
                child = Fields()
                setattr(node, parent, child)
            node = child
        setattr(node, name, _value(data, entry, order))
    return root


def _value(data, entry: Entry, order: str):
    if entry.kind == STRING:
        return bytes(data[entry.offset:entry.offset + entry.count - 1]).decode("utf-8", "replace")
    if entry.kind == SCALAR:
        value = struct.unpack_from(order + _STRUCT[entry.dtype], data, entry.offset)[0]
        return bool(value) if entry.boolean else value
    return np.frombuffer(data, order + entry.dtype, entry.count, entry.offset)


class Shape:
    """One shape of a message type (every sequence and string of a given length): where each field lies,
    as a numpy structured dtype over the message's bytes, and how to tell that other bytes have it."""

    __slots__ = ("size", "dtype", "native", "counts", "strings", "_lengths", "_expected", "problem")

    def __init__(self, data, order: str, entries: list[Entry], check) -> None:
        self.size = len(data)
        # A record reads a copy of the bytes 4 bytes in (Python allocates buffers on 16-byte boundaries),
        # so that the data after the encapsulation header, from which CDR counts alignment, starts on an
        # 8-byte boundary: every field is then an aligned numpy view.
        fields = [e for e in entries if e.kind != STRING]

        def structured(prefix: str) -> np.dtype:
            return np.dtype({
                "names": [e.path for e in fields],
                "formats": [prefix + e.dtype if e.kind == SCALAR else (prefix + e.dtype, (e.count,))
                            for e in fields],
                "offsets": [e.offset + 4 for e in fields],
                "itemsize": len(data) + 4})

        self.dtype = structured(order)
        self.native = self.dtype if order == NATIVE else structured("=")  # what a record converts to
        self.counts = {e.path: e.count for e in entries}
        self.strings = {e.path: bytes(data[e.offset:e.offset + e.count - 1]).decode("utf-8", "replace")
                        for e in entries if e.kind == STRING}
        # The positions of the length words, in order: bytes whose words there hold these lengths have
        # this shape (each offset follows from the lengths before it).
        lengths = sorted((e.length_at, e.count) for e in entries if e.length_at >= 0)
        spec, end = [], 0
        for at, _ in lengths:
            spec.append(f"{at - end}xI" if at > end else "I")
            end = at + 4
        self._lengths = struct.Struct(order + "".join(spec))
        self._expected = tuple(count for _, count in lengths)
        self.problem = check(self.counts) if check else None

    def fits(self, data) -> bool:
        return self._lengths.unpack_from(data) == self._expected


class Record:
    """A message read by a Reader: `record[path]` is a field, an aligned, writable numpy view of this
    record's own copy of the bytes (an array for a sequence, a 0-d array for a scalar: int(), float()
    and bool() read it)."""

    __slots__ = ("shape", "_buffer", "_values")

    def __init__(self, shape: Shape, data) -> None:
        self.shape = shape
        self._buffer = buffer = bytearray(4) + data
        self._values = np.ndarray((), shape.dtype, buffer)

    def __getitem__(self, path: str):
        return self._values[path]


class Reader:
    """Reads the messages of one type fast when their shape repeats, as a step topic's do (the same
    copies, the same frame): the first message of a shape is walked field by field; the next ones are
    recognised by their length words (one struct call) and read through the shape's structured dtype.

    `check(counts)`, optional, judges a shape once (counts: field path -> its number of elements) and
    returns a one-line problem or None. Bytes in the other byte order than the machine's are converted as
    they are read."""

    MAX_SHAPES = 256  # a publisher sending ever new shapes must not grow the cache without bound

    def __init__(self, slots: tuple[Slot, ...], check=None) -> None:
        self.slots, self._check = slots, check
        self._shapes: dict[tuple[int, int], list[Shape]] = {}

    def read(self, data) -> Record:
        """The record of a serialized message; CdrError when the bytes do not fit the layout."""
        key = (len(data), data[1] if len(data) > 1 else -1)
        for shape in self._shapes.get(key, ()):
            if shape.fits(data):
                return self._record(shape, data)
        return self._record(self._learn(key, data), data)

    def _learn(self, key, data) -> Shape:
        order, entries = walk(data, self.slots)
        shape = Shape(data, order, entries, self._check)
        if sum(map(len, self._shapes.values())) >= self.MAX_SHAPES:
            self._shapes.clear()
        self._shapes.setdefault(key, []).append(shape)
        return shape

    @staticmethod
    def _record(shape: Shape, data) -> Record:
        record = Record(shape, data)
        if shape.native is not shape.dtype:
            record._values = record._values.astype(shape.native)
        return record


# -- write -----------------------------------------------------------------------------------------
def write(values: Any, slots: tuple[Slot, ...]) -> bytes:
    """A message serialized, little endian, from `values`: an object or mapping with an entry per slot
    (nested messages the same way; sequences and arrays as anything numpy takes). Padded to a
    multiple of 4 bytes, the padding counted in the last option byte, as Fast CDR writes it."""
    out = bytearray(LITTLE_ENDIAN_HEADER)
    _write(out, values, slots)
    pad = -(len(out) - 4) % 4
    if pad:
        out += bytes(pad)
        out[3] = pad
    return bytes(out)


def _get(values, name: str):
    return values[name] if isinstance(values, dict) else getattr(values, name)


def _write(out: bytearray, values, slots) -> None:
    for slot in slots:
        value = _get(values, slot.name)
        kind = slot.kind
        if kind == NESTED:
            _write(out, value, slot.nested)
            continue
        if kind == SCALAR:
            size = int(slot.dtype[1])
            out += bytes(-(len(out) - 4) % size)
            out += struct.pack("<" + _STRUCT[slot.dtype], value)
            continue
        if kind == STRING:
            encoded = str(value).encode("utf-8") + b"\x00"
            out += bytes(-(len(out) - 4) & 3)
            out += struct.pack("<I", len(encoded))
            out += encoded
            continue
        array = np.ascontiguousarray(value, dtype="<" + slot.dtype).ravel()
        if kind == ARRAY and len(array) != slot.length:
            raise ValueError(f"{slot.name}: {len(array)} values, the array holds {slot.length}")
        if kind == SEQUENCE:
            out += bytes(-(len(out) - 4) & 3)
            out += struct.pack("<I", len(array))
        if len(array):
            out += bytes(-(len(out) - 4) % int(slot.dtype[1]))
            out += array.tobytes()


class Frame:
    """One message of one shape (its sequences' lengths and its strings) in a reusable buffer: every
    number field a writable numpy view of it (`frame[path]`: a sequence or an array flat, a scalar
    0-d), aligned for its type, so that a kernel can write a field in place. Fill the fields, then
    `tobytes()` is the serialized message; fields not written keep their last values."""

    __slots__ = ("_buffer", "fields")

    def __init__(self, data: bytes, slots: tuple[Slot, ...]) -> None:
        order, entries = walk(data, slots)
        if order != "<":
            raise ValueError("a frame is little endian")
        # 4 bytes before the data (numpy allocates on 16-byte boundaries): CDR counts alignment from the
        # end of the 4-byte encapsulation header, so every field is then aligned in memory.
        self._buffer = np.zeros(len(data) + 4, dtype=np.uint8)
        self._buffer[4:] = np.frombuffer(data, dtype=np.uint8)
        self.fields = {e.path: self._view(e) for e in entries if e.kind != STRING}

    def _view(self, e: Entry) -> np.ndarray:
        start = e.offset + 4
        view = self._buffer[start:start + e.count * int(e.dtype[1])].view("<" + e.dtype)
        return view.reshape(()) if e.kind == SCALAR else view

    def __getitem__(self, path: str) -> np.ndarray:
        return self.fields[path]

    def tobytes(self) -> bytes:
        return self._buffer[4:].tobytes()


class Writer:
    """Writes the messages of one type fast when their shape repeats: the first message of a shape (its
    sequences' lengths and its strings) is written by `write` into a Frame; the next ones are its
    numbers written into that frame's fields.

    `values` maps each field's dotted path ("header.stamp.sec", "copy") to its value: sequences and
    arrays as anything numpy takes (flattened in C order), strings as str."""

    MAX_SHAPES = 256

    def __init__(self, slots: tuple[Slot, ...]) -> None:
        self.slots = slots
        leaves = list(_leaves(slots, ""))
        self._numbers = tuple((path, slot.kind == SCALAR) for path, slot in leaves if slot.kind != STRING)
        self._sequences = tuple(path for path, slot in leaves if slot.kind in (SEQUENCE, ARRAY))
        self._strings = tuple(path for path, slot in leaves if slot.kind == STRING)
        self._frames: dict[tuple, Frame] = {}

    def frame(self, values: dict[str, Any]) -> Frame:
        """A new frame of the message `values` holds, the caller's own: it writes only the fields that
        change from message to message."""
        return Frame(write(_nest(values), self.slots), self.slots)

    def write(self, values: dict[str, Any]) -> bytes:
        """Every number of `values` into the frame of their shape (one per shape, shared by the callers
        of this writer: each write rewrites all of them)."""
        key = tuple(np.size(values[path]) for path in self._sequences) + tuple(
            values[path] for path in self._strings)
        frame = self._frames.get(key)
        if frame is None:
            if len(self._frames) >= self.MAX_SHAPES:
                self._frames.clear()
            frame = self._frames[key] = self.frame(values)
        fields = frame.fields
        for path, scalar in self._numbers:
            if scalar:
                fields[path][()] = values[path]
            else:
                fields[path][:] = np.ravel(values[path])
        return frame.tobytes()


def _leaves(slots: tuple[Slot, ...], prefix: str):
    for slot in slots:
        if slot.kind == NESTED:
            yield from _leaves(slot.nested, prefix + slot.name + ".")
        else:
            yield prefix + slot.name, slot


def _nest(values: dict[str, Any]) -> dict:
    """{"header.stamp.sec": 1} -> {"header": {"stamp": {"sec": 1}}}, what `write` takes."""
    out: dict = {}
    for path, value in values.items():
        *parents, name = path.split(".")
        node = out
        for parent in parents:
            node = node.setdefault(parent, {})
        node[name] = value
    return out
