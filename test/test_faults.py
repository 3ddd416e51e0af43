"""Faults of the node graph (docs/faults.md): a corner killed mid-run (with and without --respawn),
the simulator killed (clean stop, non-zero exit, saved tables, --resume), the training or intermediate
agent killed, the recorder stalled (waited for, the bag whole); in one process: the intermediate
agent's proposal_timeout rule and its /diagnostics,
a corner's command_timeout, interrupted.json and --resume of a batched run, user errors.

Tests that start the real nodes use the colcon install: run `. scripts/setup.sh` first.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import time
from pathlib import Path
from types import SimpleNamespace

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
ANSWERS = ["/piano/direction", "/piano/command", *(f"/piano/corner{i}/proposal" for i in range(4))]
DRAWN = ["/piano/pose", "/piano/footprint", "/piano/viz/rays"]  # the viz node's, one per observation


def _start(tmp_path: Path, *extra: str, episodes: int = 60) -> tuple[subprocess.Popen, Path, Path]:
    """A recorded run (bag in <out>/bag), up and stepping."""
    out = tmp_path / "run"
    err = tmp_path / "stderr.txt"
    command = _piano("run", *SHORT, "--episodes", str(episodes), "-o", str(out), *extra)
    process = _start_until_up(command, err, stdout=subprocess.PIPE, text=True)
    return process, out, err


def _drawn_stamp(msg) -> int:
    """A message's stamp; a MarkerArray's (the rays) is its markers'."""
    return _stamp(msg.markers[0] if hasattr(msg, "markers") else msg)


def _bag_is_whole(bag: Path, *, cut: bool = False, silent: tuple[str, ...] = ()) -> dict[str, list]:
    """The bag's messages by topic, after checking that both readers agree with metadata.yaml, that
    the observations have no gap (each follows the one before, from the run's first on) and that each
    one's answers and drawings are there, one each.

    cut: the run was stopped when a node died: the last observations' answers and drawings may be
    missing (their nodes were stopped), never one before them. silent: topics allowed to miss
    observations anywhere (a dead corner's proposals)."""
    messages = _rosbags_messages(bag)
    counts = _meta_counts(bag)
    assert {t: len(m) for t, m in messages.items()} == counts
    assert {t: len(m) for t, m in _mcap_messages(bag).items()} == counts
    _contiguous(_records(messages))
    stamps = sorted(_stamp(m) for m in messages["/piano/observation"])
    assert len(set(stamps)) == len(stamps)
    for topic in (*ANSWERS, *DRAWN):
        got = sorted(_drawn_stamp(m) for m in messages.get(topic, []))
        assert len(set(got)) == len(got), topic
        if topic in silent:
            assert set(got) <= set(stamps), topic
        elif cut:
            assert got == stamps[:len(got)] and len(got) >= len(stamps) - 3, (topic, len(got), len(stamps))
        else:
            assert got == stamps, topic
    return messages


