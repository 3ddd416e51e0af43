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
def read(data, slots: tuple[Slot, ...]) -> Fields:
    """The fields of a serialized message (bytes); CdrError when it does not fit the layout."""
    if len(data) < 4:
        raise CdrError(f"{len(data)} bytes: too short for a CDR message")
    order = _ENDIAN.get(data[1]) if data[0] == 0 else None
    if order is None:
        raise CdrError(f"encapsulation {bytes(data[:2]).hex()} is not classic CDR")
    fields, _ = _read(data, slots, 4, order, len(data))
    return fields


def _read(data, slots, pos: int, order: str, end: int) -> tuple[Fields, int]:
    out = Fields()
    u32 = order + "I"
    for slot in slots:
        kind = slot.kind
        if kind == NESTED:
            value, pos = _read(data, slot.nested, pos, order, end)
        elif kind == SCALAR:
            size = int(slot.dtype[1])
            pos += -(pos - 4) % size
            if pos + size > end:
                raise CdrError(f"cut short in {slot.name}")
            value = struct.unpack_from(order + _STRUCT[slot.dtype], data, pos)[0]
            if slot.boolean:
                value = bool(value)
            pos += size
        else:
            if kind == ARRAY:
                count = slot.length
            else:
                pos += -(pos - 4) & 3
                if pos + 4 > end:
                    raise CdrError(f"cut short in the length of {slot.name}")
                count = struct.unpack_from(u32, data, pos)[0]
                pos += 4
            if kind == STRING:
                if count == 0 or pos + count > end:
                    raise CdrError(f"{slot.name}: a string of {count} bytes does not fit")
                value = bytes(data[pos:pos + count - 1]).decode("utf-8", "replace")
                pos += count
            else:
                size = int(slot.dtype[1])
                if count:
                    pos += -(pos - 4) % size
                if pos + count * size > end:
                    raise CdrError(f"{slot.name}: {count} values run past the message's end")
                value = np.frombuffer(data, order + slot.dtype, count, pos)
                pos += count * size
        setattr(out, slot.name, value)
    return out, pos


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
