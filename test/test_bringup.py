"""The bringup: launcher (stand-in executables), ament-index resolution, the whole graph as separate
processes and composed on `open` (trace equals `piano train`'s), shutdown on SIGINT/SIGTERM
with no orphans, a node killed mid-run.

Tests that start the real nodes use the colcon install: run `. scripts/setup.sh` first.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from piano_bringup import launcher
from piano_bringup.launcher import Launcher, LaunchError, NodeSpec

ROOT = Path(__file__).resolve().parents[1]

STAND_IN = textwrap.dedent("""\
    import os, signal, subprocess, sys, time, yaml
    args = sys.argv[1:]
    name = [a.split(":=", 1)[1] for a in args if a.startswith("__node:=")][0]
    params_file = args[args.index("--params-file") + 1]
    doc = yaml.safe_load(open(params_file))
    params = dict(doc.get("/**", {}).get("ros__parameters", {}))
    params.update(doc.get("/" + name, {}).get("ros__parameters", {}))
    behaviour = params.get("behaviour", "sleep")
    print(name, "up", os.environ.get("ROS_DOMAIN_ID"), os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE"),
          flush=True)
    if behaviour == "ignore_sigint":
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if behaviour == "ignore_all":
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if behaviour == "grandchild":
        subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    if behaviour == "exit":
        time.sleep(float(params.get("after", 0.2)))
        print("giving up: bad thing", flush=True)
        sys.exit(int(params.get("code", 3)))
    try:
        time.sleep(60)
    except KeyboardInterrupt:
        print(name, "interrupted", flush=True)
