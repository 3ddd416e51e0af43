"""Lengths that follow the object (piano_sim.lengths, docs/worlds.md "Lengths").

The paper's lengths (step 4, sensor range 30 with its six levels, training cell 10, heading cell 10, goal
half size 20) are stated for its 40 x 20 object; a scenario's object scales them, a scenario may set them,
and a combination that cannot work is refused in one line naming the file and the field.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from piano_bringup import cli
from piano_bringup.graph_plan import plan_graph
from piano_sim.check import check_scenario, format_report
from piano_sim.lengths import (
    GIVEN,
    PAPER_LENGTHS,
    SCALED,
    Lengths,
    effective_lengths,
    level_thresholds,
    scenario_lengths,
)
from piano_sim.params import SimParams, scenario_sim_params
from piano_sim.world import SHIPPED_WORLDS, WorldError, load, load_scenario
from piano_training.options import RunConfig, run_config
from piano_training.trainer import InProcessRun

# A world of our own, in the paper's units: 240 x 200 cells of 1, walls 4 thick around, and a wall across
# with a door 30 wide (narrower than the object's 40: it must turn to pass).
COLS, ROWS = 240, 200
START = (60.37, 50.71)  # off every grid line (map cells, training and heading cells): see the trace tests
GOAL = (165.0, 160.0)


def occupancy() -> np.ndarray:
    occupied = np.zeros((ROWS, COLS), dtype=bool)
    occupied[:4], occupied[-4:], occupied[:, :4], occupied[:, -4:] = True, True, True, True
    occupied[100:104] = True
    occupied[100:104, 150:180] = False  # the door
    return occupied


def write_world(directory: Path, scale: float = 1.0, *, start: tuple[float, float] = START,
                extra: str = "", obj: tuple[float, float] | None = None,
                goal_half: float | None = None) -> Path:
    """The world scaled by `scale` (map resolution, every coordinate and the object), as a map_server map and
    a scenario YAML; returns the scenario's path."""
    directory.mkdir(parents=True, exist_ok=True)
    pixels = np.where(occupancy()[::-1], 0, 254).astype(np.uint8)  # image row 0 is the top
    (directory / "world.pgm").write_bytes(f"P5\n{COLS} {ROWS}\n255\n".encode() + pixels.tobytes())
    (directory / "world_map.yaml").write_text(
        f"image: world.pgm\nresolution: {1.0 * scale!r}\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.25\nmode: trinary\n")
    length, width = obj if obj is not None else (40.0 * scale, 20.0 * scale)
    half = f", half_size: {goal_half!r}" if goal_half is not None else ""
    path = directory / "world.yaml"
    path.write_text(f"map: world_map.yaml\nstart: {{x: {start[0] * scale!r}, y: {start[1] * scale!r}}}\n"
                    f"goal: {{x: {GOAL[0] * scale!r}, y: {GOAL[1] * scale!r}{half}}}\n"
                    f"object: {{length: {length!r}, width: {width!r}}}\n{extra}")
    return path


# -- the shipped worlds keep the paper's lengths --------------------------------------------------

@pytest.mark.parametrize("world", SHIPPED_WORLDS)
def test_shipped_worlds_have_the_papers_lengths(world, tmp_path):
    scenario = load(world)
    lengths = scenario_lengths(scenario)
    assert lengths.values == PAPER_LENGTHS == Lengths(4.0, 30.0, 10.0, 10.0, 20.0)
    assert lengths.factor == 1.0
    assert scenario_sim_params(scenario) == SimParams()
    config = run_config({}, scenario)
    assert config == run_config({})  # the paper's lengths, which their results were made with
    assert (config.step_length, config.learner.sensor_range, config.training.cell_size,
            config.intermediate.heading_cell) == (RunConfig().step_length, 30.0, 10.0, 10.0)
    params = {spec.name: spec.parameters for spec in plan_graph(scenario, config, tmp_path).nodes}
    assert params["piano_sim"]["step_length"] == 4.0 and params["piano_sim"]["sensor_range"] == 30.0
    assert params["corner0"]["sensor_range"] == 30.0 and params["training_agent"]["cell_size"] == 10.0
    assert params["intermediate_agent"]["heading_cell"] == 10.0


