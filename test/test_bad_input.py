"""Bad input everywhere (docs/faults.md, "Bad input"): every case of the doc's table, walked here.

CASES is the table: (id, where, input, what it gets). test_doc_table_is_cases checks that the
doc shows exactly these rows; each case then runs. Messages go straight into the nodes' callbacks
(in-process, no DDS): dropped, counted with the reason the table gives, and the count is on the node's
/diagnostics status (and, once per node, on /diagnostics through the middleware).
"""

from __future__ import annotations

import math
import os
import random
import re
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PERIOD = 100_000_000  # ns: the simulator's default step_period, 0.1 s

CASES = [
    ("observation-length", "message", "an observation with 19 ranges for its one copy",
     "dropped, counted: ranges has 19 values, expected 20"),
    ("observation-nan", "message", "an observation with a range NaN",
     "dropped, counted: ranges holds NaN or negative values"),
    ("observation-negative", "message", "an observation with a range -1",
     "dropped, counted: ranges holds NaN or negative values"),
    ("observation-pose", "message", "an observation with x = inf",
     "dropped, counted: x holds NaN or infinite values"),
    ("observation-flag", "message", "an observation with collided = 2",
     "dropped, counted: collided must hold 0 or 1, got 2"),
    ("observation-batch", "message", "an observation of 2 copies with 1 value of x",
     "dropped, counted: x has 1 values, expected 2"),
    ("observation-copy", "message", "an observation of copies 1, 0",
     "dropped, counted: copy must be strictly ascending"),
    ("observation-empty", "message", "an observation of no copy",
     "dropped, counted: copy is empty: a message holds at least one copy of the world"),
    ("observation-envs", "message", "an observation of copy 1 to a node of envs = 1",
     "dropped, counted: copy 1 is outside the batch of envs = 1"),
    ("observation-stale", "message", "an observation stamped as the last one",
     "dropped, counted: stamp ... is not after the last observation's"),
    ("proposal-length", "message", "a proposal with 3 Q-values for its one copy",
     "dropped, counted: q_clear has 3 values, expected 4"),
    ("proposal-inf", "message", "a proposal with an infinite Q-value",
     "dropped, counted: q_near holds NaN or infinite values"),
    ("proposal-corner", "message", "a proposal of corner 4",
     "dropped, counted: corner must be 0, 1, 2 or 3, got 4"),
    ("proposal-topic", "message", "corner 2's proposal on corner 3's topic",
     "dropped, counted: corner 2 on corner 3's topic"),
    ("proposal-stale", "message", "a proposal stamped with an observation already decided",
     "dropped, counted: stamp ... is of an observation already decided"),
    ("direction-inf", "message", "a direction of +inf", "dropped, counted: direction holds infinite values"),
    ("direction-length", "message", "a direction of 2 values for one copy",
     "dropped, counted: direction has 2 values, expected 1"),
    ("command-early", "message", "a command before /piano/start",
     "dropped, counted: no command expected now"),
    ("command-stamp", "message", "a command stamped with another step",
     "dropped, counted: stamp ... is not the current observation's"),
    ("command-copies", "message", "a command of copies the observation does not hold",
     "dropped, counted: copies [...] are not the observation's [...]"),
    ("command-push", "message", "a command with push 4",
     "dropped, counted: push of corner 0 (copy 0) must be 0, 1, 2 or 3, got 4"),
    ("command-bit", "message", "a command with a bit 2",
     "dropped, counted: obstacle_near must hold 0 or 1, got 2"),
    ("map-size", "message", "a map with a cell too few",
     "dropped, counted: map data has ... cells, expected ..."),
    ("param-range", "parameter", "corner = 7",
     "exit 2: parameter corner = 7 refused: must be an integer in 0..3"),
    ("param-type", "parameter", "max_steps = 'many'", "exit 2: parameter max_steps = 'many' refused"),
    ("param-timeout", "parameter", "proposal_timeout = 0.0",
     "exit 2: parameter proposal_timeout = 0.0 refused: must be a number in [0.01, 3600]"),
    ("param-command-timeout", "parameter", "command_timeout = 0.0",
     "exit 2: parameter command_timeout = 0.0 refused: must be a number in [0.01, 3600]"),
    ("param-envs", "parameter", "envs = 0",
     "exit 2: parameter envs = 0 refused: must be an integer in 1..65535"),
    ("param-tables", "parameter", "tables_in = a file that is not .npy",
     "exit 2: parameter tables_in = ... refused: cannot read a .npy table"),
    ("world-missing", "file", "piano check no_such.yaml", "exit 2, one line naming the file"),
    ("world-yaml", "file", "piano check of a file that is not YAML", "exit 2, one line naming the file"),
    ("world-lengths", "file", "piano check of a scenario whose step (25) is longer than the object's width",
     "exit 2: ...: lengths.step_length: a step of 25 is longer than the object's width 20"),
    ("tables-file", "file", "piano train open --init of a file that is not a tables file",
     "exit 2: ...: not a readable tables file"),
    ("cli-negative", "command line", "piano train open --episodes -1",
     "exit 2: argument --episodes: must be at least 0"),
    ("cli-length", "command line", "piano train open --sensor-range 2",
     "exit 2: --sensor-range: the sensor range 2 is shorter than a step (4)"),
    ("cli-external", "command line", "piano run open --external corner9",
     "exit 2: --external: unknown node 'corner9'"),
    ("cli-resume", "command line", "piano run open --resume no_such_dir",
     "exit 2: --resume: ...: no such run folder"),
]


