"""Point the Jazzy wheels' exported CMake files at this virtual environment's Python.

The rosidl wheels were built under /opt/python/cp311-cp311; their
share/*/cmake/*__rosidl_generator_pyExport.cmake files name that Python's include directory and
its numpy include directory, which do not exist here, and CMake then refuses to build any message
package against them ("Imported target ... includes non-existent path"). This rewrites those two
paths, inside the venv only, to the running interpreter's. Idempotent; run by scripts/setup.sh.
"""

from __future__ import annotations

import sys
import sysconfig
from pathlib import Path

import numpy

WHEEL_PYTHON = "/opt/python/cp311-cp311"


def replacements() -> list[tuple[str, str]]:
    wheel_numpy = f"{WHEEL_PYTHON}/lib/python3.11/site-packages/numpy/_core/include"
    return [(wheel_numpy, numpy.get_include()),
            (f"{WHEEL_PYTHON}/include/python3.11", sysconfig.get_paths()["include"])]


def fix(prefix: Path) -> int:
    """Rewrite every exported CMake file under prefix/share; returns how many changed."""
    changed = 0
    for path in sorted((prefix / "share").glob("*/cmake/*.cmake")):
        text = path.read_text()
        if WHEEL_PYTHON not in text:
            continue
        for old, new in replacements():
            text = text.replace(old, new)
        path.write_text(text)
        changed += 1
    return changed


if __name__ == "__main__":
    prefix = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(sys.prefix)
    print(f"fix_wheel_cmake: {fix(prefix)} CMake files of {prefix} now name this Python", file=sys.stderr)
