"""bench/benchlib.py: rewriting one section of docs/BENCHMARKS.md, the /proc process walk, the machine.

Plain Python, no ROS; the file written is a temporary one, never docs/BENCHMARKS.md.
"""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
if str(BENCH) not in sys.path:
    sys.path.insert(0, str(BENCH))

import benchlib  # noqa: E402

BEFORE = "# Benchmarks\n\nIntro text.\n\n## Alpha\n\nalpha body\n\n### Alpha detail\n\nmore alpha\n\n"
MIDDLE = "## Beta\n\nold beta body\n| a | b |\n\n"
AFTER = "## Betamax\n\nnot beta\n\n## Gamma\n\ngamma body\n"


@pytest.fixture
def doc(tmp_path: Path) -> Path:
    path = tmp_path / "BENCHMARKS.md"
    path.write_text(BEFORE + MIDDLE + AFTER)
    return path


@pytest.mark.parametrize("text", ["new beta\nline two\n", "## Beta\n\nnew beta\nline two\n",
                                  "\n  new beta\nline two\n\n\n"])
def test_write_section_replaces_only_that_section(doc: Path, text: str) -> None:
    benchlib.write_section("Beta", text, doc=doc)
    assert doc.read_text() == BEFORE + "## Beta\n\nnew beta\nline two\n\n" + AFTER


def test_write_section_is_idempotent(doc: Path) -> None:
    benchlib.write_section("Beta", "new beta", doc=doc)
    once = doc.read_text()
    benchlib.write_section("Beta", "## Beta\n\nnew beta\n", doc=doc)
    assert doc.read_text() == once


def test_write_section_takes_subsections_along(doc: Path) -> None:
    benchlib.write_section("Alpha", "new alpha\n", doc=doc)
    assert doc.read_text() == "# Benchmarks\n\nIntro text.\n\n## Alpha\n\nnew alpha\n\n" + MIDDLE + AFTER


def test_write_section_keeps_the_hand_written_part(doc: Path) -> None:
    """What follows NOTES_MARKER in the section survives a rewrite (twice: it is not doubled)."""
    notes = f"{benchlib.NOTES_MARKER}\n\nEarlier runs: 153 -> 110 steps/s.\n"
    doc.write_text(BEFORE + "## Beta\n\nold table\n\n" + notes + "\n" + AFTER)
    for _ in range(2):
        benchlib.write_section("Beta", "new table\n", doc=doc)
        assert doc.read_text() == BEFORE + "## Beta\n\nnew table\n\n" + notes + "\n" + AFTER


def test_write_section_last_section(doc: Path) -> None:
    benchlib.write_section("Gamma", "new gamma\n", doc=doc)
    assert doc.read_text() == BEFORE + MIDDLE + "## Betamax\n\nnot beta\n\n## Gamma\n\nnew gamma\n"


def test_write_section_appends_a_missing_section(doc: Path) -> None:
    benchlib.write_section("Delta", "delta body", doc=doc)
    assert doc.read_text() == BEFORE + MIDDLE + AFTER + "\n## Delta\n\ndelta body\n"
    benchlib.write_section("Epsilon", "## Epsilon\n\nepsilon body\n", doc=doc)
    assert doc.read_text().endswith("\n## Delta\n\ndelta body\n\n## Epsilon\n\nepsilon body\n")


def test_write_section_starts_a_missing_doc(tmp_path: Path) -> None:
    path = tmp_path / "docs" / "BENCHMARKS.md"
    benchlib.write_section("Alpha", "alpha body\n", doc=path)
    assert path.read_text() == benchlib.HEADER.rstrip() + "\n\n## Alpha\n\nalpha body\n"


def _wait_for(predicate, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def test_descendants_finds_children_and_grandchildren() -> None:
    child = subprocess.Popen(["sleep", "5"])
    # sh waits in the foreground for its own sleep: a grandchild of this process.
    shell = subprocess.Popen(["sh", "-c", "sleep 5 & wait"])
    try:
        found = benchlib.descendants(os.getpid())
        assert child.pid in found
        assert shell.pid in found
        assert _wait_for(lambda: benchlib.descendants(shell.pid) != [])
        grandchildren = benchlib.descendants(shell.pid)
        assert set(grandchildren) <= set(benchlib.descendants(os.getpid()))
        direct = benchlib.descendants(os.getpid(), recursive=False)
        assert child.pid in direct and shell.pid in direct
        assert not set(grandchildren) & set(direct)
        # Unrelated processes are not listed: this process, its parent, init.
        assert not {os.getpid(), os.getppid(), 1} & set(found)
        assert benchlib.descendants(child.pid) == []
    finally:
        for pid in benchlib.descendants(shell.pid):
            try:
                os.kill(pid, 9)
            except ProcessLookupError:
                pass
        for process in (child, shell):
            process.kill()
            process.wait()
    assert child.pid not in benchlib.descendants(os.getpid())


def test_machine_description() -> None:
    model = benchlib.cpu_model()
    assert isinstance(model, str) and model.strip()
    description = benchlib.machine()
    assert isinstance(description, str) and description.startswith(model)
    assert f"{os.cpu_count()} cores" in description and "load avg" in description


def _first_paragraph(script: Path) -> str:
    import ast

    return " ".join(ast.get_docstring(ast.parse(script.read_text())).split("\n\n")[0].split())


HELP_SCRIPTS = sorted(p for p in BENCH.glob("*.py") if '__doc__.split("\\n\\n")[0]' in p.read_text())
HELP_SCRIPTS.append(BENCH.parent / "src/piano_gym/piano_gym/baseline_grid.py")


@pytest.mark.parametrize("script", HELP_SCRIPTS, ids=lambda p: p.name)
def test_help_describes_the_script_in_whole_sentences(script: Path) -> None:
    """--help shows the docstring's whole first paragraph, not its first line cut mid-sentence."""
    command = ([sys.executable, "-m", "piano_gym.baseline_grid"] if script.name == "baseline_grid.py"
               else [sys.executable, str(script)])
    shown = subprocess.run(command + ["--help"], capture_output=True, text=True, check=True).stdout
    paragraph = _first_paragraph(script)
    assert paragraph.endswith("."), script
    assert paragraph in " ".join(shown.split())
