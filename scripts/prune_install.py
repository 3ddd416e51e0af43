"""Remove from a colcon install what no source holds any more, before `colcon build` (scripts/setup.sh).

colcon installs by copying and never deletes: a module moved to another package, or a package removed
or no longer built (the tf2_msgs stand-in where a real one appears), would stay importable from
install/ and shadow what replaced it. Usage: prune_install.py INSTALL_DIR SOURCE_PATH...
"""

from __future__ import annotations

import re
import shutil
import sys
from pathlib import Path


def source_packages(paths: list[Path]) -> dict[str, Path]:
    """Package name -> its folder, for every package.xml under the paths."""
    found = {}
    for root in paths:
        for manifest in root.rglob("package.xml"):
            match = re.search(r"<name>\s*([^<\s]+)\s*</name>", manifest.read_text())
            if match:
                found[match.group(1)] = manifest.parent
    return found


def prune(install: Path, paths: list[Path]) -> list[Path]:
    """Delete stale packages and modules from install; returns what was deleted."""
    sources = source_packages(paths)
    removed = []
    for entry in sorted(install.iterdir()) if install.is_dir() else []:
        is_package = (entry / "share" / entry.name / "package.xml").is_file()
        if entry.is_dir() and is_package and entry.name not in sources:
            shutil.rmtree(entry)
            removed.append(entry)
    for name, folder in sources.items():
        module_dir = folder / name
        if not module_dir.is_dir():
            continue
        for site in (install / name / "lib").glob(f"python3*/site-packages/{name}"):
            for installed in site.rglob("*.py"):
                if not (module_dir / installed.relative_to(site)).exists():
                    installed.unlink()
                    removed.append(installed)
    return removed


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__.strip().splitlines()[-1], file=sys.stderr)
        return 2
    for path in prune(Path(argv[0]), [Path(p) for p in argv[1:]]):
        print(f"setup: removed stale {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
