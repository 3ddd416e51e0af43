"""CPU affinity of a recorded --composed run (piano_bringup.affinity): which CPUs go where, a
process started inside `spawning_on` has those CPUs in every thread, and `pin_this_process` moves
every thread of a process, threads started later included. Pinning runs in child processes, so
that this test process keeps its CPUs."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from piano_bringup import affinity


def test_the_graph_gets_the_lowest_cpu_and_the_recorder_the_others():
    split = affinity.plan_split({0, 1})
    assert split.graph == {0} and split.side == {1}
    split = affinity.plan_split({7, 2, 3})
    assert split.graph == {2} and split.side == {3, 7}
    assert split.describe() == "graph on CPU 2, recorder and viz node on CPU 3,7"
    assert split.as_dict() == {"graph": [2], "recorder_and_viz": [3, 7]}
    assert affinity.plan_split({4}) is None and affinity.plan_split(set()) is None


def test_a_process_started_inside_spawning_on_has_those_cpus_and_this_thread_gets_its_own_back():
    before = os.sched_getaffinity(0)
    one = frozenset({min(before)})
    probe = ("import os, threading, json; t = threading.Thread(target=lambda: None); t.start(); t.join(); "
             "print(json.dumps(sorted(os.sched_getaffinity(0))))")
    with affinity.spawning_on(one):
        child = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
        assert os.sched_getaffinity(0) == one
    assert json.loads(child.stdout) == sorted(one)
    assert os.sched_getaffinity(0) == before


PIN_CHILD = """
import json, os, sys, threading, time
sys.path[:0] = {path!r}
from piano_bringup import affinity
stop = threading.Event()
early = threading.Thread(target=stop.wait); early.start()
target = frozenset({{min(os.sched_getaffinity(0))}})
affinity.pin_this_process(target)
late_masks = []
late = threading.Thread(target=lambda: late_masks.append(sorted(os.sched_getaffinity(0))))
late.start(); late.join()
masks = [sorted(os.sched_getaffinity(int(tid))) for tid in os.listdir("/proc/self/task")]
stop.set(); early.join()
print(json.dumps({{"target": sorted(target), "threads": masks, "late": late_masks[0]}}))
"""


def test_pin_this_process_moves_every_thread_and_later_threads_follow():
    code = PIN_CHILD.format(path=[p for p in sys.path if p])
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    got = json.loads(done.stdout)
    assert len(got["threads"]) >= 2  # the main thread and the early one
    assert all(mask == got["target"] for mask in got["threads"])
    assert got["late"] == got["target"]
