"""What the benchmarks share: the machine's description, the processes of a run, the `piano`
executable, and rewriting one section of docs/BENCHMARKS.md. No rclpy."""

from __future__ import annotations

import datetime
import os
import platform
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "BENCHMARKS.md"
HEADER = """# Benchmarks

Each section below is written by a script in `bench/`, which states the command that produced it;
re-run that command (with `--write`) to refresh the section. Figures are from this project's
development machine unless the section says otherwise.
"""


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def machine() -> str:
    """CPU model, cores, and the load average now (benchmarks on a busy machine say so)."""
    return f"{cpu_model()}, {os.cpu_count()} cores; load avg {os.getloadavg()[0]:.2f} at the start"


def provenance(where: str, date: datetime.date | None = None) -> str:
    """The closing line of a section: the machine (`machine()` at the start), the date, Python."""
    return (f"Machine: {where}. Date: {(date or datetime.date.today()).isoformat()}. "
            f"Python {platform.python_version()}.")


def piano() -> str:
    """The installed `piano` command (after `. scripts/setup.sh`)."""
    from ament_index_python.packages import get_package_prefix

    return str(Path(get_package_prefix("piano_bringup")) / "lib" / "piano_bringup" / "piano")


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU of process `pid` so far, all its threads (None when it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def thread_cpu_seconds(pid: int) -> dict[str, float]:
    """User + system CPU of each thread of process `pid` so far, summed by thread name (Fast DDS
    names its threads: dds.ev.* timed events, dds.shm.* shared-memory receive); {} when it is gone."""
    tick = os.sysconf("SC_CLK_TCK")
    by_name: dict[str, float] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return {}
    for tid in tids:
        try:
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except OSError:
            continue
        name = stat[stat.index("(") + 1:stat.rindex(")")]
        fields = stat.rsplit(")", 1)[1].split()
        by_name[name] = by_name.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return by_name


def descendants(pid: int, recursive: bool = True) -> list[int]:
    """Every process below `pid` (children, their children, ...), from /proc; only the direct
    children with recursive=False."""
    parents: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
                parents[int(entry)] = int(stat[stat.rfind(")") + 2:].split()[1])
            except (OSError, ValueError):
                continue
    found, frontier = [], [pid]
    while frontier:
        parent = frontier.pop()
        children = [p for p, pp in parents.items() if pp == parent]
        found += children
        if recursive:
            frontier += children
    return found


# In a section, what follows this line is written by hand (the history of earlier runs, what they
# showed) and kept when a benchmark rewrites the section.
NOTES_MARKER = "<!-- written by hand below: kept when the benchmark rewrites this section -->"


def write_section(heading: str, text: str, doc: Path = DOC) -> None:
    """Replace the `## heading` section of doc with text, or append it; text may start with the
    `## heading` line or not. A missing doc is started with HEADER. The section's hand-written
    part, from NOTES_MARKER on, is kept after the new text."""
    title = f"## {heading}"
    body = text.strip() + "\n"
    if not body.startswith(title + "\n"):
        body = f"{title}\n\n{body}"
    current = doc.read_text() if doc.exists() else HEADER
    pattern = re.compile(rf"^{re.escape(title)}\n.*?(?=^## |\Z)", re.S | re.M)
    found = pattern.search(current)
    if found:
        old = found.group(0)
        if NOTES_MARKER in old and NOTES_MARKER not in body:
            body = f"{body}\n{NOTES_MARKER}{old.split(NOTES_MARKER, 1)[1].rstrip()}\n"
        current = pattern.sub(lambda _: body + "\n", current, count=1)
    else:
        current = current.rstrip() + "\n\n" + body
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text(current.rstrip() + "\n")