def _doc_rows() -> list[tuple[str, str, str, str]]:
    text = (ROOT / "docs" / "faults.md").read_text()
    rows = []
    for line in text.splitlines():
        m = re.match(r"^\| `([a-z-]+)` \| (.*?) \| (.*?) \| (.*?) \|$", line)
        if m:
            rows.append(tuple(c.replace("\\|", "|").strip("`") for c in m.groups()))
    return rows


def test_doc_table_is_cases():
    wanted = "\n".join(f"| `{c[0]}` | {c[1]} | {c[2]} | {c[3]} |" for c in CASES)
    assert _doc_rows() == [tuple(c) for c in CASES], f"docs/faults.md's table should read:\n{wanted}"


# -- messages ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ros_context():
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


def _node(kind: str, context, **parameters):
    from rclpy.parameter import Parameter

    overrides = [Parameter(k, value=v) for k, v in parameters.items()]
    if kind == "sim":
        from piano_sim.sim_node import SimNode

        return SimNode(context=context, parameter_overrides=[Parameter("scenario", value="open"), *overrides])
    if kind == "corner":
        from learning_agents.corner_node import CornerNode

        return CornerNode(context=context, parameter_overrides=[Parameter("corner", value=0), *overrides])
    if kind == "training":
        from training_agent.training_node import TrainingNode

        return TrainingNode(context=context, parameter_overrides=overrides)
    from intermediate_agent.intermediate_node import IntermediateNode

    return IntermediateNode(context=context, parameter_overrides=overrides)


def observation(copy=(0,), stamp=0, final=False, **changes):
    """A valid observation message of the copies (every value plausible), then `changes` set on it."""
    from piano_contract import codec

    copy = np.asarray(copy, dtype=np.int64)
    n = len(copy)
    zeros, flags = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=bool)
    batch = codec.ObservationBatch(stamp, False, copy, zeros, zeros, np.full(n, 100.0), np.full(n, 100.0),
                                   np.zeros(n), flags, flags, flags, np.full(n, final), flags, ~flags,
                                   np.zeros(n), zeros, np.full((n, 4, 5), np.inf, dtype=np.float32))
    msg = codec.ObservationWriter().fill(batch)
    for field, value in changes.items():
        setattr(msg, field, value)
    return msg


def _with(msg, **changes):
    for field, value in changes.items():
        setattr(msg, field, value)
    return msg


def proposal(of, stamp=0, copy=(0,), **changes):
    """A valid proposal of corner `of`, then `changes` set on it."""
    from piano_contract import codec

    n = len(copy)
    msg = codec.ProposalWriter(of).fill(stamp, np.asarray(copy), np.zeros(n), np.full((n, 4), 2.0),
                                            np.full((n, 4), 2.0))
    for field, value in changes.items():
        setattr(msg, field, value)
    return msg


def direction(stamp=0, copy=(0,), values=None):
    from piano_contract import codec

    values = np.zeros(len(copy)) if values is None else np.asarray(values, dtype=np.float64)
    msg = codec.DirectionWriter().fill(stamp, np.asarray(copy), np.zeros(len(copy)))
    msg.direction = values.tolist()
    return msg


def command(stamp=0, copy=(0,), **changes):
    from piano_contract import codec

    n = len(copy)
    msg = codec.CommandWriter().fill(stamp, np.asarray(copy), np.zeros((n, 4)), np.zeros((n, 4)))
    for field, value in changes.items():
        setattr(msg, field, value)
    return msg


