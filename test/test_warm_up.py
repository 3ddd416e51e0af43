"""Nodes compile their kernels before they spin: after the training agent's `warm_up` and the intermediate
agent's warm-up (what their nodes run at construction), a batch of the same mode on a real world answers
a first episode without compiling anything. Each check runs in a new process (this file run as a
script): in pytest's process an earlier test may have compiled the kernels already. A kernel compiled
in a node's first callback holds a composed graph (every node on one executor, the simulator's start
service too) for as long as numba takes: about a minute of CPU for the planner with a cold cache."""

from __future__ import annotations

import subprocess
import sys

import numba
import numpy as np
import pytest

from intermediate_agent import batch as intermediate_batch
from intermediate_agent import heading, heading_kernels
from intermediate_agent.params import IntermediateParams
from piano_sim.physics import joint_action_table
from piano_sim.world import ObjectSpec, load
from training_agent import batch as training_batch
from training_agent import planner, shortest, td
from training_agent.params import TrainingParams
from training_agent.td import Grid

MODULES = (training_batch, planner, shortest, td, intermediate_batch, heading, heading_kernels)


def compiled() -> dict[str, int]:
    """Every numba kernel of the agents' modules -> how many signatures it has compiled (or loaded)."""
    return {f"{module.__name__}.{name}": len(value.signatures) for module in MODULES
            for name, value in vars(module).items() if isinstance(value, numba.core.dispatcher.Dispatcher)}


def walk(n: int) -> list[tuple]:
    """A first episode of n copies on room from its start: moves, a blocked step, and its end."""
    start = load("room").start
    rows = []
    for k, (dx, collided, moved) in enumerate([(0, False, True), (4, False, True), (4, True, False),
                                               (8, False, True), (12, False, True)]):
        rows.append((np.full(n, k), np.full(n, start.x + dx), np.full(n, start.y), np.full(n, collided),
                     np.full(n, moved), np.full(n, k == 4)))
    return rows


def training_agent_first_episode(mode: str, copies: int) -> None:
    params = TrainingParams(blocked_penalty=-1.0 / 5000)
    training_batch.warm_up(mode, params, copies)
    before = compiled()
    world = load("room").map
    batch = training_batch.TrainingBatch(mode, Grid(world.origin_x, world.origin_y, world.width,
                                                    world.height, 10.0), params, 0, copies)
    copy, yes = np.arange(copies), np.ones(copies, dtype=np.bool_)
    directions = []
    for step, x, y, collided, moved, end in walk(copies):
        directions.append(batch.step(copy, step, x, y, end, collided, moved, end, yes))
    assert np.isfinite(directions[0]).all() and np.isnan(directions[-1]).all()  # it did answer
    assert compiled() == before


def heading_agent_first_episode(copies: int) -> None:
    table, params = joint_action_table(ObjectSpec(), 4.0), IntermediateParams()
    intermediate_batch.IntermediateBatch("heading", table, params, 0, 1)  # warms up (the node's call)
    before = compiled()
    batch = intermediate_batch.IntermediateBatch("heading", table, params, 0, copies, warm_up=False)
    copy, no, yes = np.arange(copies), np.zeros(copies, dtype=np.bool_), np.ones(copies, dtype=np.bool_)
    proposal = (no, np.zeros((copies, 4)), np.ones((copies, 4)))
    joints = []
    for step, x, y, _, moved, end in walk(copies):
        joints.append(batch.decide(copy, step, moved, x, y, np.zeros(copies), end, yes, [proposal] * 4,
                                   np.full(copies, 0.3))[1])
    assert (joints[0] != 0).any()  # it did choose (joint 0 is the pushes that cancel)
    assert compiled() == before


CHECKS = {f"training-{mode}-{copies}": (training_agent_first_episode, mode, copies)
          for mode in ("planner", "paper") for copies in (1, 3)}
CHECKS.update({f"heading-{copies}": (heading_agent_first_episode, copies) for copies in (1, 3)})


@pytest.mark.parametrize("check", CHECKS)
def test_a_warmed_agent_compiles_nothing_in_its_first_episode(check):
    done = subprocess.run([sys.executable, __file__, check], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]


def test_the_nodes_warm_up_before_they_spin(monkeypatch):
    """The training node calls warm_up with its mode, parameters and copies at construction."""
    pytest.importorskip("rclpy")
    import rclpy
    from rclpy.parameter import Parameter

    from training_agent import training_node

    calls = []
    monkeypatch.setattr(training_node, "warm_up", lambda *args: calls.append(args))
    rclpy.init()
    try:
        node = training_node.TrainingNode(parameter_overrides=[
            Parameter("mode", value="planner"), Parameter("envs", value=3)])
        assert [(mode, copies) for mode, _, copies in calls] == [("planner", 3)]
        assert isinstance(calls[0][1], TrainingParams) and node.agent is None  # before any map
        node.destroy_node()
    finally:
        rclpy.try_shutdown()


if __name__ == "__main__":
    function, *arguments = CHECKS[sys.argv[1]]
    function(*arguments)
