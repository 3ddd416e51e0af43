"""Message definitions and type hashes as rosbag2 stores them, read from the installed interfaces.

`message_definition` builds the `ros2msg` schema text that rosbag2 (Jazzy, rosbag2_cpp's local
message definition source) writes into an MCAP Schema record:

* the root type's .msg file, unchanged (comments and blank lines kept);
* then, for each dependency not written yet, depth first, a newline, a line of 80 `=`, a line
  `MSG: <name>` and that type's .msg text, followed by its own dependencies in the same way.

The dependencies of one .msg are the field types found by rosbag2's pattern (a name made of
letters, digits, `_` and `/` at the start of a line, optionally followed by `[...]`, then
whitespace) minus the primitive types, with the package of the file prepended where the name has
no `/`. They form a sorted set, so siblings come in byte order of their names, not in order of
appearance. Names are written as they appear in the .msg files, for example
`MSG: builtin_interfaces/Time` or `MSG: visualization_msgs/Marker` (no `/msg/`); only the root is
looked up by the full `pkg/msg/Type` name and it has no delimiter of its own.

The .msg files are read through the ament index (`<share of pkg>/msg/<Type>.msg`). No rclpy here.
"""

from __future__ import annotations

import functools
import json
import re
from pathlib import Path

from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

DELIMITER = "=" * 80 + "\n"

# A field type at the start of a line: "foo_msgs/Bar" in "foo_msgs/Bar[] bar" (rosbag2's rule;
# ASCII whitespace like the C++ std::regex over bytes).
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+", re.ASCII)

PRIMITIVE_TYPES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8",
    "int16", "uint16", "int32", "uint32", "int64", "uint64", "string",
})

_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_TWO_PARTS = re.compile(rf"^({_NAME})/({_NAME})$")
_THREE_PARTS = re.compile(rf"^({_NAME})/({_NAME})/({_NAME})$")


class DefinitionNotFoundError(LookupError):
    """No .msg file for a type in the installed packages."""


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """`pkg/Type` or `pkg/msg/Type` -> (pkg, "msg", Type)."""
    match = _TWO_PARTS.match(type_name)
    if match:
        return match.group(1), "msg", match.group(2)
    match = _THREE_PARTS.match(type_name)
    if match:
        return match.group(1), match.group(2), match.group(3)
    raise ValueError(f"not a message type name: {type_name!r} (expected pkg/msg/Type)")


def _interface_file(type_name: str, suffix: str) -> Path:
    package, namespace, name = split_type_name(type_name)
    try:
        share = get_package_share_directory(package)
    except PackageNotFoundError as err:
        raise DefinitionNotFoundError(f"package {package!r} of {type_name} is not in the ament index "
                                      "(is AMENT_PREFIX_PATH set?)") from err
    return Path(share) / namespace / f"{name}{suffix}"


@functools.cache
def msg_text(type_name: str) -> str:
    """The .msg file of a type, exactly as installed."""
    path = _interface_file(type_name, ".msg")
    try:
        with open(path, encoding="utf-8", newline="") as stream:
            return stream.read()
    except FileNotFoundError as err:
        raise DefinitionNotFoundError(f"no .msg definition for {type_name} at {path}") from err


def msg_dependencies(text: str, package: str) -> list[str]:
    """Field types of one .msg text that are not primitive, sorted, without duplicates."""
    found = set()
    for match in _FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name in PRIMITIVE_TYPES:
            continue
        found.add(name if "/" in name else f"{package}/{name}")
    return sorted(found)


@functools.cache
def message_definition(type_name: str) -> str:
    """rosbag2's `ros2msg` schema text of `type_name` (for example visualization_msgs/msg/Marker)."""
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f"definition of {type_name} nests too deeply")
        text = msg_text(name)
        out = [text]
        package = split_type_name(name)[0]
        for dependency in msg_dependencies(text, package):
            if dependency in seen:
                continue
            seen.add(dependency)
            out.append("\n" + DELIMITER + f"MSG: {dependency}\n")
            out.append(append(dependency, depth - 1))
        return "".join(out)

    return append(type_name, 50)


@functools.cache
def type_hash(type_name: str) -> str:
    """The RIHS01 type description hash of a type, from the .json type description the wheels
    install next to the .msg file; "" when there is none."""
    package, namespace, name = split_type_name(type_name)
    try:
        path = _interface_file(type_name, ".json")
        with open(path, encoding="utf-8") as stream:
            description = json.load(stream)
    except (DefinitionNotFoundError, OSError, ValueError):
        return ""
    full_name = f"{package}/{namespace}/{name}"
    for entry in description.get("type_hashes", []):
        if entry.get("type_name") == full_name:
            return str(entry.get("hash_string", ""))
    return ""


@functools.cache
def leading_stamp(type_name: str) -> bool:
    """True when the first field of the type is a std_msgs/Header or a builtin_interfaces/Time
    (not an array), so that the CDR payload starts with the stamp right after the 4-byte
    encapsulation header."""
    try:
        text = msg_text(type_name)
    except (DefinitionNotFoundError, ValueError):
        return False
    package = split_type_name(type_name)[0]
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        field = line.split()
        if len(field) < 2 or "=" in line:
            continue
        return field[0] in {"std_msgs/Header", "builtin_interfaces/Time"} or (
            package == "std_msgs" and field[0] == "Header")
    return False


@functools.cache
def leading_sequence_stamp(type_name: str) -> bool:
    """True when the first field of the type is a sequence (T[] or T[<=N]) of a message type whose
    own first field is a stamp (leading_stamp): visualization_msgs/MarkerArray's Marker[] markers."""
    try:
        text = msg_text(type_name)
    except (DefinitionNotFoundError, ValueError):
        return False
    package = split_type_name(type_name)[0]
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        field = line.split()
        if len(field) < 2 or "=" in line:
            continue
        spelled = field[0]
        if not (spelled.endswith("[]") or "[<=" in spelled):
            return False
        element = spelled.split("[", 1)[0]
        if element in PRIMITIVE_TYPES or element.startswith("string"):
            return False
        element = element if "/" in element else f"{package}/{element}"
        try:
            return leading_stamp(element)
        except ValueError:
            return False
    return False