def _started(node):
    """The simulator after /piano/start: observation 0 published, its command awaited."""
    from std_srvs.srv import Trigger

    assert node._on_start(Trigger.Request(), Trigger.Response()).success


def _decided(node):
    """The intermediate agent after it decided the observation of t_0 (final: no push)."""
    node._on_observation(observation(final=True))
    node._on_direction(direction(values=[math.nan]))
    for i in range(4):
        node._proposal_callback(i)(proposal(i))
    assert node.last_decided == 0


def _map(bad: bool):
    from piano_contract import codec
    from piano_sim.world import load

    msg = codec.map_message(load("open").map)
    if bad:
        msg.data = msg.data[:-1]
    return msg


def _message_case(case_id: str):
    """-> [(node kind, callback: node -> function, message, topic counted, set-up: node -> None)]."""
    from piano_contract import names

    obs = names.OBSERVATION_TOPIC

    def on(attr, *args):
        return lambda node: getattr(node, attr)(*args) if args else getattr(node, attr)

    none = None
    on_obs, on_cmd, on_dir = on("_on_observation"), on("_on_command"), on("_on_direction")
    cmd, dirs = names.COMMAND_TOPIC, names.DIRECTION_TOPIC
    cases = {
        "observation-length": [("corner", on_obs, observation(ranges=[1.0] * 19), obs, none)],
        "observation-nan": [("corner", on_obs, observation(ranges=[math.nan] + [1.0] * 19), obs, none)],
        "observation-negative": [("training", on_obs, observation(ranges=[1.0] * 19 + [-1.0]), obs, none)],
        "observation-pose": [("training", on_obs, observation(x=[math.inf]), obs, none)],
        "observation-flag": [("intermediate", on_obs, observation(collided=[2]), obs, none)],
        "observation-batch": [("corner", on_obs, observation(copy=(0, 1), x=[1.0]), obs, none)],
        "observation-copy": [("training", on_obs, _with(observation(copy=(0, 1)), copy=[1, 0]), obs, none)],
        "observation-empty": [("intermediate", on_obs, observation(copy=()), obs, none)],
        "observation-envs": [(kind, on_obs, observation(copy=(0, 1)), obs, none)
                             for kind in ("corner", "training", "intermediate")],
        "observation-stale": [("training", on_obs, observation(stamp=PERIOD), obs,
                               lambda node: node._on_observation(observation(stamp=PERIOD)))],
        "proposal-length": [("intermediate", on("_proposal_callback", 2), proposal(2, q_clear=[1.0] * 3),
                             names.proposal_topic(2), none)],
        "proposal-inf": [("intermediate", on("_proposal_callback", 2),
                          proposal(2, q_near=[2.0, math.inf, 2.0, 2.0]), names.proposal_topic(2), none)],
        "proposal-corner": [("intermediate", on("_proposal_callback", 1), proposal(1, corner=4),
                             names.proposal_topic(1), none)],
        "proposal-topic": [("intermediate", on("_proposal_callback", 3), proposal(2), names.proposal_topic(3),
                            none)],
        "proposal-stale": [("intermediate", on("_proposal_callback", 3), proposal(3), names.proposal_topic(3),
                            _decided)],
        "direction-inf": [("intermediate", on_dir, direction(values=[math.inf]), dirs, none)],
        "direction-length": [("intermediate", on_dir, direction(values=[0.0, 1.0]), dirs, none)],
        "command-early": [("sim", on_cmd, command(), cmd, none)],
        "command-stamp": [("sim", on_cmd, command(stamp=5 * PERIOD), cmd, _started)],
        "command-copies": [("sim", on_cmd, command(copy=(0, 1)), cmd, _started)],
        "command-push": [(kind, on_cmd, command(push=[4, 0, 0, 0]), cmd, prepare)
                         for kind, prepare in (("sim", _started), ("corner", none))],
        "command-bit": [("corner", on_cmd, command(obstacle_near=[0, 0, 2, 0]), cmd, none)],
        "map-size": [("training", on("_on_map"), _map(bad=True), names.MAP_TOPIC, none)],
    }
    return cases[case_id]


class _Said:
    """A logger that keeps what Rejects says."""

    def __init__(self):
        self.lines: list[str] = []

    def warning(self, message, **kwargs):
        self.lines.append(message)


def _expect_reason(case, line: str) -> None:
    expected = case[3].removeprefix("dropped, counted: ")
    for part in re.split(r"\s*\.\.\.\s*|\s*\[\.\.\.\]\s*", expected):
        assert part in line, (part, line)


