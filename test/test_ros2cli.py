"""The nodes as `ros2` command-line tools see them: parameters set at run time through the parameter
services (what `ros2 param set /node name value` calls: rclpy's AsyncParameterClient, i.e.
/<node>/set_parameters), and the processes' ends on SIGINT (Ctrl-C, or the bringup stopping the graph).

- Every parameter is fixed once a node runs, use_sim_time too: `ros2 param set /piano_sim use_sim_time
  false` used to kill the simulator (its `_clock` shadowed rclpy Node's clock, which use_sim_time
  reconfigures); now every node refuses it with a reason and goes on.
- A node stopped by SIGINT saves its tables and logs no FATAL line (an empty `Exception in 'timers'
  callback: ` was the KeyboardInterrupt raised inside a callback), nor `Failed to publish log message
  to rosout` (a save logged on a context already shut down).
- A node process exits within a few seconds of SIGINT, even when its teardown hangs
  (piano_contract.runtime.run_node's deadline).
"""

from __future__ import annotations

import os
import random
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from piano_contract import codec, names  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BAD_LINES = re.compile(r"FATAL|Exception in|Failed to publish|Traceback|Error occurred")
EXIT_WITHIN = 3.0  # s from SIGINT to the process's exit: the bringup's grace before SIGTERM


@pytest.fixture
def domain(monkeypatch) -> int:
    domain_id = random.randint(100, 200)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain_id))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return domain_id


class Client:
    """A node of its own context (the test's `ros2` command) on the domain, with an executor."""

    def __init__(self, domain_id: int):
        from piano_contract import middleware

        os.environ.update(middleware.with_profile(os.environ))
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(f"ros2cli_{random.randint(0, 10**9)}", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def add(self, node) -> None:
        self.executor.add_node(node)

    def wait(self, future, timeout=20.0):
        end = time.monotonic() + timeout
        while not future.done() and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)
        assert future.done(), "no answer"
        return future.result()

    def spin_until(self, predicate, timeout=10.0) -> bool:
        end = time.monotonic() + timeout
        while not predicate() and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)
        return predicate()

    def param_set(self, node_name: str, name: str, value):
        """`ros2 param set /node_name name value` -> rcl_interfaces/SetParametersResult."""
        client = AsyncParameterClient(self.node, node_name)
        assert self._wait_services(client), f"/{node_name} has no parameter services"
        response = self.wait(client.set_parameters([Parameter(name, value=value)]))
        return response.results[0]

    def param_get(self, node_name: str, name: str):
        client = AsyncParameterClient(self.node, node_name)
        assert self._wait_services(client)
        return self.wait(client.get_parameters([name])).values[0]

    def set_parameters_service(self, node_name: str, name: str, value):
        """The same through the /<node>/set_parameters service by hand."""
        client = self.node.create_client(SetParameters, f"/{node_name}/set_parameters")
        end = time.monotonic() + 20.0
        while not client.service_is_ready() and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)
        request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        return self.wait(client.call_async(request)).results[0]

    def _wait_services(self, client, timeout=20.0) -> bool:
        end = time.monotonic() + timeout
        while not client.services_are_ready() and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)
        return client.services_are_ready()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def graph_nodes(context, scenario="open"):
    """One object of every node class of the graph, with the graph's parameters."""
    from intermediate_agent.intermediate_node import IntermediateNode
    from learning_agents.corner_node import CornerNode
    from piano_sim.sim_node import SimNode
    from piano_sim.viz_node import VizNode
    from training_agent.training_node import TrainingNode

    sim_time = Parameter("use_sim_time", value=True)
    return [SimNode(context=context, parameter_overrides=[Parameter("scenario", value=scenario),
                                                          Parameter("episodes", value=1)]),
            CornerNode(context=context, parameter_overrides=[Parameter("corner", value=2), sim_time]),
            TrainingNode(context=context, parameter_overrides=[sim_time]),
            IntermediateNode(context=context, parameter_overrides=[sim_time]),
            VizNode(context=context, parameter_overrides=[Parameter("scenario", value=scenario)])]


