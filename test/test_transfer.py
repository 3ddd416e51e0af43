"""Transfer: the whole chain on open, frozen tables reach the goal in the MuJoCo world.

Tables learned with `piano train open` (planner + heading, a short budget) drive the MuJoCo object
(piano_mujoco's mujoco_node, standing in for the robots) through the robot driver (piano_driver's
driver_node, in the simulator's place of `piano run open --external sim`), with the parameters of
bench/bench_transfer.py (docs/mujoco.md, "Driving it with piano_driver"): one frozen evaluation episode,
which must reach the goal. Every process runs in a private ROS_DOMAIN_ID, discovery LOCALHOST, and is
stopped at the end, also when the test fails. 30-40 s on a loaded 2-core machine, the training
included.
"""

from __future__ import annotations

import math
import random
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

import bench_transfer  # noqa: E402

pytest.importorskip("mujoco")


@pytest.mark.parametrize("spec", ["open", "open@metres"])
def test_physics_parameters_move_a_unanimous_push_one_step_length(spec, tmp_path):
    """The chosen physics (bench_transfer.MUJOCO, DRIVER): a unanimous push held for push_periods at the
    driver's rate, times real_time_factor, moves the centre about step_length (4 units, 0.16 m), and the
    object is at rest before the observation (settle periods). The same on the world in metres with
    scale 1 (bench_transfer.resolve_world): the same MuJoCo world, so the same force and damping."""
    from piano_driver.pushes import corner_forces
    from piano_mujoco.sim import MujocoSim
    from piano_mujoco.world import WorldOptions, mjcf
    from piano_sim.lengths import scenario_lengths
    from piano_sim.world import load

    m, d = bench_transfer.MUJOCO, bench_transfer.DRIVER
    world = bench_transfer.resolve_world(spec, tmp_path)
    assert m["scale"] == d["scale"] == 0.04  # the shipped worlds' scale; a world in metres: 1
    assert world.scale == (1.0 if spec.endswith("@metres") else 0.04)
    scenario = load(world.scenario)
    step = scenario_lengths(scenario).values.step_length
    assert step * world.scale == pytest.approx(0.16)  # metres, both ways
    options = WorldOptions(scale=world.scale, damping=m["damping"], friction=m["friction"])
    units = WorldOptions(scale=m["scale"], damping=m["damping"], friction=m["friction"])
    # the same MuJoCo world as the paper's units at 0.04 m per unit, but for the model's name
    assert mjcf(scenario, options).splitlines()[1:] == mjcf(load("open"), units).splitlines()[1:]
    sim = MujocoSim(scenario, options)
    push_s = d["push_periods"] / d["rate"] * m["real_time_factor"]
    settle_s = d["settle_periods"] / d["rate"] * m["real_time_factor"]
    x0, y0, _ = sim.pose()
    for i, (fx, fy) in enumerate(corner_forces([1, 1, 1, 1], d["push_force"])):  # all at 3 pi / 4
        sim.set_push(i, fx, fy)
    sim.step(round(push_s / sim.timestep))
    for i in range(4):
        sim.set_push(i, 0.0, 0.0)
    sim.step(round(settle_s / sim.timestep))
    x, y, _ = sim.pose()
    moved = math.hypot(x - x0, y - y0) / world.scale  # world units
    assert moved == pytest.approx(step, rel=0.05)
    assert max(abs(v) for v in sim.twist()) < 1e-3


def test_the_whole_chain_on_open_frozen_tables_reach_the_goal(tmp_path, monkeypatch):
    monkeypatch.setenv("PIANO_BENCH_DOMAIN", str(random.randint(150, 230)))
    tables = bench_transfer.train("open", "planner", 30, 0, tmp_path / "train")
    summary = bench_transfer.chain("open", "planner", tables, tmp_path / "chain", episodes=0, eval_episodes=1,
                                   max_steps=600, seed=0, timeout=150.0)
    evals = [m for m in summary["metrics"] if m["phase"] == "eval"]
    assert len(evals) == 1
    assert evals[0]["reached"] == "1", evals
    assert 150.0 < float(evals[0]["path_length"]) < 600.0  # OMPL's shortest is 206; piano_sim's ~267
    # nothing of the chain is left running (the bench stops its process groups)
    out = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert str(tmp_path / "chain") not in out