def _proposal_statuses(messages: dict[str, list]) -> list[tuple[int, str]]:
    """(level, message) of the intermediate agent's `proposals` statuses on /diagnostics, in order."""
    arrays = sorted(messages.get("/diagnostics", []), key=_stamp)
    return [(int(s.level), s.message) for a in arrays for s in a.status if s.name.endswith(": proposals")]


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
    _wait_for(checkpoint.exists, 60, "corner2's first checkpoint (after 10 episodes)")
    time.sleep(0.3)
    victim = _node_pid(process, "corner2")
    os.kill(victim, signal.SIGKILL)
    code, stdout, text = _finish(process, err, timeout=180)  # a respawn stalls the lockstep for a few s
    assert code == 0, text[-3000:]
    died = [line for line in text.splitlines() if "node corner2 died (killed by signal 9)" in line]
    assert len(died) == 1, text[-3000:]  # one line says it
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 60 and summary["eval_episodes"] == 1  # the run finished: every episode
    assert summary["faults"][0]["node"] == "corner2"
    log = (out / "logs" / "intermediate_agent.log").read_text()
    assert "no proposal from corner2" in log  # the bounded wait, then deciding without it

    # The bag: every observation, each answered by a direction and a command (no gap across the kill);
    # corner2's proposals missing where it was silent, and there its bit in the command is 0.
    messages = _bag_is_whole(out / "bag", silent=("/piano/corner2/proposal",))
    with open(out / "metrics.csv", newline="") as f:  # every observation of every episode is in the bag
        assert len(_records(messages)) == sum(int(r["steps"]) + 1 for r in csv.DictReader(f))
    proposed = {_stamp(m) for m in messages["/piano/corner2/proposal"]}
    without = [m for m in messages["/piano/command"] if _stamp(m) not in proposed]
    told = [m for m in without if int(m.obstacle_near[2]) != 0]
    if not respawn:
        # A proposal sent as the corner was killed can reach the intermediate agent and not the recorder
        # (the writer died before its reliable resend to the recorder): at most that one has its bit.
        assert without and len(told) <= 1, [_stamp(m) for m in told]
    else:
        # The respawned corner's first proposals can reach the intermediate agent before the recorder has
        # matched the new writer (reliable, volatile: a reader that matches late misses what came
        # before; docs/faults.md): those commands hold its bit with no proposal in the bag. After them
        # its proposals are in the bag again.
        assert without and max(proposed) > max(_stamp(m) for m in without)
    statuses = _proposal_statuses(messages)
    assert any(level == 2 and "corner2" in message for level, message in statuses), statuses
    from piano_training.tables import load_tables

    q_tables, _, _ = load_tables(out / "tables.npz")
    if respawn:
        assert "respawned corner2 from its checkpoint" in died[0]
        assert statuses[-1][0] == 0  # it proposes again: the intermediate agent's status is back to OK
        start = np.load(out / "nodes" / "corner2_q.respawn1.npy")
        learned_before = start != 2.0
        assert learned_before.any()  # the checkpoint held learning
        assert (q_tables[2] != 2.0)[learned_before].all()  # the respawned node continued from it
        assert (q_tables[2] != start).any()  # and learned further after rejoining
        corner_log = (out / "logs" / "corner2.log").read_text()
        assert "respawned by the bringup" in corner_log and "starts from the Q table" in corner_log
        assert summary["faults"][0]["respawned"] == 1
        # Back in step for good: it answers every observation after its return, for more than a handful
        # (how many steps go by while it restarts depends on the machine's load: 1,039 of 1,891 once
        # beside the whole suite and a training job, so no share of the run is asserted).
        back = sorted(s for s in proposed if s > max(_stamp(m) for m in without))
        observed = sorted(_stamp(m) for m in messages["/piano/command"])
        assert len(back) >= 20 and back == [s for s in observed if s >= back[0]], (len(back), len(observed))
    else:
        assert "the run goes on without it" in died[0]
        assert statuses[-1][0] == 2  # silent to the end
        np.testing.assert_array_equal(q_tables[2], np.load(checkpoint))  # its last checkpoint
        assert summary["faults"][0].get("respawned") is None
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
def test_a_stalled_recorder_is_waited_for_and_the_bag_is_whole(tmp_path):
    """The recorder's process stopped (SIGSTOP) for 5 s mid-run, far longer than the writers' 1,000
    unacknowledged samples last at this speed: the simulator holds the next observation while it is
    more than recorder_lead steps ahead of what the recorder took, so nothing is dropped, and the run
    goes on when the recorder does (without the hold the bag missed messages)."""
    process, out, err = _start(tmp_path, episodes=200)
    recorder = next(p for p in _children_of(process.pid) if "recorder_with_viz" in _cmdline(p))
    time.sleep(2.0)  # stepping
    os.kill(recorder, signal.SIGSTOP)
    try:
        time.sleep(5.0)
    finally:
        os.kill(recorder, signal.SIGCONT)
    code, _, text = _finish(process, err, timeout=240)
    assert code == 0, text[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["bag_missing"] == {} and "the bag misses" not in text, text[-3000:]
    messages = _bag_is_whole(out / "bag")
    with open(out / "metrics.csv", newline="") as f:
        assert len(_records(messages)) == sum(int(r["steps"]) + 1 for r in csv.DictReader(f))
    log = (out / "logs" / "piano_sim.log").read_text()
    held = [line for line in log.splitlines() if "held for the recorder" in line]
    assert held, log[-2000:]


@needs_graph
def test_killed_simulator_stops_cleanly_and_resumes(tmp_path):
    process, out, err = _start(tmp_path, episodes=400)
    _wait_for(lambda: (out / "nodes" / "corner0_q.checkpoint.npy").exists(), 60, "a first checkpoint")
    children = _children_of(process.pid)
    os.kill(_node_pid(process, "piano_sim"), signal.SIGKILL)
    code, _, text = _finish(process, err, timeout=60)
    assert code == 1, text[-3000:]
    last = text.strip().splitlines()[-1]
    assert "node piano_sim died (killed by signal 9)" in last and "--resume" in last
    assert [p for p in children if _alive(p)] == []
    record = json.loads((out / "interrupted.json").read_text())
    assert record["episodes_done"] >= 10 and "piano_sim" in record["error"]
    assert record["envs"] == 1 and record["episodes_finished"] == record["episodes_done"]
    assert (out / "bag" / "metadata.yaml").exists()  # the recorder finished the bag on SIGINT
    messages = _bag_is_whole(out / "bag", cut=True)  # every observation the simulator published
    assert max(e for e, _ in _records(messages)) >= record["episodes_done"] - 1
    for i in range(4):  # the survivors saved their tables on SIGINT
        assert (out / "nodes" / f"corner{i}_q.npy").exists()
    assert (out / "nodes" / "training_tables.npz").exists()
    saved = np.load(out / "nodes" / "corner1_q.npy")

    resumed = tmp_path / "resumed"
    command = _piano("run", *SHORT, "--episodes", str(record["episodes_done"] + 5), "--resume", str(out),
                     "-o", str(resumed), "--no-record")
    done = subprocess.run(command, env=_graph_env(), capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-3000:]
    assert f"after {record['episodes_done']} episodes: 5 training episodes to go" in done.stderr
    summary = json.loads((resumed / "summary.json").read_text())
    assert summary["episodes"] == 5
    from piano_training.tables import load_tables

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
    _wait_for(lambda: (out / "nodes" / "corner0_q.checkpoint.npy").exists(), 60, "a first checkpoint")
    children = _children_of(process.pid)
    os.kill(_node_pid(process, victim), signal.SIGKILL)
    code, _, text = _finish(process, err, timeout=60)
    assert code == 1, text[-3000:]
    last = text.strip().splitlines()[-1]
    assert f"node {victim} died (killed by signal 9)" in last and "--resume" in last
    assert [p for p in children if _alive(p)] == []
    record = json.loads((out / "interrupted.json").read_text())
    assert victim in record["error"] and record["episodes_done"] >= 10
    for i in range(4):
        assert (out / "nodes" / f"corner{i}_q.npy").exists()
    assert (out / "bag" / "metadata.yaml").exists()
    _bag_is_whole(out / "bag", cut=True)


def test_resume_of_a_folder_that_is_not_a_run(tmp_path):
    from piano_bringup.cli import main

    (tmp_path / "empty").mkdir()
    assert main(["run", "open", "--resume", str(tmp_path / "empty"), "-o", str(tmp_path / "o")]) == 2
    assert main(["run", "open", "--resume", str(tmp_path / "nothing"), "-o", str(tmp_path / "o")]) == 2


def test_respawn_needs_separate_processes(tmp_path, capsys):
    from piano_bringup.cli import main

    assert main(["run", "open", "--respawn", "--composed", "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--respawn" in err[0] and "--composed" in err[0]


def test_interrupted_batched_run_resumes_the_episodes_every_copy_did(tmp_path):
    """interrupted.json of a run of 3 copies counts the training episodes every copy completed;
    --resume runs the rest on each copy, from the tables the nodes saved (a finished run: from its
    summary, per copy too)."""
    from dataclasses import replace

    from piano_bringup.faults import INTERRUPTED, resume_tables, write_interrupted
    from piano_training.tables import load_tables
    from piano_training.trainer import RunConfig

    config = replace(RunConfig(), episodes=20, envs=3)
    results = [SimpleNamespace(phase="train", copy=c, episode=e)
               for c, done in ((0, 7), (1, 5), (2, 6)) for e in range(done)]
    run = tmp_path / "run"
    (run / "nodes").mkdir(parents=True)
    write_interrupted(run, "node piano_sim died", len(results), config, results)
    record = json.loads((run / INTERRUPTED).read_text())
    assert (record["episodes_done"], record["episodes_finished"], record["envs"]) == (5, 18, 3)
    assert record["config"]["envs"] == 3
    q1 = np.full((15552, 4), 1.5)
    np.save(run / "nodes" / "corner1_q.checkpoint.npy", q1)  # died before its final save: its checkpoint
    path, parts, done, notes = resume_tables(run, tmp_path / "again", "open")
    assert (parts, done) == ("corners", 5)
    assert any("corner0 had saved nothing" in n for n in notes)
    q_tables, _, meta = load_tables(path)
    np.testing.assert_array_equal(q_tables[1], q1)
    assert meta["episodes_before"] == 5 and meta["resumed_from"] == str(run)

    finished = tmp_path / "finished"
    finished.mkdir()
    (finished / "summary.json").write_text(json.dumps({"episodes": 60, "envs": 3}))
    assert resume_tables(finished, tmp_path / "again2", "open")[2] == 20


# -- the rules, in one process ---------------------------------------------------------------------

PERIOD = 10_000_000  # ns: 0.01 s of sim time per observation


@pytest.fixture
def ros_context():
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


def _observation(k: int, step: int, *, final: bool = False, done: bool = False):
    """Observation k (stamp k * PERIOD) of one copy, at step `step` of episode 0, learning."""
    from piano_contract import codec

    def one(value, dtype=float):
        return np.array([value], dtype=dtype)

    def flag(value):
        return one(value, bool)

    index = one(0, np.int64)
    batch = codec.ObservationBatch(
        k * PERIOD, done, index, index, one(step, np.int64), one(100.0 + 4 * step), one(100.0), one(0.0),
        flag(False), flag(step > 0), flag(False), flag(final), flag(False), flag(True), one(4.0 * step),
        one(0, np.int64), np.full((1, 4, 5), np.inf, dtype=np.float32))
    return codec.ObservationWriter().fill(batch)


def _proposal(corner: int, k: int, bit: int, q_clear, q_near):
    from piano_contract import codec

    return codec.ProposalWriter(corner).fill(k * PERIOD, np.array([0]), np.array([bit], dtype=np.uint8),
                                             np.array([q_clear]), np.array([q_near]))


def _direction(k: int, direction: float = 0.0):
    from piano_contract import codec

    return codec.DirectionWriter().fill(k * PERIOD, np.array([0]), np.array([direction]))


def _command(k: int, push=(0, 0, 0, 0), near=(0, 0, 0, 0)):
    from piano_contract import codec

    return codec.CommandWriter().fill(k * PERIOD, np.array([0]), np.array([push], dtype=np.uint8),
                                      np.array([near], dtype=np.uint8))


# Corner 0 tells bit 1; its rows differ by state, so the bits its peers tell decide which one counts.
ROWS = {0: ([1.0, 2.0, 3.0, 4.0], [4.0, 3.0, 2.0, 1.0], 1),
        1: ([2.0, 2.0, 2.5, 2.0], [2.0, 2.6, 2.0, 2.0], 0),
        3: ([2.2, 2.0, 2.0, 2.0], [2.0, 2.0, 2.0, 2.7], 0)}


def _intermediate(context, name: str, timeout: float):
    from rclpy.parameter import Parameter

    from intermediate_agent.intermediate_node import IntermediateNode
    from piano_contract import codec

    node = IntermediateNode(context=context, node_name=name,
                            parameter_overrides=[Parameter("proposal_timeout", value=timeout)])
    sent: list = []
    node.command_pub.publish = lambda msg: sent.append(codec.decode_command(msg))
    statuses: list = []
    node.health.pub.publish = lambda msg: statuses.extend(msg.status)
    return node, sent, statuses


def test_intermediate_decides_without_a_silent_corner(ros_context):
    """Three proposals and the direction, no fourth: after proposal_timeout, the command of the rule
    (the silent corner's bit 0 and its Q-values all zeros: the command a corner proposing exactly that
    gets); the next observations without waiting; waited for again once it speaks."""
    from piano_contract import health

    node, sent, statuses = _intermediate(ros_context, "intermediate_agent", 0.2)
    reference, expected, _ = _intermediate(ros_context, "reference", 60.0)
    try:
        for target in (node, reference):
            target._on_observation(_observation(0, 0))
            for c, (clear, near, bit) in ROWS.items():
                target._proposal_callback(c)(_proposal(c, 0, bit, clear, near))
            target._on_direction(_direction(0))
        reference._proposal_callback(2)(_proposal(2, 0, 0, [0.0] * 4, [0.0] * 4))
        assert sent == [] and len(expected) == 1  # the node waits for corner2
        time.sleep(0.25)
        node._check_timeout()
        assert len(sent) == 1 and sent[0].stamp == 0
        np.testing.assert_array_equal(sent[0].push, expected[0].push)
        np.testing.assert_array_equal(sent[0].obstacle_near, [[True, False, False, False]])  # corner2: 0
        assert node.silent == {2}
        silent = [s for s in statuses if s.name.endswith(": proposals")]
        assert silent and silent[-1].level == health.ERROR and "corner2" in silent[-1].message
        assert {v.key: v.value for v in silent[-1].values}["silent"] == "corner2"
        # The next observation is decided at once, without waiting for the silent corner again.
        node._on_observation(_observation(1, 1))
        for c, (clear, near, bit) in ROWS.items():
            node._proposal_callback(c)(_proposal(c, 1, bit, clear, near))
        node._on_direction(_direction(1))
        assert len(sent) == 2 and sent[1].stamp == PERIOD
        # It speaks again (bit 1): the status is OK, and it is waited for from then on.
        node._on_observation(_observation(2, 2))
        node._proposal_callback(2)(_proposal(2, 2, 1, [2.0] * 4, [2.0] * 4))
        assert node.silent == set()
        assert statuses[-1].name.endswith(": proposals") and statuses[-1].level == health.OK
        for c, (clear, near, bit) in ROWS.items():
            node._proposal_callback(c)(_proposal(c, 2, bit, clear, near))
        assert len(sent) == 2  # the direction is not in yet
        node._on_direction(_direction(2))
        assert len(sent) == 3
        np.testing.assert_array_equal(sent[2].obstacle_near, [[True, False, True, False]])
        assert node.rejects.total == 0
    finally:
        node.destroy_node()
        reference.destroy_node()


def test_corner_gives_up_a_lost_command_and_goes_on(ros_context, tmp_path):
    """A corner (e.g. respawned, its command subscription not matched yet) that misses the command of
    the observation it proposed on: once a later observation is in, after command_timeout it learns
    nothing from that step and proposes on the later one; the run's last command lost: after
    command_timeout it saves its table all the same."""
    from rclpy.parameter import Parameter

    from learning_agents.corner_node import CornerNode
    from piano_contract import codec

    out = tmp_path / "corner1_q.npy"
    node = CornerNode(context=ros_context, parameter_overrides=[
        Parameter("corner", value=1), Parameter("command_timeout", value=0.05),
        Parameter("tables_out", value=str(out))])
    sent: list = []
    node.proposal_pub.publish = lambda msg: sent.append(codec.decode_proposal(msg))
    try:
        node._on_observation(_observation(0, 0))
        assert [p.stamp for p in sent] == [0]
        node._check_timeout()
        assert len(sent) == 1  # no later observation yet: the command may still come
        node._on_observation(_observation(1, 1))
        assert len(sent) == 1  # waits for the command of observation 0
        time.sleep(0.1)
        node._check_timeout()
        assert [p.stamp for p in sent] == [0, PERIOD]  # gave it up, proposed on observation 1
        assert not node.batch.armed.any()  # and learns nothing across the gap
        node._on_command(_command(0))  # too late: not the awaited observation's, ignored
        assert node.proposed is not None and node.proposed.stamp == PERIOD
        node._on_command(_command(1, push=(0, 2, 0, 0)))
        assert node.proposed is None and node.batch.armed.all()  # learns from step 1 on
        node._on_observation(_observation(2, 2, final=True, done=True))
        assert [p.stamp for p in sent][-1] == 2 * PERIOD
        time.sleep(0.1)
        assert not out.exists()
        node._check_timeout()  # the command answering the done observation never came
        assert out.exists() and node.proposed is None
        assert node.rejects.total == 0
    finally:
        node.destroy_node()


def test_a_corner_behind_catches_up_on_the_commands_of_later_observations(ros_context):
    """A respawned corner whose first observations were decided without it (silent for the intermediate
    agent) hears their commands before, or while, it works through them: it skips what is decided and
    proposes on the first observation not decided yet, at once (not one command_timeout per
    observation, which would leave it behind for good: each of its proposals stale, each making the
    intermediate agent wait proposal_timeout again)."""
    from rclpy.parameter import Parameter

    from learning_agents.corner_node import CornerNode
    from piano_contract import codec

    node = CornerNode(context=ros_context, parameter_overrides=[Parameter("corner", value=2)])
    sent: list = []
    node.proposal_pub.publish = lambda msg: sent.append(codec.decode_proposal(msg))
    try:
        node._on_command(_command(0))  # observation 0 decided without it, before it reached it
        node._on_observation(_observation(0, 0))
        assert sent == []  # nothing to answer: decided
        node._on_observation(_observation(1, 1))
        assert [p.stamp for p in sent] == [PERIOD]
        for k in (2, 3, 4):
            node._on_observation(_observation(k, k))  # queued behind the command of 1
        node._on_command(_command(3))  # 1, 2 and 3 decided without it
        assert [p.stamp for p in sent] == [PERIOD, 4 * PERIOD]  # at once
        assert not node.batch.armed.any()  # not learning across the gap
        node._on_command(_command(4, push=(0, 0, 1, 0)))
        assert node.proposed is None and node.batch.armed.all()  # in step again, learning
        node._on_observation(_observation(5, 5))
        assert [p.stamp for p in sent][-1] == 5 * PERIOD
        assert node.rejects.total == 0
    finally:
        node.destroy_node()