# -- use_sim_time ------------------------------------------------------------------------------------
def test_use_sim_time_is_refused_by_every_node_and_the_simulator_goes_on(domain):
    from std_srvs.srv import Trigger

    from piano_interfaces.msg import Command, Observation

    ros = Client(domain)
    nodes = graph_nodes(ros.context)
    try:
        for node in nodes:
            ros.add(node)
        for node in nodes:
            name = node.get_name()
            was = node.get_parameter("use_sim_time").value
            for value in (not was, was):
                result = ros.param_set(name, "use_sim_time", value)
                assert not result.successful, (name, value)
                assert "use_sim_time is fixed at start" in result.reason, result.reason
            result = ros.set_parameters_service(name, "use_sim_time", not was)
            assert not result.successful and "use_sim_time" in result.reason
            assert ros.param_get(name, "use_sim_time").bool_value == was
            assert node.get_clock().ros_time_is_active == was  # the clock was not switched either
        # the simulator still works: it starts and steps
        sim = nodes[0]
        got = []
        ros.node.create_subscription(Observation, names.OBSERVATION_TOPIC, got.append, codec.STEP_QOS)
        command_pub = ros.node.create_publisher(Command, names.COMMAND_TOPIC, codec.STEP_QOS)
        client = ros.node.create_client(Trigger, names.START_SERVICE)
        assert ros.spin_until(lambda: client.service_is_ready()
                              and sim.observation_pub.get_subscription_count() >= 1
                              and command_pub.get_subscription_count() >= 1)
        assert ros.wait(client.call_async(Trigger.Request())).success
        assert ros.spin_until(lambda: got)
        command_pub.publish(codec.CommandWriter().fill(0, np.array([0]), np.zeros((1, 4)), np.zeros((1, 4))))
        assert ros.spin_until(lambda: len(got) == 2)
    finally:
        for node in nodes:
            node.destroy_node()
        ros.close()


def test_no_graph_node_shadows_rclpy_nodes_attributes():
    """The simulator's /clock message was kept in `_clock`, rclpy Node's own clock: use_sim_time then
    failed on it. No node of the graph may replace an attribute rclpy's Node sets."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=random.randint(100, 200))
    plain = rclpy.create_node("plain", context=context)
    nodes = graph_nodes(context)
    try:
        for node in nodes:
            for attr, value in vars(plain).items():
                mine = getattr(node, attr, None)
                assert type(mine) is type(value), (node.get_name(), attr, type(mine), type(value))
            assert isinstance(node.get_clock(), rclpy.clock.Clock)
        assert isinstance(nodes[0]._clock_msg, Clock)  # the simulator's /clock message
    finally:
        for node in (*nodes, plain):
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def _start(package: str, executable: str, args: list[str], log: Path) -> subprocess.Popen:
    from piano_bringup import launcher

    try:
        exe = launcher.executable_path(package, executable)
    except launcher.LaunchError:
        pytest.skip("node executables not installed: . scripts/setup.sh")
    out = open(log, "w")  # noqa: SIM115 - closed with the process
    return subprocess.Popen([str(exe), "--ros-args", *args], stdout=out, stderr=subprocess.STDOUT,
                            env=launcher.ros_environment(), start_new_session=True)


def _stop(proc: subprocess.Popen, sig=signal.SIGINT, timeout=20.0) -> tuple[int | None, float]:
    """Send sig; -> (exit code or None if still running after timeout, seconds it took)."""
    started = time.monotonic()
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        code = proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return None, time.monotonic() - started
    return code, time.monotonic() - started


def test_param_set_use_sim_time_on_node_processes_is_refused(domain, tmp_path):
    """`ros2 param set /training_agent use_sim_time false` and `... /piano_sim use_sim_time true` on the
    graph's processes (started as piano run starts them): refused with the reason; both keep running."""
    procs = {
        "training_agent": _start("training_agent", "training_node",
                                 ["-r", "__node:=training_agent", "-p", "use_sim_time:=true"],
                                 tmp_path / "training.log"),
        "piano_sim": _start("piano_sim", "sim_node", ["-r", "__node:=piano_sim", "-p", "scenario:=open"],
                            tmp_path / "sim.log"),
    }
    ros = Client(domain)
    try:
        for name, value in (("training_agent", False), ("piano_sim", True), ("piano_sim", False)):
            result = ros.param_set(name, "use_sim_time", value)
            assert not result.successful and result.reason == ("parameter use_sim_time is fixed at start "
                                                               "(restart the node to change it)"), result
        assert ros.param_get("training_agent", "use_sim_time").bool_value is True
        assert ros.param_get("piano_sim", "use_sim_time").bool_value is False
        result = ros.param_set("piano_sim", "episodes", 5)
        assert not result.successful and "episodes" in result.reason
        time.sleep(0.5)
        assert all(p.poll() is None for p in procs.values()), {n: p.poll() for n, p in procs.items()}
    finally:
        ros.close()
        codes = {name: _stop(p)[0] for name, p in procs.items()}
    assert codes == {"training_agent": 0, "piano_sim": 0}
    for log in ("training.log", "sim.log"):
        text = (tmp_path / log).read_text()
        assert not BAD_LINES.search(text), text


