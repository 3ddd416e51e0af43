"""Reading a message's stamp straight from its CDR bytes, without deserializing it. No rclpy."""

from __future__ import annotations

import struct

_LE = struct.Struct("<iI")
_BE = struct.Struct(">iI")


def cdr_leading_stamp_ns(data: bytes | memoryview) -> int | None:
    """Nanoseconds of the builtin_interfaces/Time that opens a CDR payload (the stamp of a leading
    std_msgs/Header, or a leading Time such as rosgraph_msgs/Clock's), or None if unreadable.

    Layout: a 4-byte encapsulation header (0x00 0x01 little endian, 0x00 0x00 big endian; the
    XCDR2 variants 0x00 0x07 / 0x00 0x06 have no extra header for final types), then int32 sec
    and uint32 nanosec, both 4-aligned right after it.
    """
    if len(data) < 12:
        return None
    kind = data[1]
    if kind in (0x01, 0x07, 0x03, 0x09, 0x0B):
        sec, nanosec = _LE.unpack_from(data, 4)
    elif kind in (0x00, 0x06, 0x02, 0x08, 0x0A):
        sec, nanosec = _BE.unpack_from(data, 4)
    else:
        return None
    if nanosec >= 1_000_000_000:
        return None
    value = sec * 1_000_000_000 + nanosec
    return value if value >= 0 else None


def cdr_first_element_stamp_ns(data: bytes | memoryview) -> int | None:
    """Nanoseconds of the stamp that opens the first element of a CDR payload whose first field is a
    sequence of stamped messages (visualization_msgs/MarkerArray: its first Marker's header), or
    None when the sequence is empty or unreadable. Layout: the 4-byte encapsulation header, the
    uint32 count, then the first element's int32 sec and uint32 nanosec."""
    if len(data) < 16:
        return None
    kind = data[1]
    if kind in (0x01, 0x07, 0x03, 0x09, 0x0B):
        order = "<"
    elif kind in (0x00, 0x06, 0x02, 0x08, 0x0A):
        order = ">"
    else:
        return None
    if struct.unpack_from(order + "I", data, 4)[0] == 0:
        return None
    return cdr_leading_stamp_ns(bytes(data[:4]) + bytes(data[8:16]))
