"""Every package.xml declares what its package imports, so that rosdep would install it.

The imports of each package's Python modules (setup.py and tests aside) are read with ast, every
`import` anywhere in a module (also inside functions and try blocks: an optional import is a
dependency all the same), and each top-level module outside the standard library must be the
package itself, another ROS package declared by name, or a Python library declared by its rosdep
key (MODULE_KEYS: python3-<name>, rosdep's convention; for a library that only pip has, a rosdep rule
maps that key to pip). The requirements.txt pins are checked the same way: every library a package
imports is installed by the set-up.
"""

import ast
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DEPEND_TAGS = ("depend", "exec_depend", "build_depend", "buildtool_depend", "test_depend")

# Python libraries: the rosdep key a package.xml names, and the requirements.txt distribution.
MODULE_KEYS = {
    "numpy": ("python3-numpy", "numpy"),
    "numba": ("python3-numba", "numba"),
    "scipy": ("python3-scipy", "scipy"),
    "yaml": ("python3-yaml", "pyyaml"),
    "PIL": ("python3-pil", "pillow"),
    "matplotlib": ("python3-matplotlib", "matplotlib"),
    "tqdm": ("python3-tqdm", "tqdm"),
    "ray": ("python3-ray", "ray"),
    "mcap": ("python3-mcap", "mcap"),
    "mcap_ros2": ("python3-mcap-ros2-support", "mcap-ros2-support"),
    "ompl": ("python3-ompl", "ompl"),
    "gymnasium": ("python3-gymnasium", "gymnasium"),
    "pettingzoo": ("python3-pettingzoo", "pettingzoo"),
    "mujoco": ("python3-mujoco", "mujoco"),
    # the deep-RL extra (requirements-rl.txt), imported by piano_gym's baselines only when they train
    "torch": ("python3-torch", "torch"),
    "stable_baselines3": ("python3-stable-baselines3", "stable-baselines3"),
}
REQUIREMENTS = ("requirements.txt", "requirements-rl.txt")  # the set-up's pins, and the extra's


def package_dirs() -> list[Path]:
    dirs = [ROOT / "bringup", *sorted((ROOT / "src").iterdir()), *sorted((ROOT / "shims").iterdir())]
    return [d for d in dirs if (d / "package.xml").is_file()]


def declared(pkg_dir: Path) -> tuple[str, set[str]]:
    root = ET.parse(pkg_dir / "package.xml").getroot()
    return root.findtext("name").strip(), {e.text.strip() for tag in DEPEND_TAGS for e in root.iter(tag)}


def imported(pkg_dir: Path) -> dict[str, str]:
    """Top-level modules imported by the package's Python files -> the first file importing it."""
    found: dict[str, str] = {}
    for path in sorted(pkg_dir.rglob("*.py")):
        rel = path.relative_to(pkg_dir)
        skipped = rel.parts[0] in ("test", "build", "install") or "__pycache__" in rel.parts
        if rel.name == "setup.py" or skipped:
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                found.setdefault(name.split(".")[0], f"{pkg_dir.name}/{rel}")
    return found


def ros_packages() -> set[str]:
    """Module names that are ROS packages: ours, and the Jazzy wheels' (their share/<pkg>/package.xml)."""
    share = Path(sys.prefix) / "share"
    wheels = {p.parent.name for p in share.glob("*/package.xml")} if share.is_dir() else set()
    return wheels | {declared(d)[0] for d in package_dirs()}


def pinned() -> set[str]:
    names = set()
    for requirements in REQUIREMENTS:
        for line in (ROOT / requirements).read_text().splitlines():
            match = re.match(r"\s*([A-Za-z0-9_.\-]+)", line)
            if match and not line.lstrip().startswith(("#", "-")):
                names.add(match.group(1).lower().replace("_", "-"))
    return names


@pytest.mark.parametrize("pkg_dir", package_dirs(), ids=lambda d: d.name)
def test_package_xml_declares_every_import(pkg_dir):
    name, deps = declared(pkg_dir)
    ros = ros_packages()
    missing = []
    for module, where in sorted(imported(pkg_dir).items()):
        if module == name or module in sys.stdlib_module_names or module == "__future__":
            continue
        if module in MODULE_KEYS:
            key = MODULE_KEYS[module][0]
        elif module in ros:
            key = module
        else:
            missing.append(f"{module} ({where}): not a known ROS package or library; add it to MODULE_KEYS")
            continue
        if key not in deps:
            missing.append(f"{key} (imported as {module} in {where})")
    assert not missing, f"{pkg_dir.name}/package.xml lacks: " + "; ".join(missing)


def test_every_imported_library_is_pinned():
    pins = pinned()
    used = {module for d in package_dirs() for module in imported(d) if module in MODULE_KEYS}
    missing = sorted(MODULE_KEYS[m][1] for m in used if MODULE_KEYS[m][1] not in pins)
    assert not missing, f"{' and '.join(REQUIREMENTS)} pin none of: {', '.join(missing)}"


def test_the_check_sees_a_missing_dependency(tmp_path):
    """The test above can fail: a package importing scipy without declaring it is caught."""
    pkg = tmp_path / "demo"
    (pkg / "demo").mkdir(parents=True)
    (pkg / "package.xml").write_text("<package format='3'><name>demo</name>"
                                     "<exec_depend>python3-numpy</exec_depend></package>")
    (pkg / "demo" / "core.py").write_text("import numpy\n\ndef f():\n    from scipy import sparse\n")
    name, deps = declared(pkg)
    modules = imported(pkg)
    assert name == "demo" and set(modules) == {"numpy", "scipy"}
    assert MODULE_KEYS["scipy"][0] not in deps and MODULE_KEYS["numpy"][0] in deps
