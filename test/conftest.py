"""Unit tests import the packages from the source tree, so they see edits without a rebuild.

Tests that start node processes use the colcon install (scripts/setup.sh builds it).
"""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for package_dir in [ROOT / "bringup", *sorted((ROOT / "src").iterdir())]:
    if (package_dir / "package.xml").exists() and str(package_dir) not in sys.path:
        sys.path.insert(0, str(package_dir))
