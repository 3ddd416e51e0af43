"""Faults of the node graph (docs/faults.md): a corner killed mid-run (with and without --respawn),
the simulator killed (clean stop, non-zero exit, saved tables, --resume), the intermediate agent's
timeout rule and its /diagnostics, the launcher's respawn.

Tests that start the real nodes use the colcon install: run `. scripts/setup.sh` first.
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from test_bringup import (
    _alive,
    _children_of,
    _cmdline,
    _graph_env,
    _piano,
    _start_until_up,
    _wait_for,
    needs_graph,
)
from test_recording import _contiguous, _mcap_messages, _meta_counts, _records, _rosbags_messages, _stamp

SHORT = ["open", "--max-steps", "30", "--eval-episodes", "1", "--seed", "0", "--no-progress", "--no-pictures"]


def _start(tmp_path: Path, *extra: str, episodes: int = 60) -> tuple[subprocess.Popen, Path, Path]:
    """A recorded run (bag in <out>/bag), up and stepping."""
    out = tmp_path / "run"
    err = tmp_path / "stderr.txt"
    command = _piano("run", *SHORT, "--episodes", str(episodes), "-o", str(out), *extra)
    process = _start_until_up(command, err, stdout=subprocess.PIPE, text=True)
    return process, out, err


def _bag_is_whole(bag: Path, sim_killed: bool = False) -> dict[str, list]:
    """The bag's messages by topic, after checking that both readers agree with metadata.yaml and
    that the simulator's step records have no gap (each follows the one before).

    sim_killed: the simulator was SIGKILLed, maybe between two messages of one observation (it
    publishes /clock, the scans, the pose, the record, the footprint): the last record and the
    observation after it may be partial."""
    messages = _rosbags_messages(bag)
    counts = _meta_counts(bag)
    assert {t: len(m) for t, m in messages.items()} == counts
    assert {t: len(m) for t, m in _mcap_messages(bag).items()} == counts
    _contiguous(_records(messages))
    stamps = sorted(_stamp(m) for m in messages["/piano/step"])
    for topic in ("/piano/pose", "/piano/corner0/scan", "/piano/footprint"):  # one per step record
        got = sorted(_stamp(m) for m in messages[topic])
        if not sim_killed:
            assert got == stamps, topic
            continue
        assert [s for s in got if s < stamps[-1]] == stamps[:-1], topic
        cut = [s for s in got if s >= stamps[-1]]
        assert len(cut) == len(set(cut)) <= 2, (topic, cut)
    return messages


def _silent_corner_diagnostics(messages: dict[str, list], corner: str) -> list:
    """The /diagnostics statuses of the intermediate agent that name a silent corner."""
    return [s for array in messages.get("/diagnostics", []) for s in array.status
            if s.name.endswith(": proposals") and corner in s.message and int(s.level) == 2]


def _node_pid(process: subprocess.Popen, name: str) -> int:
    return next(p for p in _children_of(process.pid) if f"__node:={name} " in _cmdline(p) + " ")


def _finish(process: subprocess.Popen, err: Path, timeout: float = 60) -> tuple[int, str, str]:
    try:
        stdout, _ = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        raise AssertionError(err.read_text()[-3000:]) from None
    return process.returncode, stdout, err.read_text()


@needs_graph
@pytest.mark.parametrize("respawn", [False, True], ids=["without_respawn", "with_respawn"])
def test_killed_corner_run_completes(tmp_path, respawn):
    process, out, err = _start(tmp_path, *(["--respawn"] if respawn else []))
    checkpoint = out / "nodes" / "corner2_q.checkpoint.npy"
    _wait_for(checkpoint.exists, 40, "corner2's first checkpoint (after 10 episodes)")
    time.sleep(0.3)
    victim = _node_pid(process, "corner2")
    os.kill(victim, signal.SIGKILL)
    code, stdout, text = _finish(process, err, timeout=120)  # a respawn stalls the lockstep for a few s
    assert code == 0, text[-3000:]
    assert "node corner2 died (killed by signal 9)" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 60 and summary["eval_episodes"] == 1  # the run finished: every episode
    assert summary["faults"][0]["node"] == "corner2"
    log = (out / "logs" / "intermediate_agent.log").read_text()
    assert "no proposal from corner2" in log  # the bounded wait, then deciding without it
    messages = _bag_is_whole(out / "bag")  # no gap in the simulator's topics across the kill
    assert _silent_corner_diagnostics(messages, "corner2"), "no ERROR naming corner2 on /diagnostics"
    with open(out / "metrics.csv", newline="") as f:  # every observation of every episode is in the bag
        assert len(_records(messages)) == sum(int(r["steps"]) + 1 for r in csv.DictReader(f))
    if not respawn:  # a respawned corner may speak again before its peers' bit_timeout runs out
        for peer in ("corner0", "corner1", "corner3"):  # under load others may be named beside it
            assert re.search(r"no bit from [^:]*corner2", (out / "logs" / f"{peer}.log").read_text()), peer
    from piano_bringup.tables import load_tables

    q_tables, _, _ = load_tables(out / "tables.npz")
    if respawn:
        assert "respawned corner2 from its checkpoint" in text
        start = np.load(out / "nodes" / "corner2_q.respawn1.npy")
        learned_before = start != 2.0
        assert learned_before.any()  # the checkpoint held learning
        assert (q_tables[2] != 2.0)[learned_before].all()  # the respawned node continued from it
        assert (q_tables[2] != start).any()  # and learned further after rejoining
        corner_log = (out / "logs" / "corner2.log").read_text()
        assert "respawned by the bringup" in corner_log and "starts from the Q table" in corner_log
        assert summary["faults"][0]["respawned"] == 1
    else:
        assert "the run goes on without it" in text
        np.testing.assert_array_equal(q_tables[2], np.load(checkpoint))  # its last checkpoint
    assert [p for p in _children_of(process.pid) if _alive(p)] == []


@pytest.mark.parametrize("respawned", [{"corner2"}, set()], ids=["respawned", "not_respawned"])
def test_a_respawned_corner_back_too_late_gives_its_checkpoint(tmp_path, respawned):
    """A corner respawned so late that the run ended before it rejoined saves nothing on the done
    record: the run keeps its last checkpoint and says so; any other missing table fails the run."""
    from types import SimpleNamespace

    from piano_bringup.graph_run import GraphError, _gather_tables

    nodes = tmp_path / "nodes"
    nodes.mkdir()
    plan = SimpleNamespace(corner_tables=[nodes / f"corner{i}_q.npy" for i in range(4)],
                           training_tables=nodes / "training_tables.npz",
                           intermediate_tables=nodes / "intermediate_tables.npz")
    for i in (0, 1, 3):
        np.save(plan.corner_tables[i], np.full((3, 4), float(i)))
    np.save(nodes / "corner2_q.checkpoint.npy", np.full((3, 4), 7.0))
    for path in (plan.training_tables, plan.intermediate_tables):
        np.savez(path, v=np.zeros(2))
    executor = SimpleNamespace(spin_once=lambda timeout_sec: time.sleep(timeout_sec))
    said: list[str] = []
    if not respawned:
        with pytest.raises(GraphError, match=r"did not save their tables within 0.2 s .*\(corner2_q.npy\)"):
            _gather_tables(plan, executor, lambda: None, 0.2)
        return
    q_tables, training, _ = _gather_tables(plan, executor, lambda: None, 0.2, respawned=respawned,
                                           announce=said.append)
    np.testing.assert_array_equal(q_tables[2], np.full((3, 4), 7.0))
    np.testing.assert_array_equal(q_tables[3], np.full((3, 4), 3.0))
    assert list(training) == ["v"]
    assert said == ["the respawned corner2 saved no table within 0.2 s after the run: its last checkpoint "
                    "is used"]


@needs_graph
def test_killed_simulator_stops_cleanly_and_resumes(tmp_path):
    process, out, err = _start(tmp_path, episodes=400)
    _wait_for(lambda: (out / "nodes" / "corner0_q.checkpoint.npy").exists(), 40, "a first checkpoint")
    children = _children_of(process.pid)
    os.kill(_node_pid(process, "piano_sim"), signal.SIGKILL)
    code, _, text = _finish(process, err, timeout=30)
    assert code == 1, text[-3000:]
    last = text.strip().splitlines()[-1]
    assert "node piano_sim died (killed by signal 9)" in last and "--resume" in last
    assert [p for p in children if _alive(p)] == []
    record = json.loads((out / "interrupted.json").read_text())
    assert record["episodes_done"] >= 10 and "piano_sim" in record["error"]
    assert (out / "bag" / "metadata.yaml").exists()  # the recorder finished the bag on SIGINT
    messages = _bag_is_whole(out / "bag", sim_killed=True)
    assert max(e for e, _ in _records(messages)) >= record["episodes_done"] - 1
    for i in range(4):  # the survivors saved their tables on SIGINT
        assert (out / "nodes" / f"corner{i}_q.npy").exists()
    assert (out / "nodes" / "training_tables.npz").exists()
    saved = np.load(out / "nodes" / "corner1_q.npy")

    resumed = tmp_path / "resumed"
    command = _piano("run", *SHORT, "--episodes", str(record["episodes_done"] + 5), "--resume", str(out),
                     "-o", str(resumed), "--no-record")
    done = subprocess.run(command, env=_graph_env(), capture_output=True, text=True, timeout=90)
    assert done.returncode == 0, done.stderr[-3000:]
    assert f"after {record['episodes_done']} episodes: 5 training episodes to go" in done.stderr
    summary = json.loads((resumed / "summary.json").read_text())
    assert summary["episodes"] == 5
    from piano_bringup.tables import load_tables

    start, _, meta = load_tables(resumed / "resume_tables.npz")
    np.testing.assert_array_equal(start[1], saved)
    assert meta["episodes_before"] == record["episodes_done"]
    q_tables, _, _ = load_tables(resumed / "tables.npz")
    assert (q_tables[1] != 2.0)[saved != 2.0].all()


@needs_graph
@pytest.mark.parametrize("victim", ["training_agent", "intermediate_agent"])
def test_killed_agent_stops_the_run_cleanly(tmp_path, victim):
    """The training or the intermediate agent dying stops the run like the simulator's death."""
    process, out, err = _start(tmp_path, episodes=400)
    _wait_for(lambda: (out / "nodes" / "corner0_q.checkpoint.npy").exists(), 40, "a first checkpoint")
    children = _children_of(process.pid)
    os.kill(_node_pid(process, victim), signal.SIGKILL)
    code, _, text = _finish(process, err, timeout=30)
    assert code == 1, text[-3000:]
    last = text.strip().splitlines()[-1]
    assert f"node {victim} died (killed by signal 9)" in last and "--resume" in last
    assert [p for p in children if _alive(p)] == []
    record = json.loads((out / "interrupted.json").read_text())
    assert victim in record["error"] and record["episodes_done"] >= 10
    for i in range(4):
        assert (out / "nodes" / f"corner{i}_q.npy").exists()
    assert (out / "bag" / "metadata.yaml").exists()
    _bag_is_whole(out / "bag")