# -- SIGINT ----------------------------------------------------------------------------------------
def _drive_corner_through_a_run(ros: Client, steps: int = 6):
    """Play the graph to corner 1: observations and their commands, the last observation done."""
    from piano_interfaces.msg import Command, Observation, Proposal

    got = []
    ros.node.create_subscription(Proposal, names.proposal_topic(1), got.append, codec.STEP_QOS)
    obs_pub = ros.node.create_publisher(Observation, names.OBSERVATION_TOPIC, codec.STEP_QOS)
    cmd_pub = ros.node.create_publisher(Command, names.COMMAND_TOPIC, codec.STEP_QOS)
    assert ros.spin_until(lambda: obs_pub.get_subscription_count() >= 1
                          and cmd_pub.get_subscription_count() >= 1
                          and ros.node.count_publishers(names.proposal_topic(1)) >= 1, timeout=30)
    period = codec.period_ns(0.1)
    writer, commands = codec.ObservationWriter(), codec.CommandWriter()
    rng = np.random.default_rng(0)
    for k in range(steps):
        ranges = rng.choice([2.0, 9.0, np.inf], (1, 4, 5)).astype(np.float32)
        one = np.ones(1, bool)
        zero = np.zeros(1, np.int64)
        obs = codec.ObservationBatch(k * period, k == steps - 1, zero, zero, np.full(1, k), np.full(1, 100.0),
                                     np.full(1, 100.0), np.zeros(1), ~one, one if k else ~one, ~one, ~one,
                                     ~one, one, np.zeros(1), zero, ranges)
        obs_pub.publish(writer.fill(obs))
        assert ros.spin_until(lambda k=k: len(got) == k + 1), k
        cmd_pub.publish(commands.fill(k * period, np.zeros(1, np.int64), rng.integers(0, 4, (1, 4)),
                                      np.zeros((1, 4))))
    return obs_pub


def _flood(ros: Client, obs_pub, seconds: float) -> int:
    """Observations as fast as the corner takes them (stale ones: decoded, checked, dropped), so that a
    signal most likely arrives while a callback runs."""
    writer = codec.ObservationWriter()
    n = 2000
    zero = np.zeros(n, np.int64)
    batch = codec.ObservationBatch(0, False, np.arange(n), zero, zero, np.zeros(n), np.zeros(n), np.zeros(n),
                                   *(np.zeros(n, bool) for _ in range(6)), np.zeros(n), zero,
                                   np.full((n, 4, 5), 5.0, np.float32))
    msg = writer.fill(batch)
    sent = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        obs_pub.publish(msg)
        sent += 1
        ros.executor.spin_once(timeout_sec=0.0)
    return sent


def test_corner_stopped_by_sigint_after_a_run_saves_and_logs_no_fatal(domain, tmp_path):
    tables = tmp_path / "corner1_q.npy"
    log = tmp_path / "corner1.log"
    proc = _start("learning_agents", "corner_node",
                  ["-r", "__node:=corner1", "-p", "corner:=1", "-p", "envs:=2000", "-p", "max_steps:=100",
                   "-p", f"tables_out:={tables}"], log)
    ros = Client(domain)
    try:
        obs_pub = _drive_corner_through_a_run(ros)
        assert ros.spin_until(tables.exists)  # saved on the run's last command
        first = np.load(tables)
        tables.unlink()
        assert _flood(ros, obs_pub, 1.5) > 0
        proc.send_signal(signal.SIGINT)  # while it is busy with the flood
        _flood(ros, obs_pub, 0.3)
        code, took = _stop(proc)  # a second SIGINT while it exits: no KeyboardInterrupt, status 0
    finally:
        ros.close()
        if proc.poll() is None:
            _stop(proc, signal.SIGKILL)
    text = log.read_text()
    assert code == 0 and took < EXIT_WITHIN, (code, took, text)
    assert not BAD_LINES.search(text), text
    assert tables.exists()  # saved again at shutdown, the same table
    np.testing.assert_array_equal(np.load(tables), first)
    assert "saved the Q table of corner 1" in text


NODE_PROCESSES = [  # (package, executable, arguments, signal)
    ("piano_sim", "sim_node", ["-p", "scenario:=open"], signal.SIGINT),
    ("learning_agents", "corner_node", ["-p", "corner:=0"], signal.SIGINT),
    ("training_agent", "training_node", ["-p", "use_sim_time:=true"], signal.SIGINT),
    ("intermediate_agent", "intermediate_node", ["-p", "use_sim_time:=true"], signal.SIGINT),
    ("piano_sim", "sim_node", ["-p", "scenario:=open"], signal.SIGTERM),
    ("training_agent", "training_node", ["-p", "use_sim_time:=true"], signal.SIGTERM),
]