""")


def _stand_in(tmp_path: Path) -> list[str]:
    script = tmp_path / "stand_in.py"
    script.write_text(STAND_IN)
    return [sys.executable, str(script)]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
    except OSError:
        return False
    return stat[stat.rfind(")") + 2] not in "ZX"


# -- launcher with stand-ins ---------------------------------------------------------------------

def test_params_file_is_ros_format(tmp_path):
    nodes = [NodeSpec("piano_sim", "piano_sim", "sim_node", {"scenario": Path("/w/open.yaml"), "episodes": 3,
                                                                "step_period": 0.01, "learning": True}),
             NodeSpec("corner2", "learning_agents", "corner_node", {"corner": 2, "sizes": [1.0, 2.0]})]
    path = launcher.write_params_file(tmp_path / "p.yaml", nodes, {"use_sim_time": True})
    doc = yaml.safe_load(path.read_text())
    assert doc["/**"] == {"ros__parameters": {"use_sim_time": True}}
    assert doc["/piano_sim"]["ros__parameters"] == {"scenario": "/w/open.yaml", "episodes": 3,
                                                    "step_period": 0.01, "learning": True}
    assert doc["/corner2"]["ros__parameters"] == {"corner": 2, "sizes": [1.0, 2.0]}
    assert isinstance(doc["/corner2"]["ros__parameters"]["sizes"][0], float)


def test_ros_environment_defaults_and_user_values():
    env = launcher.ros_environment({"PATH": "/bin"})
    assert 1 <= int(env["ROS_DOMAIN_ID"]) <= 101
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    env = launcher.ros_environment({"ROS_DOMAIN_ID": "7", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"})
    assert env["ROS_DOMAIN_ID"] == "7" and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"


def test_launcher_starts_logs_and_stops(tmp_path):
    cmd = _stand_in(tmp_path)
    nodes = [NodeSpec(f"n{i}", "pkg", "exe", command=cmd) for i in range(3)]
    env = launcher.ros_environment()
    run = Launcher(nodes, tmp_path / "out", env=env, grace=2.0)
    run.start()
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not all(
                (tmp_path / "out" / "logs" / f"n{i}.log").read_text().strip() for i in range(3)):
            time.sleep(0.05)
        assert run.poll() is None and run.running() == ["n0", "n1", "n2"]
        pids = run.pids
        assert len({os.getpgid(p) for p in pids.values()}) == 3  # one process group each
        assert all(os.getpgid(p) == p for p in pids.values())
    finally:
        started = time.monotonic()
        codes = run.stop()
    assert time.monotonic() - started < 3
    assert codes == {"n0": 0, "n1": 0, "n2": 0}  # SIGINT -> KeyboardInterrupt -> clean exit
    log = (tmp_path / "out" / "logs" / "n1.log").read_text()
    assert f"n1 up {env['ROS_DOMAIN_ID']} LOCALHOST" in log and "n1 interrupted" in log
    assert not any(_alive(p) for p in pids.values())


def test_launcher_escalates_and_kills_grandchildren(tmp_path):
    cmd = _stand_in(tmp_path)
    nodes = [NodeSpec("stubborn", "pkg", "exe", {"behaviour": "ignore_all"}, command=cmd),
             NodeSpec("sigterm_only", "pkg", "exe", {"behaviour": "ignore_sigint"}, command=cmd),
             NodeSpec("parent", "pkg", "exe", {"behaviour": "grandchild"}, command=cmd)]
    run = Launcher(nodes, tmp_path / "out", grace=0.5)
    run.start()
    time.sleep(1.0)
    groups = list(run.pids.values())
    assert len(launcher.group_members(run.pids["parent"])) == 2
    started = time.monotonic()
    codes = run.stop()
    assert time.monotonic() - started < 6
    assert codes["stubborn"] == -signal.SIGKILL and codes["sigterm_only"] == -signal.SIGTERM
    assert all(not launcher.group_members(g) for g in groups)


def test_launcher_reports_a_dead_node(tmp_path):
    cmd = _stand_in(tmp_path)
    nodes = [NodeSpec("fine", "pkg", "exe", command=cmd),
             NodeSpec("fragile", "pkg", "exe", {"behaviour": "exit", "code": 3, "after": 0.1}, command=cmd)]
    with Launcher(nodes, tmp_path / "out", grace=1.0) as run:
        deadline = time.monotonic() + 10
        while run.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        with pytest.raises(LaunchError, match=r"node fragile died \(exit code 3\).*giving up: bad thing"):
            run.check()
        assert run.running() == ["fine"]


def test_missing_package_and_executable_named(tmp_path, monkeypatch):
    monkeypatch.setattr(launcher.shutil, "which", lambda name: None)
    prefix = tmp_path / "prefix"
    (prefix / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (prefix / "share" / "ament_index" / "resource_index" / "packages" / "fake_pkg").write_text("")
    (prefix / "lib" / "fake_pkg").mkdir(parents=True)
    exe = prefix / "lib" / "fake_pkg" / "fake_node"
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))
    assert launcher.resolve_executable("fake_pkg", "fake_node") == [str(exe)]
    with pytest.raises(LaunchError, match="package 'no_such_pkg' not found in the ament index"):
        launcher.resolve_executable("no_such_pkg", "x")
    with pytest.raises(LaunchError, match="package 'fake_pkg' has no executable 'other'"):
        launcher.resolve_executable("fake_pkg", "other")
    monkeypatch.setattr(launcher.shutil, "which", lambda name: "/opt/ros/bin/ros2")
    assert launcher.resolve_executable("fake_pkg", "fake_node") == ["/opt/ros/bin/ros2", "run", "fake_pkg",
                                                                     "fake_node"]


# -- following the observations (no graph) ---------------------------------------------------------

def _obs(copies, episodes, steps, xs, *, learning=True, terminated=(), truncated=(), done=False, reached=(),
         collisions=0, path_length=0.0):
    """A batch like the simulator's (piano_sim.vec_env.Batch): one row per copy."""
    from piano_sim.vec_env import Batch

    n = len(copies)

    def flags(which):
        return np.array([c in which for c in copies], dtype=bool)

    x = np.array(xs, dtype=float)
    return Batch(np.array(copies), np.array(episodes), np.array(steps), x, 2.0 * x, np.full(n, 0.5),
                 np.zeros(n, bool), np.ones(n, bool), flags(reached), flags(terminated), flags(truncated),
                 np.full(n, learning), np.full(n, path_length), np.full(n, collisions), np.zeros((n, 4, 5)),
                 done)


