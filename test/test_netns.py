"""More than one machine, on one: the simulator in one network namespace, the six agents and the
bringup in another, joined only by a veth pair (10.231.0.1/24 <-> 10.231.0.2/24, private, inside our
own namespaces: nothing is sent anywhere else). Fast DDS discovers across the veth through
ROS_STATIC_PEERS (and ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET), with UDP only (no shared memory, so
the data do cross the veth). A few episodes on `open` give the same trace as `piano train`: every
observation, proposal, direction and command of the lockstep crossed between the two.

Needs root and the `ip` command (skipped with the reason otherwise) and `. scripts/setup.sh`.
The namespaces are always deleted (finally).
"""

from __future__ import annotations

import csv
import os
import shutil
import subprocess
from pathlib import Path

import pytest
from test_bringup import _piano, needs_graph

ARGS = ["open", "--episodes", "2", "--max-steps", "400", "--eval-episodes", "1", "--seed", "0"]
SIM_ADDR, AGENTS_ADDR = "10.231.0.1", "10.231.0.2"


def _why_not() -> str | None:
    if os.geteuid() != 0:
        return "needs root for ip netns"
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is missing"
    probe = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
    if probe.returncode != 0:
        return f"ip netns does not work here: {probe.stderr.strip()}"
    return None


def _read_trace(path: Path) -> list[tuple]:
    """trace.csv rows (copy, episode, step, x, y, theta, joint_action), as piano train and run write it."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows, path
    columns = ("copy", "episode", "step", "x", "y", "theta", "joint_action")
    return [tuple(float(r[k]) if k in ("x", "y", "theta") else int(r[k]) for k in columns) for r in rows]


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@needs_graph
@pytest.mark.skipif(_why_not() is not None, reason=str(_why_not()))
def test_simulator_and_agents_in_two_namespaces(tmp_path):
    from piano_bringup import launcher
    from piano_bringup.cli import build_parser, run_config
    from piano_sim.world import load
    from piano_training.trainer import train

    train_out = tmp_path / "train"
    train(load("open"), run_config(build_parser().parse_args(["train", *ARGS])), train_out, progress=False,
          trace=True)
    expected = _read_trace(train_out / "trace.csv")

    tag = f"{os.getpid() % 100000}"
    ns_sim, ns_agents = f"piano_sim_{tag}", f"piano_agents_{tag}"
    veth_sim, veth_agents = f"pvs{tag}", f"pva{tag}"
    domain = str(launcher.pick_domain_id())
    base = {**os.environ, "ROS_DOMAIN_ID": domain, "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
            "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
    sim = None
    try:
        _ip("netns", "add", ns_sim)
        _ip("netns", "add", ns_agents)
        _ip("link", "add", veth_sim, "type", "veth", "peer", "name", veth_agents)
        _ip("link", "set", veth_sim, "netns", ns_sim)
        _ip("link", "set", veth_agents, "netns", ns_agents)
        for ns, dev, addr in ((ns_sim, veth_sim, SIM_ADDR), (ns_agents, veth_agents, AGENTS_ADDR)):
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)  # multicast discovery on the veth
        # The simulator: the project's node, in its namespace, seeing only the agents' address.
        params = tmp_path / "sim_params.yaml"
        launcher.write_params_file(params, [launcher.NodeSpec(
            "piano_sim", "piano_sim", "sim_node",
            {"scenario": "open", "episodes": 2, "eval_episodes": 1, "max_steps": 400, "seed": 0,
             "step_period": 0.01, "step_length": 4.0, "envs": 1})])
        sim_exe = str(launcher.executable_path("piano_sim", "sim_node"))
        sim_log = open(tmp_path / "sim.log", "w")
        sim = subprocess.Popen(["ip", "netns", "exec", ns_sim, sim_exe, "--ros-args", "-r",
                                "__node:=piano_sim", "--params-file", str(params)],
                               env={**base, "ROS_STATIC_PEERS": AGENTS_ADDR},
                               stdout=sim_log, stderr=subprocess.STDOUT)
        out = tmp_path / "run"

        done = subprocess.run(["ip", "netns", "exec", ns_agents,
                               *_piano("run", *ARGS, "--external", "sim", "--trace", "--no-progress",
                                       "--no-pictures", "--startup-timeout", "60", "-o", str(out),
                                       "--no-record")],
                              env={**base, "ROS_STATIC_PEERS": SIM_ADDR}, capture_output=True, text=True,
                              timeout=150)
        assert done.returncode == 0, done.stderr[-3000:] + (tmp_path / "sim.log").read_text()[-2000:]
        assert f"ROS_DOMAIN_ID {domain}, discovery SUBNET" in done.stderr
        got = _read_trace(out / "trace.csv")
        assert got == expected
    finally:
        if sim is not None:
            sim.terminate()
            try:
                sim.wait(timeout=10)
            except subprocess.TimeoutExpired:
                sim.kill()
        for ns in (ns_sim, ns_agents):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert ns_sim not in listed and ns_agents not in listed