@pytest.mark.parametrize("package, executable, args, sig", NODE_PROCESSES,
                         ids=[f"{p[1]}-{p[3].name}" for p in NODE_PROCESSES])
def test_node_process_exits_quietly_within_seconds_of_a_signal(domain, tmp_path, package, executable, args,
                                                               sig):
    from diagnostic_msgs.msg import DiagnosticArray

    from piano_contract import health

    log = tmp_path / f"{executable}.log"
    proc = _start(package, executable, args, log)
    ros = Client(domain)
    try:
        seen = []
        ros.node.create_subscription(DiagnosticArray, health.DIAGNOSTICS_TOPIC, seen.append,
                                     health.DIAGNOSTICS_QOS)
        assert ros.spin_until(lambda: seen, timeout=30), log.read_text()  # up and spinning
        code, took = _stop(proc, sig)
    finally:
        ros.close()
        if proc.poll() is None:
            _stop(proc, signal.SIGKILL)
    text = log.read_text()
    assert code == 0 and took < EXIT_WITHIN, (code, took, text)
    assert not BAD_LINES.search(text), text


HUNG_NODE = textwrap.dedent("""
    import ctypes, sys, time
    from rclpy.node import Node
    from piano_contract import runtime

    class Hung(Node):
        def __init__(self):
            super().__init__("hung_node")
            self.create_timer(0.05, lambda: None)
            print("ready", flush=True)

        def save(self):
            print("saved", flush=True)

        def destroy_node(self):
            if sys.argv[1] == "gil":
                ctypes.PyDLL(None).sleep(60)  # C, holding the GIL: no Python thread runs
            else:
                time.sleep(60)
            super().destroy_node()

    sys.exit(runtime.run_node(Hung, "hung_node", shutdown_deadline=1.0))
""")


@pytest.mark.parametrize("how", ["sleep", "gil"])
def test_a_hung_teardown_still_ends_the_process(domain, tmp_path, how):
    """The teardown (destroy_node, the executor, the context) hangs: the process ends anyway, tables saved
    first; with the status it was to exit with and one line, or, when the hang holds the GIL, by
    faulthandler's watchdog a second later (status 1 and the threads' stacks: a hang to report)."""
    script = tmp_path / "hung.py"
    script.write_text(HUNG_NODE)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.Popen([sys.executable, str(script), how], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.3)
        code, took = _stop(proc)
    finally:
        if proc.poll() is None:
            _stop(proc, signal.SIGKILL)
    out, err = proc.stdout.read(), proc.stderr.read()
    assert "saved" in out
    if how == "sleep":
        assert code == 0 and took < 2.5, (code, took, err)
        assert "shutdown took more than 1 s: exiting" in err and "Traceback" not in err
    else:
        assert code == 1 and took < 3.5, (code, took, err)
        assert "Timeout" in err


RUN_NODE = textwrap.dedent("""
    import sys, time
    from rclpy.node import Node
    from piano_contract import runtime

    class Quiet(Node):
        def __init__(self):
            super().__init__("quiet_node")
            if sys.argv[1] == "crash":
                raise RuntimeError("a real error")
            print("ready", flush=True)

    if sys.argv[1] == "return":  # in-process use: the status comes back and no watchdog ends the caller
        code = runtime.run_node(Quiet, "quiet_node", shutdown_deadline=0.5, exit_process=False)
        time.sleep(2.0)
        print(f"alive, returned {code}", flush=True)
        sys.exit(7)
    sys.exit(runtime.run_node(Quiet, "quiet_node"))
""")


@pytest.mark.parametrize("how", ["return", "crash"])
def test_run_node_returns_or_reports_a_real_error(domain, tmp_path, how):
    script = tmp_path / "quiet.py"
    script.write_text(RUN_NODE)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.Popen([sys.executable, str(script), how], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    try:
        if how == "return":
            assert proc.stdout.readline().strip() == "ready"
            proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            _stop(proc, signal.SIGKILL)
    out, err = proc.stdout.read(), proc.stderr.read()
    if how == "return":
        assert code == 7 and "alive, returned 0" in out, (code, out, err)
        assert not BAD_LINES.search(err), err
    else:  # the traceback, status 1, as an uncaught exception gives
        assert code == 1 and "Traceback" in err and "RuntimeError: a real error" in err, (code, err)
