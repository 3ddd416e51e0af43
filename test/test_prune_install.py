"""scripts/prune_install.py: what colcon's copying install keeps after a source moved or went away."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("prune_install", ROOT / "scripts" / "prune_install.py")
prune_install = importlib.util.module_from_spec(spec)
spec.loader.exec_module(prune_install)


def _package(root: Path, name: str, modules: list[str]) -> None:
    (root / name).mkdir(parents=True)
    (root / name / "package.xml").write_text(f"<package><name>{name}</name></package>")
    for module in modules:
        path = root / name / name / module
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("")


def _installed(install: Path, name: str, modules: list[str]) -> Path:
    (install / name / "share" / name).mkdir(parents=True)
    (install / name / "share" / name / "package.xml").write_text(f"<package><name>{name}</name></package>")
    site = install / name / "lib" / "python3.11" / "site-packages" / name
    for module in modules:
        (site / module).parent.mkdir(parents=True, exist_ok=True)
        (site / module).write_text("")
    return site


def test_moved_modules_and_removed_packages_go_the_rest_stays(tmp_path):
    src, install = tmp_path / "src", tmp_path / "install"
    _package(src, "lib_pkg", ["__init__.py", "trainer.py", "sub/deep.py"])
    _package(src, "bringup", ["__init__.py", "cli.py"])
    (src / "msgs").mkdir()  # a CMake message package: no module folder of its own in the source
    (src / "msgs" / "package.xml").write_text("<package><name>msgs</name></package>")
    _installed(install, "lib_pkg", ["__init__.py", "trainer.py", "sub/deep.py"])
    bringup = _installed(install, "bringup", ["__init__.py", "cli.py", "trainer.py", "old/gone.py"])
    generated = _installed(install, "msgs", ["__init__.py", "msg/_thing.py"])
    _installed(install, "removed_pkg", ["__init__.py"])
    (install / "setup.bash").write_text("")

    removed = prune_install.prune(install, [src])

    assert sorted(p.relative_to(install).as_posix() for p in removed) == [
        "bringup/lib/python3.11/site-packages/bringup/old/gone.py",
        "bringup/lib/python3.11/site-packages/bringup/trainer.py",
        "removed_pkg"]
    assert (bringup / "cli.py").exists() and (generated / "msg" / "_thing.py").exists()
    lib_site = install / "lib_pkg" / "lib" / "python3.11" / "site-packages" / "lib_pkg"
    assert (lib_site / "sub" / "deep.py").exists()
    assert (install / "setup.bash").exists()
    assert prune_install.prune(install, [src]) == []
