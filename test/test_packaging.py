"""Packaging: a clean colcon build gives every declared node executable where `ros2 run` looks.

Packages are discovered (every directory under src/ and bringup/ with a package.xml), and the
executables are read from each setup.py's console_scripts, so new packages are covered as they
appear. One colcon build per session (module fixture) of a clean copy of the sources in a
temporary directory: the working tree is not touched.
"""

import ast
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent  # the venv's bin: colcon lives next to its python
COLCON = VENV_BIN / "colcon"
IGNORE = shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "install", "log", ".pytest_cache")


def package_dirs(base: Path) -> list[Path]:
    dirs = [base / "bringup"] + sorted(p for p in (base / "src").iterdir() if p.is_dir())
    return [d for d in dirs if (d / "package.xml").is_file()]


def package_name(pkg_dir: Path) -> str:
    name = ET.parse(pkg_dir / "package.xml").getroot().findtext("name")
    assert name, f"{pkg_dir}/package.xml has no <name>"
    return name.strip()


def _string(node: ast.AST, names: dict[str, str], where: str) -> str:
    """A string literal, a module-level string variable, or a + / f-string of those."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.Name) and node.id in names:
        return names[node.id]
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
        return _string(node.left, names, where) + _string(node.right, names, where)
    if isinstance(node, ast.JoinedStr):
        return "".join(_string(v.value if isinstance(v, ast.FormattedValue) else v, names, where)
                       for v in node.values)
    raise AssertionError(f"{where}: cannot read {ast.dump(node)} as a string")


def console_scripts(setup_py: Path) -> tuple[str, list[str]]:
    """(setup name, console script names) from setup.py, read with ast (nothing is executed)."""
    tree = ast.parse(setup_py.read_text(), str(setup_py))
    names: dict[str, str] = {}
    for stmt in tree.body:
        if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1 and isinstance(stmt.targets[0], ast.Name):
            try:
                names[stmt.targets[0].id] = _string(stmt.value, names, str(setup_py))
            except AssertionError:
                pass
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
             and getattr(n.func, "id", getattr(n.func, "attr", None)) == "setup"]
    assert len(calls) == 1, f"{setup_py}: expected one setup() call"
    keywords = {k.arg: k.value for k in calls[0].keywords}
    setup_name = _string(keywords["name"], names, str(setup_py))
    scripts: list[str] = []
    entry_points = keywords.get("entry_points")
    if entry_points is not None:
        assert isinstance(entry_points, ast.Dict), f"{setup_py}: entry_points is not a dict literal"
        for key, value in zip(entry_points.keys, entry_points.values, strict=True):
            if key is not None and _string(key, names, str(setup_py)) == "console_scripts":
                assert isinstance(value, ast.List | ast.Tuple), f"{setup_py}: console_scripts not a list"
                for item in value.elts:
                    spec = _string(item, names, str(setup_py))
                    exe, sep, target = spec.partition("=")
                    assert sep and ":" in target, f"{setup_py}: bad console script {spec!r}"
                    scripts.append(exe.strip())
    return setup_name, scripts


def env_with_venv() -> dict[str, str]:
    """As scripts/setup.sh builds: the venv's colcon, and CMake finding ament_cmake and rosidl in the venv."""
    env = dict(os.environ)
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    venv = str(VENV_BIN.parent)
    for key in ("CMAKE_PREFIX_PATH", "AMENT_PREFIX_PATH"):
        env[key] = os.pathsep.join(p for p in (venv, env.get(key, "")) if p)
    return env