def test_follower_builds_results_and_trace_in_any_order():
    from piano_training.follower import RunFollower
    from piano_training.trainer import RunConfig

    follower = RunFollower(RunConfig(episodes=1, eval_episodes=1, max_steps=2, path_every=1), trace=True)
    follower.on_observation(_obs([0], [0], [0], [1.0]), 0)
    follower.on_command(0, [0], [1])  # command for observation 0 before observation 1
    follower.on_observation(_obs([0], [0], [1], [2.0]), 10)
    follower.on_observation(_obs([0], [0], [2], [3.0], terminated=[0], reached=[0], path_length=8.0,
                                 collisions=1), 20)
    follower.on_command(10, [0], [4])  # command for observation 1 after observation 2
    follower.on_observation(_obs([0], [1], [0], [1.0], learning=False), 30)
    follower.on_observation(_obs([0], [1], [1], [5.0], learning=False, truncated=[0], done=True), 40)
    assert follower.done and not follower.complete
    follower.on_command(30, [0], [255])
    assert follower.complete
    rows = follower.finish()
    assert rows == [(0, 0, 1, 2.0, 4.0, 0.5, 1), (0, 0, 2, 3.0, 6.0, 0.5, 4), (0, 1, 1, 5.0, 10.0, 0.5, 255)]
    train, evaluation = follower.results
    got = (train.phase, train.steps, train.reached, train.collisions, train.path_length)
    assert got == ("train", 2, True, 1, 8.0)
    assert evaluation.phase == "eval" and evaluation.steps == 1 and not evaluation.reached
    assert train.path.tolist() == [[1.0, 2.0, 0.5], [2.0, 4.0, 0.5], [3.0, 6.0, 0.5]]
    assert train.actions.tolist() == [1, 4] and evaluation.actions.tolist() == [255]
    assert follower.total_steps == 3 and follower.successes == 1


def test_follower_follows_each_copy_of_a_batch():
    from piano_training.follower import RunFollower
    from piano_training.trainer import RunConfig

    follower = RunFollower(RunConfig(episodes=1, eval_episodes=1, max_steps=3), 2, trace=True)
    follower.on_observation(_obs([0, 1], [0, 0], [0, 0], [1.0, 7.0]), 0)
    follower.on_command(0, [0, 1], [5, 6])
    follower.on_observation(_obs([0, 1], [0, 0], [1, 1], [2.0, 8.0], terminated=[1], reached=[1]), 10)
    follower.on_command(10, [0, 1], [9, 0])  # copy 1 ended: its push is ignored
    follower.on_observation(_obs([0], [0], [2], [3.0], truncated=[0]), 20)  # copy 1 has no episode left
    follower.on_command(20, [0], [0])
    follower.on_observation(_obs([0], [1], [0], [1.0], learning=False), 30)
    follower.on_command(30, [0], [3])
    follower.on_observation(_obs([0], [1], [1], [4.0], learning=False, truncated=[0], done=True), 40)
    follower.on_command(40, [0], [0])
    rows = follower.finish()
    assert [r[:3] + r[6:] for r in rows] == [(0, 0, 1, 5), (0, 0, 2, 9), (0, 1, 1, 3), (1, 0, 1, 6)]
    assert [(r.phase, r.copy, r.episode, r.steps, r.reached) for r in follower.results] == [
        ("train", 1, 0, 1, True), ("train", 0, 0, 2, False), ("eval", 0, 1, 1, False)]
    assert follower.successes == 1 and follower.total_steps == 4