def test_the_six_levels_rise_every_sixth_of_the_range():
    assert level_thresholds(30.0, 6) == [6.0, 12.0, 18.0, 24.0, 30.0]


# -- scaled with the object ----------------------------------------------------------------------

def test_a_metre_object_scales_every_length(tmp_path):
    scenario = load(write_world(tmp_path, 0.04))
    lengths = scenario_lengths(scenario)
    expected = {"step_length": 0.16, "sensor_range": 1.2, "cell_size": 0.4, "heading_cell": 0.4,
                "goal_half_size": 0.8}
    assert dataclasses.asdict(lengths.values) == pytest.approx(expected, rel=1e-12)
    assert set(lengths.sources.values()) == {SCALED}
    assert scenario.goal.half_size == pytest.approx(0.8)
    config = run_config({}, scenario)
    assert (config.step_length, config.learner.sensor_range, config.training.cell_size,
            config.intermediate.heading_cell) == pytest.approx((0.16, 1.2, 0.4, 0.4))
    assert config.sim_params() == scenario_sim_params(scenario)


def test_an_object_thinner_than_two_to_one_keeps_the_step_within_a_fifth_of_its_width(tmp_path):
    """The long side sets the factor; the step alone also keeps the paper's step / width = 1/5."""
    thin = scenario_lengths(load(write_world(tmp_path / "thin", obj=(40.0, 5.0)))).values
    assert thin == dataclasses.replace(PAPER_LENGTHS, step_length=1.0)
    square = scenario_lengths(load(write_world(tmp_path / "square", obj=(20.0, 20.0)))).values
    assert square == Lengths(2.0, 15.0, 5.0, 5.0, 10.0)


def _traces(scenario, training_agent: str, intermediate_agent: str, episodes: int = 4, max_steps: int = 1500):
    run = InProcessRun(scenario, run_config({"training_agent": training_agent,
                                             "intermediate_agent": intermediate_agent,
                                             "max_steps": max_steps}, scenario))
    results = [run.run_episode(e, keep_path=True) for e in range(episodes)]
    results.append(run.run_episode(episodes, learning=False, keep_path=True))
    return results


AGENTS = [("paper", "paper"), ("planner", "heading"), ("paper", "tabu")]


@pytest.mark.parametrize("training_agent, intermediate_agent", AGENTS)
def test_a_world_scaled_to_metres_gives_the_same_trace_up_to_the_scale(tmp_path, training_agent,
                                                                       intermediate_agent):
    """1/25: object 1.6 x 0.8 m, map resolution 0.04 m, every coordinate scaled. The same joint action at
    every step, and the poses equal up to the scale within 1e-9 paper units (2.5e-4 nm), theta within 1e-12.

    The tolerance: 0.04 has no exact binary form, so every scaled coordinate and length differs from the
    exact scaling by a rounding (relative 1e-16); each step adds one more to the pose, so after the few
    thousand steps here the poses differ by about 1e-12 units of a map some hundreds of units wide (measured:
    at most 3e-12). 1e-9 leaves a margin of several hundred, and is a billionth of the map cell and a
    4-billionth of the step, far below anything the model could tell apart. The start lies off every grid
    line: a start exactly on one (100 on a 10-unit grid) may lie a rounding below it in the scaled world
    and fall into the next cell (test_a_power_of_two_scale_is_exact_to_the_bit shows that nothing else
    differs)."""
    scale = 0.04
    paper = load(write_world(tmp_path / "paper"))
    metres = load(write_world(tmp_path / "metres", scale))
    assert metres.object.length == 1.6 and metres.object.width == 0.8
    reached = 0
    for a, b in zip(_traces(paper, training_agent, intermediate_agent),
                    _traces(metres, training_agent, intermediate_agent), strict=True):
        assert (a.phase, a.steps, a.reached, a.collisions) == (b.phase, b.steps, b.reached, b.collisions)
        np.testing.assert_array_equal(a.actions, b.actions)
        np.testing.assert_allclose(b.path[:, :2] / scale, a.path[:, :2], rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.path[:, 2], a.path[:, 2], rtol=0, atol=1e-12)
        assert b.path_length / scale == pytest.approx(a.path_length, rel=1e-12)
        reached += a.reached
    if training_agent == "planner":
        assert reached >= 1  # the traces go through the door, not only along a wall


