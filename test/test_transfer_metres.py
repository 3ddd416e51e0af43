"""The world in metres of the transfer bench: bench_transfer.metres_copy of a shipped world.

`room@metres` is `room` scaled x 0.04 (a 1.6 x 0.8 m object), written as a nav2 map_server map and a
scenario YAML: it loads and validates, has room's map cell for cell, its start and goal x 0.04, and its
lengths are room's x 0.04 (scaled with the object); `piano check` prints them. No MuJoCo needed.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

import bench_transfer  # noqa: E402

from piano_bringup import cli  # noqa: E402
from piano_sim.lengths import SCALED, scenario_lengths  # noqa: E402
from piano_sim.world import load, load_map  # noqa: E402


@pytest.mark.parametrize("name", ["room", "open"])
def test_the_metres_copy_is_the_world_x_0_04(name, tmp_path):
    world = bench_transfer.resolve_world(f"{name}@metres", tmp_path)
    assert world.name == f"{name}@metres" and world.scale == 1.0
    path = Path(world.scenario)
    assert path.parent == tmp_path / "worlds" / f"{name}@metres"
    paper, metres = load(name), load(path)
    assert metres.name == f"{name}@metres"
    # the map: a map_server map of the same cells, resolution and origin x 0.04
    assert load_map(metres.map_path).resolution == 0.04 == paper.map.resolution * 0.04
    np.testing.assert_array_equal(metres.map.occupied, paper.map.occupied)
    origin = (paper.map.origin_x * 0.04, paper.map.origin_y * 0.04)
    assert (metres.map.origin_x, metres.map.origin_y) == origin
    assert (metres.map.width, metres.map.height) == pytest.approx((paper.map.width * 0.04,
                                                                   paper.map.height * 0.04), rel=1e-12)
    # the task and the object
    assert (metres.start.x, metres.start.y, metres.start.theta) == pytest.approx(
        (paper.start.x * 0.04, paper.start.y * 0.04, paper.start.theta), rel=1e-12)
    assert (metres.goal.x, metres.goal.y, metres.goal.half_size) == pytest.approx(
        (paper.goal.x * 0.04, paper.goal.y * 0.04, paper.goal.half_size * 0.04), rel=1e-12)
    assert (metres.object.length, metres.object.width, metres.object.mass) == (1.6, 0.8, paper.object.mass)
    # the lengths follow the object: the paper's x 0.04
    lengths = scenario_lengths(metres)
    assert lengths.factor == pytest.approx(0.04, rel=1e-12)
    expected = {k: v * 0.04 for k, v in dataclasses.asdict(scenario_lengths(paper).values).items()}
    assert dataclasses.asdict(lengths.values) == pytest.approx(expected, rel=1e-12)
    assert expected == pytest.approx({"step_length": 0.16, "sensor_range": 1.2, "cell_size": 0.4,
                                      "heading_cell": 0.4, "goal_half_size": 0.8}, rel=1e-12)
    assert all(lengths.sources[k] == SCALED for k in ("step_length", "sensor_range", "cell_size",
                                                       "heading_cell"))


def test_piano_check_prints_the_metres_lengths(tmp_path, capsys):
    world = bench_transfer.resolve_world("room@metres", tmp_path)
    assert cli.main(["check", world.scenario]) == 0
    out = capsys.readouterr().out
    assert "size: 16 x 20.8 m (400 x 520 cells, resolution 0.04, origin (0, 0))" in out
    assert "lengths (world units; scaled = the paper's value for 40 x 20 x 0.04):" in out
    assert "    step_length: 0.16 (scaled; the tabu memory's pose bin: step / 4 = 0.04)" in out
    assert "    sensor_range: 1.2 (scaled; 6 levels, rising at 0.24, 0.48, 0.72, 0.96, 1.2)" in out
    assert "    cell_size: 0.4 (scaled)" in out and "    heading_cell: 0.4 (scaled)" in out
    assert "    goal_half_size: 0.8 (set by goal.half_size)" in out
    assert "narrowest passage start -> goal: 1.2 (< length 1.6: needs rotation: yes)" in out


def test_a_world_in_the_papers_units_keeps_the_bench_scale(tmp_path):
    world = bench_transfer.resolve_world("room", tmp_path)
    assert world == bench_transfer.World("room", "room", 0.04)
    assert not (tmp_path / "worlds").exists()