def test_resume_of_a_folder_that_is_not_a_run(tmp_path):
    from piano_bringup.cli import main

    (tmp_path / "empty").mkdir()
    assert main(["run", "open", "--resume", str(tmp_path / "empty"), "-o", str(tmp_path / "o")]) == 2
    assert main(["run", "open", "--resume", str(tmp_path / "nothing"), "-o", str(tmp_path / "o")]) == 2


# -- the rule, in one process --------------------------------------------------------------------

@pytest.fixture
def ros_context():
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


def test_intermediate_decides_without_a_silent_corner(ros_context):
    """Three proposals and the direction, no fourth: after proposal_timeout, a command with the rule."""
    from rclpy.parameter import Parameter

    from intermediate_agent.intermediate_node import IntermediateNode
    from piano_contract import codec

    node = IntermediateNode(context=ros_context,
                            parameter_overrides=[Parameter("proposal_timeout", value=0.2)])
    sent = []
    node.command_pub.publish = lambda msg: sent.append(codec.decode_command(msg))
    statuses = []
    node.health.pub.publish = lambda msg: statuses.extend(msg.status)
    try:
        record = codec.StepRecordWriter().fill(0, 0, 0, 100.0, 100.0, 0.0, False, False, False, False, False,
                                               True, False, 0.0, 0)
        node._on_step(record)
        for c in (0, 1, 3):
            node._proposal_callback(c)(codec.proposal_writer(c).fill(0, [2.0, 2.0, 2.5, 2.0]))
        node._on_direction(codec.PoseWriter().fill(0, 100.0, 100.0, 0.0))
        assert sent == []  # waits for corner2
        time.sleep(0.25)
        node._check_timeout()
        assert len(sent) == 1 and sent[0][0] == 0
        assert node.silent == {2}
        silent = [s for s in statuses if s.name.endswith(": proposals")]
        assert silent and silent[-1].level == codec_level("ERROR") and "corner2" in silent[-1].message
        # The next observation is decided at once, without waiting for the silent corner again.
        node._on_step(codec.StepRecordWriter().fill(10, 0, 1, 100.0, 100.0, 0.0, False, True, False, False,
                                                    False, True, False, 4.0, 0))
        for c in (0, 1, 3):
            node._proposal_callback(c)(codec.proposal_writer(c).fill(10, [2.0, 2.0, 2.0, 2.0]))
        node._on_direction(codec.PoseWriter().fill(10, 100.0, 100.0, 0.0))
        assert len(sent) == 2 and sent[1][0] == 10
        # It speaks again: waited for from then on.
        node._on_step(codec.StepRecordWriter().fill(20, 0, 2, 100.0, 100.0, 0.0, False, True, False, False,
                                                    False, True, False, 8.0, 0))
        node._proposal_callback(2)(codec.proposal_writer(2).fill(20, [2.0, 2.0, 2.0, 2.0]))
        assert node.silent == set()
        assert statuses[-1].name.endswith(": proposals") and statuses[-1].level == codec_level("OK")
    finally:
        node.destroy_node()


def codec_level(name: str) -> bytes:
    from piano_contract import health

    return getattr(health, name)