def test_the_batched_run_and_the_gym_env_take_the_scaled_lengths(tmp_path):
    """piano train --envs 2 (the batched fused loop) on the metre world: the paper world's trace, scaled;
    the Gymnasium environment simulates with the scenario's step and range."""
    from piano_gym.env import make_config
    from piano_training.trainer import train

    scale = 0.04
    traces = []
    for name, s in (("paper", 1.0), ("metres", scale)):
        scenario = load(write_world(tmp_path / name, s))
        config = run_config({"episodes": 2, "max_steps": 600, "envs": 2}, scenario)
        train(scenario, config, tmp_path / f"{name}_run", progress=False, trace=True)
        traces.append(np.loadtxt(tmp_path / f"{name}_run" / "trace.csv", delimiter=",", skiprows=1))
    paper, metres = traces
    assert paper.shape == metres.shape and paper.shape[0] > 2000
    # copy, episode, step and joint action
    np.testing.assert_array_equal(metres[:, [0, 1, 2, 6]], paper[:, [0, 1, 2, 6]])
    np.testing.assert_allclose(metres[:, 3:5] / scale, paper[:, 3:5], rtol=0, atol=1e-9)
    metres_world = load(write_world(tmp_path / "metres", scale))
    gym = make_config(metres_world, "joint", "sparse", None, None, 64)
    assert gym.params == scenario_sim_params(metres_world)


def test_a_power_of_two_scale_is_exact_to_the_bit(tmp_path):
    """1/32 is exact in binary: the scaled world's poses are the paper world's / 32 to the bit, even from a
    start on the grid lines (integer coordinates), where 1/25 is not (see above)."""
    scale = 1.0 / 32
    start = (60.0, 50.0)
    paper = load(write_world(tmp_path / "paper", start=start))
    small = load(write_world(tmp_path / "small", scale, start=start))
    for a, b in zip(_traces(paper, "planner", "heading", episodes=2),
                    _traces(small, "planner", "heading", episodes=2), strict=True):
        np.testing.assert_array_equal(a.actions, b.actions)
        np.testing.assert_array_equal(b.path[:, :2] / scale, a.path[:, :2])
        np.testing.assert_array_equal(b.path[:, 2], a.path[:, 2])


# -- set by the scenario, or on the command line -------------------------------------------------

GIVEN_LENGTHS = "lengths: {step_length: 0.1, sensor_range: 2.0, cell_size: 0.5, heading_cell: 0.25}\n"


def test_a_scenario_sets_lengths_in_world_units(tmp_path):
    scenario = load(write_world(tmp_path, 0.04, extra=GIVEN_LENGTHS, goal_half=0.3))
    lengths = scenario_lengths(scenario)
    assert lengths.values == Lengths(0.1, 2.0, 0.5, 0.25, 0.3)
    assert set(lengths.sources.values()) == {GIVEN}
    assert scenario.goal.half_size == 0.3
    config = run_config({}, scenario)
    assert (config.step_length, config.learner.sensor_range, config.training.cell_size,
            config.intermediate.heading_cell) == (0.1, 2.0, 0.5, 0.25)
    some = load(write_world(tmp_path / "some", 0.04, extra="lengths: {cell_size: 0.6}\n"))
    lengths = scenario_lengths(some)
    assert lengths.values.cell_size == 0.6 and lengths.sources["cell_size"] == GIVEN
    assert lengths.values.step_length == pytest.approx(0.16) and lengths.sources["step_length"] == SCALED