def test_follower_without_trace_keeps_copy_0s_paths_and_skips_a_repeated_observation():
    """What the bringup follows by default: copy 0's kept paths (path_every) and every copy's results; an
    observation delivered twice (the same stamp and steps) changes nothing."""
    from piano_training.follower import RunFollower
    from piano_training.trainer import RunConfig

    follower = RunFollower(RunConfig(episodes=2, eval_episodes=0, max_steps=2, path_every=2), 2)
    follower.on_observation(_obs([0, 1], [0, 0], [0, 0], [1.0, 7.0]), 0)
    follower.on_command(0, [0, 1], [5, 6])
    follower.on_observation(_obs([0, 1], [0, 0], [1, 1], [2.0, 8.0]), 10)
    follower.on_observation(_obs([0, 1], [0, 0], [1, 1], [2.0, 8.0]), 10)  # again
    follower.on_command(10, [0, 1], [7, 8])
    follower.on_observation(_obs([0, 1], [0, 0], [2, 2], [3.0, 9.0], truncated=[0, 1]), 20)
    follower.on_observation(_obs([0, 1], [1, 1], [0, 0], [1.0, 7.0]), 30)
    follower.on_command(30, [0, 1], [1, 2])
    follower.on_observation(_obs([0, 1], [1, 1], [1, 1], [4.0, 9.0], terminated=[0, 1], reached=[1],
                                 done=True), 40)
    assert follower.done and follower.complete and follower.finish() is None
    assert [(r.copy, r.episode, r.steps, r.reached) for r in follower.results] == [
        (0, 0, 2, False), (1, 0, 2, False), (0, 1, 1, False), (1, 1, 1, True)]
    first, second = follower.results[0], follower.results[2]
    assert first.path.tolist() == [[1.0, 2.0, 0.5], [2.0, 4.0, 0.5], [3.0, 6.0, 0.5]]
    assert first.actions.tolist() == [5, 7] and second.actions.tolist() == [1]  # the last: kept too
    assert follower.results[1].path is None and follower.total_steps == 6 and follower.successes == 1


def test_follower_keeps_a_command_that_comes_before_its_observation():
    """The bringup reads commands and observations on two topics, whose samples can come in either order:
    a command that comes before its observation, the first of a kept episode, is still used; one whose
    observation turns out not to be followed is dropped, not kept to the end."""
    from piano_training.follower import RunFollower
    from piano_training.trainer import RunConfig

    follower = RunFollower(RunConfig(episodes=3, eval_episodes=0, max_steps=2, path_every=2))
    follower.on_observation(_obs([0], [0], [0], [1.0]), 0)
    follower.on_command(0, [0], [5])
    follower.on_observation(_obs([0], [0], [1], [2.0], truncated=[0]), 10)
    follower.on_command(20, [0], [6])  # episode 1 (not kept): before its first observation
    follower.on_observation(_obs([0], [1], [0], [1.0]), 20)
    assert follower._commands == {}  # not followed: nothing waits for it
    follower.on_observation(_obs([0], [1], [1], [2.0], truncated=[0]), 30)
    follower.on_command(40, [0], [7])  # episode 2 (kept: path_every): before its first observation
    follower.on_observation(_obs([0], [2], [0], [1.0]), 40)
    follower.on_command(50, [0], [8])
    follower.on_observation(_obs([0], [2], [1], [3.0]), 50)
    follower.on_observation(_obs([0], [2], [2], [4.0], truncated=[0], done=True), 60)
    assert follower.done and follower.complete, follower.missing_commands()
    assert follower.finish() is None
    assert [r.actions.tolist() if r.path is not None else None for r in follower.results] == [
        [5], None, [7, 8]]
    assert follower._commands == {}


def test_follower_names_lost_observations():
    from piano_training.follower import FollowError, RunFollower
    from piano_training.trainer import RunConfig

    follower = RunFollower(RunConfig(episodes=2, eval_episodes=0, max_steps=5))
    follower.on_observation(_obs([0], [0], [0], [1.0]), 0)
    with pytest.raises(FollowError, match="step 3 after step 0"):
        follower.on_observation(_obs([0], [0], [3], [1.0]), 30)
    follower = RunFollower(RunConfig(episodes=2, eval_episodes=0, max_steps=5))
    with pytest.raises(FollowError, match="began with step 2"):
        follower.on_observation(_obs([0], [0], [2], [1.0]), 20)
    follower = RunFollower(RunConfig(episodes=2, eval_episodes=0, max_steps=5))
    follower.on_observation(_obs([0], [0], [0], [1.0]), 0)
    with pytest.raises(FollowError, match="ended the run after 1 of 2 episodes"):
        follower.on_observation(_obs([0], [0], [1], [1.0], terminated=[0], done=True), 10)
    follower = RunFollower(RunConfig(episodes=1, eval_episodes=0, max_steps=5), 2)
    with pytest.raises(FollowError, match="copy 2, but the run has 2 copies"):
        follower.on_observation(_obs([0, 2], [0, 0], [0, 0], [1.0, 1.0]), 0)