@pytest.mark.parametrize("case", [c for c in CASES if c[1] == "message"], ids=lambda c: c[0])
def test_bad_message_is_dropped_and_counted(case, ros_context):
    for kind, callback, msg, topic, prepare in _message_case(case[0]):
        node = _node(kind, ros_context)
        try:
            if prepare is not None:
                prepare(node)
            said = node.rejects._logger = _Said()
            before = node.rejects.by_topic[topic]
            callback(node)(msg)  # does not raise
            assert node.rejects.by_topic[topic] == before + 1, kind
            assert len(said.lines) == 1, said.lines
            assert f"dropped a message on {topic} ({before + 1} so far): " in said.lines[0]
            _expect_reason(case, said.lines[0])
            status = node.health.statuses()[0]
            assert status.name == f"{node.get_name()}: messages" and status.level != b"\x00"
            assert {kv.key: kv.value for kv in status.values}[topic] == str(before + 1)
        finally:
            node.destroy_node()


def test_good_messages_are_not_counted(ros_context):
    """The messages the cases spoil, unspoiled, are taken: the counts above are of the spoiling alone."""
    corner, training, inter = (_node(k, ros_context) for k in ("corner", "training", "intermediate"))
    try:
        corner._on_observation(observation())
        corner._on_command(command())
        training._on_map(_map(bad=False))
        training._on_observation(observation())
        inter._on_observation(observation())
        inter._on_direction(direction())
        for i in range(4):
            inter._proposal_callback(i)(proposal(i))
        assert corner.rejects.total == training.rejects.total == inter.rejects.total == 0
        assert inter.last_decided == 0 and training.last_stamp == 0
    finally:
        for node in (corner, training, inter):
            node.destroy_node()


def test_an_observation_of_a_copy_outside_envs_is_dropped_by_every_agent(ros_context):
    """envs = 4: copies 0..3 are taken, a batch holding copy 4 is dropped whole, by the three agents."""
    for kind in ("corner", "training", "intermediate"):
        node = _node(kind, ros_context, envs=4)
        try:
            said = node.rejects._logger = _Said()
            node._on_observation(observation(copy=(0, 1, 2, 3)))
            assert node.rejects.total == 0, (kind, said.lines)
            node._on_observation(observation(copy=(1, 4), stamp=PERIOD))
            assert node.rejects.by_topic["/piano/observation"] == 1, kind
            assert "copy 4 is outside the batch of envs = 4" in said.lines[0]
        finally:
            node.destroy_node()