def is_interface_package(pkg_dir: Path) -> bool:
    """An ament_cmake package of messages (rosidl), which has no setup.py and no executables."""
    return (pkg_dir / "CMakeLists.txt").is_file() and any((pkg_dir / "msg").glob("*.msg"))


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """A clean copy of src/ and bringup/, built once with colcon into the same temporary directory."""
    tmp = tmp_path_factory.mktemp("colcon")
    copy = tmp / "repo"
    for top in ("src", "bringup"):
        shutil.copytree(ROOT / top, copy / top, ignore=IGNORE, symlinks=True)
    packages = {}
    for pkg_dir in package_dirs(copy):
        name = package_name(pkg_dir)
        if is_interface_package(pkg_dir):
            packages[name] = (pkg_dir, [])
            continue
        setup_name, scripts = console_scripts(pkg_dir / "setup.py")
        assert setup_name == name, f"{pkg_dir}: setup.py name {setup_name!r} != package.xml {name!r}"
        packages[name] = (pkg_dir, scripts)
    result = subprocess.run(
        [str(COLCON), "--log-base", str(tmp / "log"), "build",
         "--base-paths", str(copy / "src"), str(copy / "bringup"),
         "--build-base", str(tmp / "build"), "--install-base", str(tmp / "install")],
        cwd=tmp, env=env_with_venv(), capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, f"colcon build failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    return {"tmp": tmp, "copy": copy, "install": tmp / "install", "packages": packages, "log": result.stdout}


def test_packages_discovered(workspace):
    names = set(workspace["packages"])
    # the packages of the design card are there (more may be added at any time)
    assert {"piano_sim", "learning_agents", "training_agent", "intermediate_agent"} <= names
    # the parser reads what setup.py declares (a sanity check of the ast reading, not the list)
    assert "sim_node" in workspace["packages"]["piano_sim"][1]
    # every package has an executable but the message package and the libraries (piano_training)
    libraries = {"piano_training"}
    assert not any(workspace["packages"][name][1] for name in libraries & names)
    assert sum(len(s) for _, s in workspace["packages"].values()) >= len(names - libraries) - 1


def test_console_script_parser_reads_variables_and_fstrings(tmp_path):
    setup_py = tmp_path / "setup.py"
    setup_py.write_text("from setuptools import setup\npackage_name = 'demo'\n"
                        "setup(name=package_name, entry_points={'console_scripts': [\n"
                        "    'a_node = demo.a:main', f'{package_name}_b = ' + package_name + '.b:main']})\n")
    assert console_scripts(setup_py) == ("demo", ["a_node", "demo_b"])


def test_colcon_lists_every_package_with_its_build_type(workspace):
    copy = workspace["copy"]
    result = subprocess.run([str(COLCON), "--log-base", os.devnull, "list",
                             "--base-paths", str(copy / "src"), str(copy / "bringup")],
                            env=env_with_venv(), capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    listed = {}
    for line in result.stdout.splitlines():
        parts = line.split("\t")
        assert len(parts) == 3, f"unexpected colcon list line {line!r}"
        listed[parts[0]] = (Path(parts[1]), parts[2])
    assert set(listed) == set(workspace["packages"])
    for name, (pkg_dir, _) in workspace["packages"].items():
        path, kind = listed[name]
        expected = "(ros.ament_cmake)" if is_interface_package(pkg_dir) else "(ros.ament_python)"
        assert kind == expected, f"{name} is {kind}: package.xml not parsed as {expected}"
        assert path.resolve() == pkg_dir.resolve()


def test_the_interface_package_installs_its_messages(workspace):
    """piano_interfaces: every .msg installed where `ros2 interface show` finds it, and its Python module
    importable from the install (the type each node publishes)."""
    install = workspace["install"] / "piano_interfaces"
    sources = sorted(p.name for p in (workspace["copy"] / "src" / "piano_interfaces" / "msg").glob("*.msg"))
    assert sources == ["Command.msg", "Direction.msg", "EpisodeStats.msg", "Observation.msg", "Proposal.msg"]
    for name in sources:
        installed = install / "share" / "piano_interfaces" / "msg" / name
        source = workspace["copy"] / "src" / "piano_interfaces" / "msg" / name
        assert installed.read_text() == source.read_text()
    site = next(install.glob("lib/python3*/site-packages"))
    code = ("import piano_interfaces.msg as m; o = m.Observation(); o.copy = [0, 1]; "
            "print(sorted(t for t in dir(m) if not t.startswith('_')))")
    env = {**env_with_venv(), "PYTHONPATH": f"{site}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
           "LD_LIBRARY_PATH": f"{install / 'lib'}{os.pathsep}{os.environ.get('LD_LIBRARY_PATH', '')}"}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == str(["Command", "Direction", "EpisodeStats", "Observation", "Proposal"])


def test_every_console_script_installed_in_lib_pkg(workspace):
    install = workspace["install"]
    missing = []
    for name, (_, scripts) in workspace["packages"].items():
        prefix = install / name
        assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / name).is_file(), \
            f"{name}: no ament index marker"
        assert (prefix / "share" / name / "package.xml").is_file(), f"{name}: package.xml not installed"
        for exe in scripts:
            path = prefix / "lib" / name / exe
            if not (path.is_file() and os.access(path, os.X_OK)):
                missing.append(str(path.relative_to(install)))
            else:
                assert path.read_text().startswith("#!"), f"{path}: not a script"
    assert not missing, f"console scripts not installed as executables: {missing}"


def test_executables_resolve_through_ament_index_like_ros2_run(workspace, monkeypatch):
    from ament_index_python.packages import get_package_prefix

    install = workspace["install"]
    packages = workspace["packages"]
    monkeypatch.setenv("AMENT_PREFIX_PATH", os.pathsep.join(str(install / name) for name in sorted(packages)))
    for name, (_, scripts) in packages.items():
        prefix = Path(get_package_prefix(name))
        assert prefix == install / name
        for exe in scripts:
            path = prefix / "lib" / name / exe
            assert path.is_file() and os.access(path, os.X_OK), f"ros2 run {name} {exe}: {path} missing"
