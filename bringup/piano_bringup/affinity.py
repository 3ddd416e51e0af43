"""CPU affinity of a recorded --composed run: the graph's thread keeps a CPU of its own.

Composed, every node of the graph runs on this process's one executor thread. A recorded run adds
two processes, the recorder and the viz node, that take about a third of a CPU between them. Left
to the scheduler, their threads and the graph's thread share CPUs and move between them; with
this process on one CPU and the two on the others, recorded composed runs made 212-263 steps/s
against 140-228 unpinned, alternating on 2 cores (docs/BENCHMARKS.md, "Recording"). Separate
processes are left to the scheduler: the graph's seven processes need both CPUs.

Affinity is per thread on Linux, and a child process starts with the mask of the thread that forked
it: the recorder's launcher is started from this thread while the thread holds the other CPUs
(`spawning_on`), so every thread of those processes has them from the start, with no race.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass


@dataclass(frozen=True)
class CpuSplit:
    graph: frozenset[int]  # this process: the composed graph (every thread)
    side: frozenset[int]  # the recorder and the viz node

    def describe(self) -> str:
        return f"graph on CPU {_cpus(self.graph)}, recorder and viz node on CPU {_cpus(self.side)}"

    def as_dict(self) -> dict[str, list[int]]:
        return {"graph": sorted(self.graph), "recorder_and_viz": sorted(self.side)}


def _cpus(cpus: frozenset[int]) -> str:
    return ",".join(str(c) for c in sorted(cpus))


def supported() -> bool:
    return (hasattr(os, "sched_getaffinity") and hasattr(os, "sched_setaffinity")
            and os.path.isdir("/proc/self/task"))


def plan_split(available: set[int] | frozenset[int]) -> CpuSplit | None:
    """The lowest CPU for the graph, the others for the recorder and the viz node; None below 2 CPUs."""
    if len(available) < 2:
        return None
    graph = min(available)
    return CpuSplit(frozenset({graph}), frozenset(available) - {graph})


def available_cpus() -> frozenset[int]:
    return frozenset(os.sched_getaffinity(0)) if supported() else frozenset()


@contextmanager
def spawning_on(cpus: frozenset[int]) -> Iterator[None]:
    """While inside, this thread (and every process it starts) runs on `cpus`."""
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, cpus)
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)


def pin_this_process(cpus: frozenset[int]) -> None:
    """Every thread of this process on `cpus` (threads started later inherit their creator's mask)."""
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), cpus)
        except OSError:  # the thread ended meanwhile
            pass

