"""Bad input everywhere (docs/faults.md, "Bad input"): every case of the doc's table, walked here.

CASES is the table: (id, where, input, what it gets). test_doc_table_is_cases checks that the
doc shows exactly these rows; each case then runs. Messages go straight into the nodes' callbacks
(in-process, no DDS): dropped, counted, and the count is on the node's /diagnostics status.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

CASES = [
    ("scan-length", "message", "a scan with 4 ranges", "dropped, counted: ranges has 4 values, expected 5"),
    ("scan-nan", "message", "a scan range NaN", "dropped, counted: ranges holds NaN or negative values"),
    (
        "step-nan",
        "message",
        "a step record with x = inf",
        "dropped, counted: position holds NaN or infinite values",
    ),
    (
        "step-flag",
        "message",
        "a step record with collided = 2",
        "dropped, counted: field collided must be 0 or 1",
    ),
    (
        "bit-name",
        "message",
        "a bit named other than obstacle_near",
        "dropped, counted: names [...] are not [...]",
    ),
    ("proposal-length", "message", "a proposal with 3 Q-values", "dropped, counted: position has 3 values"),
    (
        "proposal-inf",
        "message",
        "a proposal with an infinite Q-value",
        "dropped, counted: NaN or infinite values",
    ),
    (
        "proposal-stale",
        "message",
        "a proposal stamped with an observation already decided",
        "dropped, counted: stamp ... is of an observation already decided",
    ),
    (
        "command-stamp",
        "message",
        "a command stamped with another step",
        "dropped, counted: stamp ... is not the current observation's",
    ),
    (
        "command-action",
        "message",
        "a command with action 4",
        "dropped, counted: action of corner 0 must be 0, 1, 2 or 3",
    ),
    (
        "command-unknown-corner",
        "message",
        "a command naming corner4",
        "dropped, counted: names [...] are not [...]",
    ),
    (
        "direction-quaternion",
        "message",
        "a direction with a non-unit quaternion",
        "dropped, counted: orientation is not a unit quaternion",
    ),
    (
        "param-range",
        "parameter",
        "corner = 7",
        "exit 2: parameter corner = 7 refused: must be an integer in 0..3",
    ),
    ("param-type", "parameter", "max_steps = 'many'", "exit 2: parameter max_steps = 'many' refused"),
    (
        "param-timeout",
        "parameter",
        "proposal_timeout = 0.0",
        "exit 2: parameter proposal_timeout = 0.0 refused: must be a number in [0.01, 3600]",
    ),
    (
        "param-tables",
        "parameter",
        "tables_in = a file that is not .npy",
        "exit 2: parameter tables_in = ... refused: cannot read a .npy table",
    ),
    ("world-missing", "file", "piano check no_such.yaml", "exit 2, one line naming the file"),
    ("world-yaml", "file", "piano check of a file that is not YAML", "exit 2, one line naming the file"),
    (
        "tables-file",
        "file",
        "piano train open --init of a file that is not a tables file",
        "exit 2: ...: not a readable tables file",
    ),
    (
        "cli-negative",
        "command line",
        "piano train open --episodes -1",
        "exit 2: argument --episodes: must be at least 0",
    ),
    (
        "cli-external",
        "command line",
        "piano run open --external corner9",
        "exit 2: --external: unknown node 'corner9'",
    ),
    (
        "cli-resume",
        "command line",
        "piano run open --resume no_such_dir",
        "exit 2: --resume: ...: no such run folder",
    ),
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
    assert _doc_rows() == [tuple(c) for c in CASES]


# -- messages ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ros_context():
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


def _node(kind: str, context):
    from rclpy.parameter import Parameter

    if kind == "sim":
        from piano_sim.sim_node import SimNode

        return SimNode(context=context, parameter_overrides=[Parameter("scenario", value="open")])
    if kind == "corner":
        from learning_agents.corner_node import CornerNode

        return CornerNode(context=context, parameter_overrides=[Parameter("corner", value=0)])
    if kind == "training":
        from training_agent.training_node import TrainingNode

        return TrainingNode(context=context)
    from intermediate_agent.intermediate_node import IntermediateNode

    return IntermediateNode(context=context)


def _record(ns=0, **values):
    from piano_contract import codec, runtime

    v = dict(
        episode=0,
        step=0,
        x=100.0,
        y=100.0,
        theta=0.0,
        collided=False,
        moved=False,
        reached=False,
        terminated=False,
        truncated=False,
        learning=True,
        done=False,
        path_length=0.0,
        collisions=0,
    )
    v.update(values)
    msg = codec.StepRecordWriter().fill(ns, **v)
    return msg


def _message_case(case_id: str):
    """-> (node kind, callback name or (callback factory, arg), message, topic counted)."""
    from sensor_msgs.msg import JointState

    from piano_contract import codec, names

    if case_id == "scan-length":
        msg = codec.ScanWriter(0).fill(0, [1.0] * 5)
        msg.ranges = [1.0] * 4
        return "corner", "_on_scan", msg, names.scan_topic(0)
    if case_id == "scan-nan":
        return (
            "corner",
            "_on_scan",
            codec.ScanWriter(0).fill(0, [1.0, math.nan, 1.0, 1.0, 1.0]),
            names.scan_topic(0),
        )
    if case_id == "step-nan":
        msg = _record()
        msg.position[2] = math.inf
        return "training", "_on_step", msg, names.STEP_TOPIC
    if case_id == "step-flag":
        msg = _record()
        msg.position[5] = 2.0
        return "corner", "_on_step", msg, names.STEP_TOPIC
    if case_id == "bit-name":
        msg = codec.bit_writer(1).fill(0, [1.0])
        msg.name = ["near"]
        return "corner", ("_bit_callback", 1), msg, names.bit_topic(1)
    if case_id == "proposal-length":
        msg = JointState(name=["push_0", "push_1", "push_2"], position=[1.0, 2.0, 3.0])
        return "intermediate", ("_proposal_callback", 2), msg, names.proposal_topic(2)
    if case_id == "proposal-inf":
        return (
            "intermediate",
            ("_proposal_callback", 2),
            codec.proposal_writer(2).fill(0, [2.0, math.inf, 2.0, 2.0]),
            names.proposal_topic(2),
        )
    if case_id == "proposal-stale":
        return (
            "intermediate",
            ("_proposal_callback", 3),
            codec.proposal_writer(3).fill(0, [2.0] * 4),
            names.proposal_topic(3),
        )
    if case_id == "command-stamp":
        return "sim", "_on_command", codec.CommandWriter().fill(5 * 10**7, [0, 0, 0, 0]), names.COMMAND_TOPIC
    if case_id == "command-action":
        msg = codec.CommandWriter().fill(0, [0, 0, 0, 0])
        msg.position[0] = 4.0
        return "corner", "_on_command", msg, names.COMMAND_TOPIC
    if case_id == "command-unknown-corner":
        msg = codec.CommandWriter().fill(0, [0, 0, 0, 0])
        msg.name = ["corner0", "corner1", "corner2", "corner4"]
        return "sim", "_on_command", msg, names.COMMAND_TOPIC
    if case_id == "direction-quaternion":
        msg = codec.PoseWriter().fill(0, 1.0, 1.0, 0.0)
        msg.pose.orientation.w = 2.0
        return "intermediate", "_on_direction", msg, names.DIRECTION_TOPIC
    raise KeyError(case_id)


@pytest.mark.parametrize("case", [c for c in CASES if c[1] == "message"], ids=lambda c: c[0])
def test_bad_message_is_dropped_and_counted(case, ros_context):
    kind, callback, msg, topic = _message_case(case[0])
    node = _node(kind, ros_context)
    try:
        fn = getattr(node, callback) if isinstance(callback, str) else getattr(node, callback[0])(callback[1])
        if case[0] == "proposal-stale":  # observation 0 decided as final: its proposals come too late
            node._on_step(_record(0, terminated=True))
        if case[0] == "command-stamp":
            node._on_start(None, type("R", (), {})())  # observation 0 published, its command expected
        before = node.rejects.by_topic[topic]
        fn(msg)  # does not raise
        assert node.rejects.by_topic[topic] == before + 1
        status = node.health.statuses()[0]
        assert status.name.endswith(": messages") and status.level != b"\x00"
        assert {kv.key: kv.value for kv in status.values}[topic] == str(before + 1)
    finally:
        node.destroy_node()


# -- parameters -------------------------------------------------------------------------------------


@pytest.mark.parametrize("case", [c for c in CASES if c[1] == "parameter"], ids=lambda c: c[0])
def test_bad_parameter_is_refused_in_one_line(case, ros_context, tmp_path):
    from rclpy.parameter import Parameter

    from piano_contract import codec

    if case[0] == "param-range":
        kind, overrides = "corner", [Parameter("corner", value=7)]
    elif case[0] == "param-type":
        kind, overrides = "corner", [Parameter("corner", value=0), Parameter("max_steps", value="many")]
    elif case[0] == "param-timeout":
        kind, overrides = "intermediate", [Parameter("proposal_timeout", value=0.0)]
    else:
        bad = tmp_path / "q.npy"
        bad.write_text("not a table")
        kind, overrides = "corner", [Parameter("corner", value=0), Parameter("tables_in", value=str(bad))]
    cls = {
        "corner": ("learning_agents.corner_node", "CornerNode"),
        "intermediate": ("intermediate_agent.intermediate_node", "IntermediateNode"),
    }[kind]
    module = __import__(cls[0], fromlist=[cls[1]])
    with pytest.raises(runtime.ParameterError) as info:
        getattr(module, cls[1])(context=ros_context, parameter_overrides=overrides)
    message = str(info.value)
    assert "\n" not in message
    expected = case[3].removeprefix("exit 2: ")
    head, _, tail = expected.partition(" ... ")
    assert message.startswith(head.split(" ... ")[0]) and tail.split(" ... ")[-1] in message, message


def test_bad_parameter_exits_2_without_traceback(tmp_path):
    import subprocess

    from piano_bringup import launcher

    try:
        exe = launcher.executable_path("learning_agents", "corner_node")
    except launcher.LaunchError:
        pytest.skip("node executables not installed: . scripts/setup.sh")
    done = subprocess.run(
        [str(exe), "--ros-args", "-p", "corner:=7"],
        capture_output=True,
        text=True,
        timeout=30,
        env={**launcher.ros_environment(), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"},
    )
    assert done.returncode == 2
    assert "Traceback" not in done.stderr + done.stdout
    assert "parameter corner = 7 refused" in done.stderr + done.stdout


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
    elif case[0] == "tables-file":
        np.save(tmp_path / "t.npy", np.zeros(3))
        (tmp_path / "t.npz").write_bytes(b"not a zip")
        argv = ["train", "open", "--episodes", "1", "--init", "t.npz", "--no-progress", "--no-pictures"]
    elif case[0] == "cli-negative":
        argv = ["train", "open", "--episodes", "-1"]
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
    else:
        for part in expected.split("..."):
            assert part.strip(" :") in err[0], (part, err[0])