def test_the_command_line_wins_over_the_scenario(tmp_path):
    path = write_world(tmp_path, 0.04, extra=GIVEN_LENGTHS)
    scenario = load(path)
    args = cli.build_parser().parse_args(["train", str(path), "--step-length", "0.12", "--cell-size", "0.7"])
    config = cli.run_config(args, scenario)
    assert (config.step_length, config.training.cell_size) == (0.12, 0.7)
    assert (config.learner.sensor_range, config.intermediate.heading_cell) == (2.0, 0.25)  # the file's


def test_a_node_takes_its_length_parameters_or_the_scenarios(tmp_path):
    """What a node that loads the scenario calls with its parameters (0: left unset, the scenario's)."""
    metres = load(write_world(tmp_path, 0.04, extra="lengths: {cell_size: 0.5}\n"))
    assert effective_lengths(metres, step_length=0.0, sensor_range=None) == scenario_lengths(metres).values
    assert effective_lengths(metres, step_length=0.2).step_length == 0.2
    assert effective_lengths(metres, heading_cell=0.3).cell_size == 0.5  # the file's, the others scaled
    assert effective_lengths(None, sensor_range=0.0) == PAPER_LENGTHS  # no scenario: the paper's
    assert scenario_sim_params(metres, 100, sensor_range=2.0) == SimParams(
        step_length=scenario_lengths(metres).values.step_length, sensor_range=2.0, max_steps=100)
    with pytest.raises(KeyError, match="unknown length 'range'"):
        effective_lengths(metres, range=1.0)


def test_piano_check_prints_the_lengths_and_where_they_came_from(tmp_path, capsys):
    path = write_world(tmp_path, 0.04, extra="lengths: {cell_size: 0.5}\n")
    assert cli.main(["check", str(path)]) == 0
    out = capsys.readouterr().out
    assert "lengths (world units; scaled = the paper's value for 40 x 20 x 0.04):" in out
    assert "    step_length: 0.16 (scaled; the tabu memory's pose bin: step / 4 = 0.04)" in out
    assert "    sensor_range: 1.2 (scaled; 6 levels, rising at 0.24, 0.48, 0.72, 0.96, 1.2)" in out
    assert "    cell_size: 0.5 (set by lengths.cell_size)" in out
    assert "    goal_half_size: 0.8 (scaled)" in out
    report = format_report(check_scenario(load("open")))
    assert "    step_length: 4 (scaled;" in report
    assert "    goal_half_size: 20 (set by goal.half_size)" in report


def test_the_graph_passes_every_effective_length_to_the_nodes_that_use_it(tmp_path):
    path = write_world(tmp_path, extra="lengths: {step_length: 3.0, cell_size: 12.0}\n")
    scenario = load(path)
    plan = plan_graph(scenario, run_config({}, scenario), tmp_path / "run")
    params = {spec.name: spec.parameters for spec in plan.nodes}
    assert params["piano_sim"]["step_length"] == 3.0 and params["training_agent"]["cell_size"] == 12.0
    metres = load(write_world(tmp_path / "metres", 0.04))
    config = run_config({"intermediate_agent": "heading"}, metres)
    params = {spec.name: spec.parameters for spec in plan_graph(metres, config, tmp_path / "run2").nodes}
    assert params["piano_sim"]["sensor_range"] == pytest.approx(1.2)
    assert params["corner2"]["sensor_range"] == pytest.approx(1.2)
    assert params["intermediate_agent"]["step_length"] == pytest.approx(0.16)
    assert params["intermediate_agent"]["heading_cell"] == pytest.approx(0.4)


