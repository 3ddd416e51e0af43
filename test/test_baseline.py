"""The classical baseline (OMPL): it finds paths, and they are collision free under the project's check."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("ompl")

from piano_bringup import cli  # noqa: E402
from piano_sim.collision import pose_is_free  # noqa: E402
from piano_sim.world import load  # noqa: E402
from piano_training.baseline import SAMPLE_SPACING, BaselineError, plan  # noqa: E402

# Existence budgets for RRTConnect on the large worlds (seconds of wall time on 2 shared cores).
SOLVABILITY_BUDGET = {"mouse": 20.0, "pteranodon": 20.0, "rooms": 40.0}


def fine_poses(path: np.ndarray, reach: float, step: float) -> np.ndarray:
    """The test's own interpolation: linear in x, y and the shorter turn, no point of the object
    moving more than step between two poses: the baseline's promise (docs/baseline.md), half a
    cell. (A quarter cell once found a corner clipping a door between two half-cell checks; the
    baseline does not promise that, and checking finer there changes which paths OMPL returns.)"""
    poses = [path[0]]
    for p, q in zip(path[:-1], path[1:], strict=True):
        turn = (q[2] - p[2] + math.pi) % (2 * math.pi) - math.pi
        n = max(1, math.ceil((math.hypot(q[0] - p[0], q[1] - p[1]) + abs(turn) * reach) / step))
        for k in range(1, n + 1):
            f = k / n
            poses.append((p[0] + f * (q[0] - p[0]), p[1] + f * (q[1] - p[1]), p[2] + f * turn))
    return np.array(poses)


def assert_valid_path(scenario, result) -> None:
    assert result.solved and result.exact
    path = result.path
    assert path.shape[1] == 3 and len(path) >= 2
    start = scenario.start
    assert tuple(path[0]) == pytest.approx((start.x, start.y, start.theta))
    assert scenario.goal.contains(path[-1, 0], path[-1, 1])
    reach = math.hypot(scenario.object.a, scenario.object.b)
    poses = fine_poses(path, reach, SAMPLE_SPACING * scenario.map.resolution)
    blocked = [tuple(p) for p in poses if not pose_is_free(scenario.map, scenario.object, *p)]
    assert not blocked, f"{len(blocked)} of {len(poses)} poses collide, first {blocked[0]}"
    length = float(np.hypot(np.diff(path[:, 0]), np.diff(path[:, 1])).sum())
    assert result.length == pytest.approx(length)
    # no shorter than the straight line from the start to the goal square
    goal = scenario.goal
    gap = math.hypot(max(0.0, abs(start.x - goal.x) - goal.half_size),
                     max(0.0, abs(start.y - goal.y) - goal.half_size))
    assert result.length >= gap - 1e-9
    assert math.isfinite(result.se2_length) and result.se2_length >= result.length - 1e-6


@pytest.mark.parametrize("name", ["open", "room"])
def test_baseline_finds_a_collision_free_path(name):
    scenario = load(name)
    result = plan(scenario, planner="rrtstar", time_budget=4.0, seed=0)
    assert result.planning_time < 8.0
    assert_valid_path(scenario, result)


@pytest.mark.parametrize("name", sorted(SOLVABILITY_BUDGET))
def test_every_large_world_is_solvable(name):
    scenario = load(name)
    result = plan(scenario, planner="rrtconnect", time_budget=SOLVABILITY_BUDGET[name], seed=0)
    assert result.solved, f"{name}: no path within {SOLVABILITY_BUDGET[name]} s"
    assert_valid_path(scenario, result)


def test_bad_requests():
    scenario = load("open")
    with pytest.raises(BaselineError):
        plan(scenario, planner="astar")
    with pytest.raises(BaselineError):
        plan(scenario, time_budget=0)


def _blocked_world(tmp_path):
    from PIL import Image

    pixels = np.full((100, 100), 254, dtype=np.uint8)
    pixels[48:52, :] = 0  # a wall right across: the goal side cannot be reached
    Image.fromarray(pixels).save(tmp_path / "wall.pgm")
    (tmp_path / "wall.yaml").write_text("image: wall.pgm\nresolution: 1.0\norigin: [0.0, 0.0, 0.0]\n"
                                        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")
    scenario = tmp_path / "walled.yaml"
    scenario.write_text("map: wall.yaml\nstart: {x: 50.0, y: 20.0, theta: 0.0}\n"
                        "goal: {x: 50.0, y: 80.0, half_size: 10.0}\n")
    return scenario


def test_cli_solved_writes_csv_and_png(tmp_path, capsys):
    out = tmp_path / "out"
    code = cli.main(["plan", "open", "--planner", "rrtconnect", "--time", "5", "--output", str(out)])
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert "shortest path" in printed and "rrtconnect" in printed and "planning time" in printed
    rows = (out / "path.csv").read_text().splitlines()
    assert rows[0] == "x,y,theta" and len(rows) >= 3
    assert (out / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_unsolved_exits_1(tmp_path, capsys):
    code = cli.main(["plan", str(_blocked_world(tmp_path)), "--planner", "rrtconnect", "--time", "0.5"])
    printed = capsys.readouterr().out.strip()
    assert code == 1
    assert printed.count("\n") == 0 and "no path found" in printed


@pytest.mark.parametrize("argv", [["plan", "no-such-world"], ["plan", "open", "--time", "-1"],
                                  ["plan", "open", "--planner", "astar"], ["plan", "open", "--seed", "x"]])
def test_cli_user_errors_exit_2(argv, capsys):
    try:
        code = cli.main(argv)
    except SystemExit as exc:  # argparse's usage errors
        code = exc.code
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.count("\n") == 0 and err.startswith("piano")