@pytest.mark.parametrize("kind", ["sim", "corner", "training", "intermediate"])
def test_drop_counts_reach_diagnostics(kind):
    """Through the middleware: the node's /diagnostics status names the topic and its count."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor

    from piano_contract import health, names

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=random.randint(100, 200))
    node = _node(kind, context)
    listener = rclpy.create_node(f"diagnostics_listener_{random.randint(0, 10**9)}", context=context)
    got = []
    listener.create_subscription(DiagnosticArray, health.DIAGNOSTICS_TOPIC, got.append,
                                 health.DIAGNOSTICS_QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(listener)
    try:
        if kind == "sim":
            topic, bad = names.COMMAND_TOPIC, lambda: node._on_command(command(push=[9, 0, 0, 0]))
        elif kind == "training":
            topic, bad = names.MAP_TOPIC, lambda: node._on_map(_map(bad=True))
        elif kind == "intermediate":
            topic, bad = names.DIRECTION_TOPIC, lambda: node._on_direction(direction(values=[-math.inf]))
        else:
            topic, bad = names.OBSERVATION_TOPIC, lambda: node._on_observation(observation(copy=(0, 3)))
        node.rejects._logger = None
        bad()
        bad()

        def counted():
            for msg in got:
                for status in msg.status:
                    values = {kv.key: kv.value for kv in status.values}
                    if status.name == f"{node.get_name()}: messages" and values.get(topic) == "2":
                        return status
            return None

        end = time.monotonic() + 10.0
        while counted() is None and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        status = counted()
        assert status is not None, [m.status for m in got]
        assert status.level == health.WARN and status.message == "2 malformed message(s) dropped"
    finally:
        executor.shutdown()
        node.destroy_node()
        listener.destroy_node()
        rclpy.try_shutdown(context=context)


# -- parameters -------------------------------------------------------------------------------------
def _parameter_case(case_id: str, tmp_path) -> tuple[str, dict]:
    if case_id == "param-range":
        return "corner", {"corner": 7}
    if case_id == "param-type":
        return "corner", {"max_steps": "many"}
    if case_id == "param-timeout":
        return "intermediate", {"proposal_timeout": 0.0}
    if case_id == "param-command-timeout":
        return "corner", {"command_timeout": 0.0}
    if case_id == "param-envs":
        return "training", {"envs": 0}
    bad = tmp_path / "q.npy"
    bad.write_text("not a table")
    return "corner", {"tables_in": str(bad)}


@pytest.mark.parametrize("case", [c for c in CASES if c[1] == "parameter"], ids=lambda c: c[0])
def test_bad_parameter_is_refused_in_one_line(case, ros_context, tmp_path):
    from piano_contract import runtime

    kind, parameters = _parameter_case(case[0], tmp_path)
    with pytest.raises(runtime.ParameterError) as info:
        _node(kind, ros_context, **parameters)
    message = str(info.value)
    assert "\n" not in message
    expected = case[3].removeprefix("exit 2: ")
    head, _, tail = expected.partition(" ... ")
    assert message.startswith(head) and tail in message, message


@pytest.mark.parametrize("package, executable, args, word", [
    ("learning_agents", "corner_node", ["-p", "corner:=7"], "parameter corner = 7 refused"),
    ("learning_agents", "corner_node", ["-p", "envs:=0"], "parameter envs = 0 refused"),
    ("piano_sim", "sim_node", ["-p", "scenario:=open", "-p", "envs:=0"], "parameter envs = 0 refused"),
    ("training_agent", "training_node", ["-p", "envs:=70000"], "parameter envs = 70000 refused"),
    ("intermediate_agent", "intermediate_node", ["-p", "envs:=0"], "parameter envs = 0 refused"),
])
def test_bad_parameter_exits_2_without_traceback(package, executable, args, word):
    from piano_bringup import launcher

    try:
        exe = launcher.executable_path(package, executable)
    except launcher.LaunchError:
        pytest.skip("node executables not installed: . scripts/setup.sh")
    done = subprocess.run(
        [str(exe), "--ros-args", *args],
        capture_output=True,
        text=True,
        timeout=60,
        env={**launcher.ros_environment(), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"},
    )
    out = (done.stdout + done.stderr).strip()
    assert done.returncode == 2, out
    assert "Traceback" not in out
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) == 1 and word in lines[0] and "FATAL" in lines[0], out


# -- files and the command line -----------------------------------------------------------------------
@pytest.mark.parametrize("case", [c for c in CASES if c[1] in ("file", "command line")], ids=lambda c: c[0])
def test_bad_file_or_argument_is_one_line(case, tmp_path, capsys, monkeypatch):
    from piano_bringup.cli import main

    monkeypatch.chdir(tmp_path)
    if case[0] == "world-missing":
        argv = ["check", "no_such.yaml"]
    elif case[0] == "world-yaml":
        (tmp_path / "bad.yaml").write_text("map: [unclosed\n")
        argv = ["check", "bad.yaml"]
    elif case[0] == "world-lengths":
        from piano_sim.world import worlds_dir

        (tmp_path / "bad.yaml").write_text(f"map: {worlds_dir() / 'maps' / 'open.yaml'}\n"
                                           "start: {x: 40.0, y: 40.0}\ngoal: {x: 160.0, y: 160.0}\n"
                                           "lengths: {step_length: 25.0}\n")
        argv = ["check", "bad.yaml"]
    elif case[0] == "tables-file":
        np.save(tmp_path / "t.npy", np.zeros(3))
        (tmp_path / "t.npz").write_bytes(b"not a zip")
        argv = ["train", "open", "--episodes", "1", "--init", "t.npz", "--no-progress", "--no-pictures"]
    elif case[0] == "cli-negative":
        argv = ["train", "open", "--episodes", "-1"]
    elif case[0] == "cli-length":
        argv = ["train", "open", "--sensor-range", "2"]
    elif case[0] == "cli-external":
        argv = ["run", "open", "--external", "corner9"]
    else:
        argv = ["run", "open", "--resume", "no_such_dir"]
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "Traceback" not in err[0], err
    expected = case[3].removeprefix("exit 2: ")
    if case[0].startswith("world"):
        assert "no_such.yaml" in err[0] or "bad.yaml" in err[0]
        if case[0] == "world-lengths":
            assert expected.split("...: ")[1] in err[0], err[0]
    else:
        for part in expected.split("..."):
            assert part.strip(" :") in err[0], (part, err[0])