@pytest.mark.parametrize("scale", [0.05, 0.04, 0.1, 0.3, 0.025, 0.07, 1.0 / 3.0, 0.01])
def test_the_training_node_grids_the_map_message_as_piano_train_grids_the_world(tmp_path, scale):
    """The graph's training agent takes its grid from /piano/map, whose resolution is a float32: 0.05
    there is 0.0500000007, and 240 cells of it over cells of 0.5 made 24.0000004, one column more than
    piano train's 24 (so another V and other directions at the map's edge)."""
    from nav_msgs.msg import OccupancyGrid
    from rclpy.serialization import deserialize_message, serialize_message

    from piano_contract import codec
    from training_agent.td import Grid

    world = load(write_world(tmp_path, scale)).map
    cell = 10.0 * scale
    delivered = deserialize_message(serialize_message(codec.map_message(world)), OccupancyGrid)
    ox, oy, width, height, _ = codec.map_extent(delivered)
    in_graph = Grid(ox, oy, width, height, cell)
    in_process = Grid(world.origin_x, world.origin_y, world.width, world.height, cell)
    assert (in_graph.rows, in_graph.cols) == (in_process.rows, in_process.cols) == (ROWS // 10, COLS // 10)


@pytest.mark.parametrize("agents", [("paper", "paper"), ("planner", "heading")])
def test_the_node_graph_on_a_world_in_metres_equals_piano_train_there(tmp_path, agents):
    """The simulator, corner and intermediate nodes take the scaled lengths: the composed graph on the
    1/25 world gives piano train's trace on it, step for step."""
    import os
    import subprocess

    from piano_bringup import launcher
    from piano_training.trainer import train

    path = write_world(tmp_path / "metres", 0.05)  # 0.05: a float32 resolution above it (test above)
    scenario = load(path)
    options = {"episodes": 2, "max_steps": 400, "eval_episodes": 1, "training_agent": agents[0],
               "intermediate_agent": agents[1]}
    train(scenario, run_config(options, scenario), tmp_path / "train", progress=False, trace=True)
    common = [str(path), "--episodes", "2", "--max-steps", "400", "--eval-episodes", "1",
              "--training-agent", agents[0], "--intermediate-agent", agents[1], "--trace", "--no-progress"]
    env = {**os.environ, "ROS_DOMAIN_ID": str(launcher.pick_domain_id()),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    command = [str(launcher.executable_path("piano_bringup", "piano")), "run", *common, "--composed",
               "--no-record", "--no-pictures", "-o", str(tmp_path / "run")]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    traces = [(tmp_path / name / "trace.csv").read_text().splitlines() for name in ("train", "run")]
    assert len(traces[0]) > 800 and traces[0] == traces[1]
    tables = [np.load(tmp_path / name / "tables.npz") for name in ("train", "run")]
    assert sorted(tables[0].files) == sorted(tables[1].files)
    for name in tables[0].files:  # the training agent's V too: the same grid from /piano/map
        if name != "meta":
            assert np.array_equal(tables[0][name], tables[1][name], equal_nan=True), name


# -- refused: one line naming the file and the field ---------------------------------------------

BAD = [  # (what the scenario adds, the field named, words of the reason)
    ("lengths: {step_length: 25.0}\n", "lengths.step_length", "longer than the object's width 20"),
    ("lengths: {sensor_range: 3.0}\n", "lengths.sensor_range", "shorter than a step"),
    ("lengths: {cell_size: 3.0}\n", "lengths.cell_size", "smaller than a step"),
    ("lengths: {heading_cell: 2.0}\n", "lengths.heading_cell", "smaller than a step"),
    ("lengths: {cell_size: 500.0}\n", "lengths.cell_size", "covers the whole map"),
    # the given step is to blame, not the scaled cell it outgrows
    ("lengths: {step_length: 12.0}\n", "lengths.step_length", "the training cell 10 is smaller than a step"),
    ("lengths: {step_length: 0.0}\n", "lengths.step_length", "must be positive"),
    ("lengths: {step_length: -4.0}\n", "lengths.step_length", "must be positive"),
    ("lengths: {step_length: long}\n", "lengths.step_length", "expected a number"),
    ("lengths: {step_lenght: 4.0}\n", "lengths.step_lenght", "unknown length"),
    ("lengths: {goal_half_size: 4.0}\n", "lengths.goal_half_size", "goal.half_size"),
    ("lengths: 4.0\n", "lengths", "expected a mapping"),
]


@pytest.mark.parametrize("extra, field, reason", BAD)
def test_lengths_that_cannot_work_are_refused_in_one_line(tmp_path, capsys, extra, field, reason):
    path = write_world(tmp_path, extra=extra)
    with pytest.raises(WorldError) as info:
        load_scenario(path)
    assert (info.value.path, info.value.field) == (str(path), field)
    assert reason in info.value.reason
    assert cli.main(["check", str(path)]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"piano check: {path}: {field}: ") and reason in err


def test_a_goal_narrower_than_a_step_is_refused(tmp_path, capsys):
    path = write_world(tmp_path, goal_half=1.5)
    assert cli.main(["check", str(path)]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.startswith(f"piano check: {path}: goal.half_size: the goal square (side 3) is narrower than "
                          "a step (4)")


def test_a_scaled_length_is_blamed_on_the_scale(tmp_path):
    """A scaled length that an explicit one contradicts names the explicit one; a scaled goal that the
    given step outgrows names the step."""
    path = write_world(tmp_path, 0.04, extra="lengths: {step_length: 2.0}\n")
    with pytest.raises(WorldError) as info:
        load_scenario(path)
    assert info.value.field == "lengths.step_length"
    assert "longer than the object's width 0.8" in info.value.reason


def test_a_command_line_length_that_cannot_work_is_refused_naming_the_option(tmp_path, capsys):
    path = write_world(tmp_path, 0.04)
    assert cli.main(["train", str(path), "--step-length", "1.0", "--episodes", "0", "--no-pictures",
                     "-o", str(tmp_path / "out")]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err == "piano train: --step-length: a step of 1 is longer than the object's width 0.8\n"
    assert cli.main(["train", str(path), "--sensor-range", "0.1", "--episodes", "0", "--no-pictures",
                     "-o", str(tmp_path / "out")]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.startswith("piano train: --sensor-range: the sensor range 0.1 is shorter than a step (0.16")
    with pytest.raises(SystemExit) as info:
        cli.main(["train", str(path), "--cell-size", "-1"])
    assert info.value.code == cli.EXIT_USAGE
    assert "argument --cell-size: must be a positive length, got -1" in capsys.readouterr().err


def test_a_scenario_in_metres_says_so_on_its_pictures_and_in_piano_check(tmp_path, capsys):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from piano_training.pictures import _draw_world

    metres = load(write_world(tmp_path / "metres", 0.04, extra="units: m\n"))
    assert metres.units == "m" and load(write_world(tmp_path / "paper")).units == "units"
    fig, ax = plt.subplots()
    _draw_world(ax, metres)
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x (m)", "y (m)")
    plt.close(fig)
    assert "size: 9.6 x 8 m (240 x 200 cells" in format_report(check_scenario(metres))
    bad = write_world(tmp_path / "bad", extra="units: [m]\n")
    assert cli.main(["check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "units" in err and str(bad) in err


def test_the_switch_back_zoom_stays_on_the_map():
    """The trajectory picture's zoom (1.5 object lengths each side of the switch-back) is moved onto the
    map near its edges (a world in metres with a negative origin drew it half off the map), and centred on
    a map narrower than the window."""
    from piano_training.pictures import _within

    assert _within(-2.9, 1.5, -3.0, 5.0) == -1.5  # near the low edge: moved in
    assert _within(4.8, 1.5, -3.0, 5.0) == 3.5  # near the high edge
    assert _within(1.0, 1.5, -3.0, 5.0) == 1.0  # inside: left where it is
    assert _within(10.0, 60.0, 0.0, 100.0) == 50.0  # the map narrower than the window: its middle


def test_pictures_take_the_maps_shape():
    """A map's pictures are 7 inches along its longer side (7 x 7 for the shipped square worlds), the other
    by its aspect, with room for a colorbar beside a tall map."""
    from types import SimpleNamespace

    from piano_training.pictures import _map_figsize

    assert _map_figsize(SimpleNamespace(width=800.0, height=800.0)) == (7.0, 7.0)
    assert _map_figsize(SimpleNamespace(width=8.0, height=6.0)) == (7.0, 5.25)
    assert _map_figsize(SimpleNamespace(width=60.0, height=400.0), colorbar=True) == (6.5, 7.0)
    assert _map_figsize(SimpleNamespace(width=60.0, height=400.0)) == (5.0, 7.0)
    assert _map_figsize(SimpleNamespace(width=1000.0, height=100.0)) == (7.0, 5.0)