# -- the real graph (colcon install: run `. scripts/setup.sh` first) -------------------------------

GRAPH_EXECUTABLES = [("piano_sim", "sim_node"), ("learning_agents", "corner_node"),
                     ("training_agent", "training_node"), ("intermediate_agent", "intermediate_node"),
                     ("piano_bringup", "piano")]


def _installed() -> bool:
    try:
        for package, exe in GRAPH_EXECUTABLES:
            launcher.executable_path(package, exe)
    except LaunchError:
        return False
    return True


needs_graph = pytest.mark.skipif(not _installed(),
                                 reason="node executables not installed: . scripts/setup.sh")


def _graph_env() -> dict[str, str]:
    """The test's environment with a fresh ROS domain for this one run, localhost discovery only."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(launcher.pick_domain_id())
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


def _piano(*args: str) -> list[str]:
    return [str(launcher.executable_path("piano_bringup", "piano")), *args]


def _read_trace(path: Path) -> list[tuple]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["copy", "episode", "step", "x", "y", "theta", "joint_action"]
    return [(int(c), int(e), int(k), float(x), float(y), float(t), int(j))
            for c, e, k, x, y, t, j in rows[1:]]


SAME_RESULT_ARGS = ["open", "--episodes", "2", "--max-steps", "3000", "--eval-episodes", "1", "--seed", "0"]


@pytest.fixture(scope="module")
def train_trace(tmp_path_factory):
    from piano_bringup.cli import build_parser, run_config
    from piano_sim.world import load
    from piano_training.trainer import train

    out = tmp_path_factory.mktemp("train")
    config = run_config(build_parser().parse_args(["train", *SAME_RESULT_ARGS]))
    summary = train(load("open"), config, out, progress=False, trace=True)
    assert summary["successes"] >= 1  # the goal is reached
    return _read_trace(out / "trace.csv"), summary


def _children_of(pid: int) -> list[int]:
    kids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    stat = f.read()
            except OSError:
                continue
            if int(stat[stat.rfind(")") + 2:].split()[1]) == pid:
                kids.append(int(entry))
    return kids


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@needs_graph
@pytest.mark.parametrize("mode", ["separate", "composed"])
def test_graph_trace_equals_train(tmp_path, train_trace, mode):
    expected, train_summary = train_trace
    out = tmp_path / "run"
    extra = ["--composed"] if mode == "composed" else []
    command = _piano("run", *SAME_RESULT_ARGS, "--trace", "--no-progress", "-o", str(out), *extra)
    # timeout: a hang guard (the separate-process run takes about 90 s on an idle 2-core machine)
    done = subprocess.run(command, env=_graph_env(), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    got = _read_trace(out / "trace.csv")
    assert len(got) == len(expected)
    first = next((a, b) for a, b in zip(got, expected, strict=True) if a != b) if got != expected else None
    assert first is None, f"first differing step (graph, train): {first}"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == ("composed" if mode == "composed" else "graph")
    # recorded and composed: the graph keeps a CPU apart from the recorder's (the same trace all the same)
    from piano_bringup import affinity

    split = affinity.plan_split(os.sched_getaffinity(0)) if mode == "composed" else None
    assert summary["graph"]["cpu_split"] == (split.as_dict() if split else None)
    assert ("CPU affinity: graph on CPU" in done.stderr) == (split is not None)
    # with the graph's Fast DDS profile (piano_contract.middleware), and the same trace all the same
    from piano_contract.middleware import profile_path

    assert summary["graph"]["fastdds_profile"] == str(profile_path())
    for key in ("episodes", "successes", "first_success_episode", "eval_steps", "eval_path_length",
                "total_steps"):
        assert summary[key] == train_summary[key], key
    metrics = (out / "metrics.csv").read_text().splitlines()
    assert metrics[0].split(",") == ["phase", "copy", "episode", "steps", "collisions", "reached",
                                     "path_length", "wall_time_s", "steps_per_s"]
    assert len(metrics) == 1 + 3
    from piano_training.tables import load_tables

    q_tables, training, meta = load_tables(out / "tables.npz")
    assert len(q_tables) == 4 and "v" in training and meta["scenario"] == "open"
    assert any((q != 2.0).any() for q in q_tables)  # they learned
    if mode == "separate":
        logs = sorted(p.name for p in (out / "logs").iterdir())
        assert logs == sorted(f"{n}.log" for n in ["piano_sim", "corner0", "corner1", "corner2", "corner3",
                                                   "training_agent", "intermediate_agent",
                                                   "piano_recorder"])  # with the viz node in its process


BATCH_ARGS = ["room", "--envs", "4", "--episodes", "2", "--max-steps", "250", "--eval-episodes", "1",
              "--seed", "3"]


@needs_graph
@pytest.mark.parametrize("mode, training, intermediate", [
    ("separate", "paper", "paper"), ("composed", "paper", "paper"), ("composed", "planner", "heading"),
    ("composed", "paper", "tabu")])
def test_batched_graph_equals_piano_train(tmp_path, mode, training, intermediate):
    """Four copies of the world through the graph give piano train --envs 4's steps and tables."""
    from piano_bringup.cli import build_parser, run_config
    from piano_sim.world import load
    from piano_training.batch_run import train_batch

    agents = ["--training-agent", training, "--intermediate-agent", intermediate]
    config = run_config(build_parser().parse_args(["train", *BATCH_ARGS, *agents]))
    train_batch(load("room"), config, tmp_path / "train", progress=False, trace=True)
    out = tmp_path / "run"
    extra = ["--composed"] if mode == "composed" else []
    command = _piano("run", *BATCH_ARGS, *agents, "--trace", "--no-progress", "--no-record", "-o", str(out),
                     *extra)
    done = subprocess.run(command, env=_graph_env(), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    expected, got = _read_trace(tmp_path / "train" / "trace.csv"), _read_trace(out / "trace.csv")
    assert {row[0] for row in got} == {0, 1, 2, 3} and len(got) == len(expected)
    first = next((a, b) for a, b in zip(got, expected, strict=True) if a != b) if got != expected else None
    assert first is None, f"first differing step (graph, train): {first}"
    with np.load(tmp_path / "train" / "tables.npz") as a, np.load(out / "tables.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for name in a.files:
            if name != "meta":
                assert np.array_equal(a[name], b[name]), name
    metrics = [line.split(",")[:7] for line in (out / "metrics.csv").read_text().splitlines()]
    expected_metrics = [line.split(",")[:7] for line in
                        (tmp_path / "train" / "metrics.csv").read_text().splitlines()]
    assert metrics == expected_metrics and len(metrics) == 1 + 4 * 2 + 1
    assert json.loads((out / "summary.json").read_text())["envs"] == 4


@needs_graph
def test_the_graph_saves_and_starts_from_the_heading_agents_tables(tmp_path):
    """What the heading intermediate agent learned reaches tables.npz from the node graph as from
    piano train, and a run started from it (--init) evaluates as piano train started from it."""
    from piano_bringup.cli import build_parser, run_config
    from piano_sim.world import load
    from piano_training.tables import load_intermediate_tables
    from piano_training.trainer import train

    args = ["open", "--episodes", "3", "--max-steps", "400", "--eval-episodes", "1", "--seed", "0",
            "--training-agent", "planner", "--intermediate-agent", "heading"]
    train(load("open"), run_config(build_parser().parse_args(["train", *args])), tmp_path / "train",
          progress=False)
    out = tmp_path / "run"
    quiet = ["--composed", "--no-record", "--no-pictures", "--no-progress"]
    done = subprocess.run(_piano("run", *args, *quiet, "-o", str(out)), env=_graph_env(), capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    graph, trained = (load_intermediate_tables(d / "tables.npz") for d in (out, tmp_path / "train"))
    assert set(graph) == {"crossing_keys", "crossing_stats", "hard_keys", "hard_count"}
    assert len(graph["crossing_keys"]) > 10  # it crossed cells, and learned their headings
    for name, table in trained.items():
        np.testing.assert_array_equal(graph[name], table)
    again = ["open", "--episodes", "0", "--max-steps", "400", "--eval-episodes", "1", "--seed", "1",
             *args[9:], "--init", str(out / "tables.npz")]
    resumed = train(load("open"), run_config(build_parser().parse_args(["train", *again])), None,
                    init=out / "tables.npz", progress=False)
    done = subprocess.run(_piano("run", *again, *quiet, "-o", str(tmp_path / "again")), env=_graph_env(),
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads((tmp_path / "again" / "summary.json").read_text())
    assert summary["eval_path_length"] == resumed["eval_path_length"]
    assert summary["eval_steps"] == resumed["eval_steps"]


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # as a shell does for a command started with &


def _start_long_run(tmp_path: Path, *, background: bool = False) -> tuple[subprocess.Popen, Path]:
    err = tmp_path / "stderr.txt"
    command = _piano("run", "open", "--episodes", "200", "--max-steps", "5000", "--no-progress",
                     "-o", str(tmp_path / "run"))
    process = _start_until_up(command, err, stdout=subprocess.DEVNULL,
                              preexec_fn=_ignore_sigint if background else None)
    return process, err


def _start_until_up(command: list[str], err: Path, **popen) -> subprocess.Popen:
    """`piano run ...` with stderr into err, once it says "graph up" (killed if it never does)."""
    with open(err, "w") as err_file:
        process = subprocess.Popen(command, env=_graph_env(), stderr=err_file, **popen)
    try:
        _wait_for(lambda: "graph up" in err.read_text() or process.poll() is not None, 60,
                  "the graph to come up")
    except AssertionError:
        process.kill()
        raise
    assert process.poll() is None, err.read_text()
    return process


@needs_graph
@pytest.mark.parametrize("sig, code, background", [(signal.SIGINT, 130, False), (signal.SIGTERM, 143, False),
                                                   (signal.SIGINT, 130, True)],
                         ids=["SIGINT", "SIGTERM", "SIGINT-started-in-background"])
def test_signal_stops_every_node(tmp_path, sig, code, background):
    process, err = _start_long_run(tmp_path, background=background)
    children = _children_of(process.pid)
    if len(children) != 8:  # 7 nodes + the recorder's process (the viz node in it) of a recorded run
        process.kill()
        for child in children:
            if _alive(child):
                os.killpg(child, signal.SIGKILL)  # each node leads its own process group
        raise AssertionError([_cmdline(p) for p in children])
    time.sleep(0.5)  # stepping
    started = time.monotonic()
    process.send_signal(sig)
    assert process.wait(timeout=15) == code, err.read_text()
    assert time.monotonic() - started < 8
    assert [p for p in children if _alive(p)] == []
    assert [g for g in children if launcher.group_members(g)] == []  # nothing left in their groups
    assert "all nodes stopped" in err.read_text()
    for i in range(4):  # they stopped on SIGINT, not on the SIGTERM/SIGKILL that follow it: tables saved
        assert (tmp_path / "run" / "nodes" / f"corner{i}_q.npy").exists()


@needs_graph
def test_killed_node_is_named(tmp_path):
    process, err = _start_long_run(tmp_path)
    children = _children_of(process.pid)
    # A vital node (a dead corner no longer stops the run: test_faults.py)
    victim = next(p for p in children if "__node:=intermediate_agent" in _cmdline(p))
    time.sleep(0.5)
    os.kill(victim, signal.SIGKILL)
    assert process.wait(timeout=20) == 1, err.read_text()
    last = err.read_text().strip().splitlines()[-1]
    assert "node intermediate_agent died (killed by signal 9)" in last
    assert [p for p in children if _alive(p)] == []


@needs_graph
def test_executables_resolve_through_the_ament_index(monkeypatch):
    from ament_index_python.packages import get_package_prefix

    monkeypatch.setattr(launcher.shutil, "which", lambda name: None)  # as without a `ros2` command
    for package, exe in GRAPH_EXECUTABLES:
        (path,) = launcher.resolve_executable(package, exe)
        assert path == f"{get_package_prefix(package)}/lib/{package}/{exe}"
        assert os.access(path, os.X_OK) and Path(path).resolve().is_relative_to(ROOT / "install")
