"""What `piano check SCENARIO` reports: the map, the free space, start and goal, the narrowest passage.

`check_scenario` never raises for geometric problems (a start in a wall, a goal outside the
map, no route at all): it reports them, so that one run shows everything that is wrong.
Format problems (missing file, broken YAML, bad fields, lengths that cannot work: piano_sim.lengths)
are raised as WorldError by world.load_scenario before there is a scenario to check. The report
holds the effective lengths, each with where it came from (set by the file, or scaled from the object).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from .lengths import LENGTH_NAMES, EffectiveLengths, level_thresholds, scenario_lengths
from .params import SimParams
from .world import LENGTH_FIELDS, Scenario, WorldError, load_scenario, resolve_scenario, validate_scenario

_FOUR_CONNECTED = ndimage.generate_binary_structure(2, 1)


@dataclass(frozen=True)
class CheckReport:
    """The findings of check_scenario; `ok` is True when nothing prevents an episode."""

    scenario: str  # scenario file
    name: str
    map_file: str
    width: float  # world units
    height: float
    cols: int  # cells
    rows: int
    resolution: float
    origin: tuple[float, float]
    free_fraction: float  # free cells / all cells
    object_length: float
    object_width: float
    start_valid: bool
    start_problem: str | None
    goal_valid: bool
    goal_problem: str | None
    narrowest_passage: float | None  # bottleneck width (world units) from start to goal; None: no route
    route_problem: str | None
    unknown_cells: int = 0  # cells the map marks unknown (-1): obstacles for the object
    lengths: EffectiveLengths | None = None  # the model's lengths (piano_sim.lengths), as every run uses them
    units: str = "units"  # the scenario's name of a world unit

    @property
    def needs_rotation(self) -> bool | None:
        """The route has a passage narrower than the object's long side (None without a route)."""
        if self.narrowest_passage is None:
            return None
        return self.narrowest_passage < self.object_length

    @property
    def ok(self) -> bool:
        return self.start_valid and self.goal_valid and self.route_problem is None


def clearance_map(scenario: Scenario) -> np.ndarray:
    """Distance (world units) from each free cell centre to the nearest obstacle cell centre.

    Outside the map counts as an obstacle (the map is padded with one occupied cell).
    Obstacle cells have clearance 0.
    """
    world = scenario.map
    free = np.pad(~world.occupied, 1, constant_values=False)
    return ndimage.distance_transform_edt(free)[1:-1, 1:-1] * world.resolution


def narrowest_passage(clearance: np.ndarray, start_cell: tuple[int, int], goal_cell: tuple[int, int]
                      ) -> float | None:
    """Bottleneck width between two cells (iy, ix) of a clearance map, or None if not connected.

    Definition: d* = the largest clearance d such that the two cells are connected through
    4-connected free cells whose clearance is >= d; the width is 2 d*. With clearance measured
    between cell centres, a straight gap of w free cells measures w (w even) or w + 1 (w odd)
    cells. Found by bisection over the distinct clearance values (connectivity only shrinks
    as d grows), one connected-component labelling per probe.
    """
    ends = (clearance[start_cell], clearance[goal_cell])
    if min(ends) <= 0:
        return None
    values = np.unique(clearance[clearance > 0])
    values = values[values <= min(ends)]

    def connected(d: float) -> bool:
        labels, _ = ndimage.label(clearance >= d, structure=_FOUR_CONNECTED)
        return labels[start_cell] != 0 and labels[start_cell] == labels[goal_cell]

    lo, hi = 0, len(values) - 1  # invariant: connected(values[lo]) once checked
    if not connected(values[lo]):
        return None
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if connected(values[mid]):
            lo = mid
        else:
            hi = mid - 1
    return 2.0 * float(values[lo])


def _cell(scenario: Scenario, x: float, y: float) -> tuple[int, int]:
    world = scenario.map
    return (int(np.floor((y - world.origin_y) / world.resolution)),
            int(np.floor((x - world.origin_x) / world.resolution)))


def _goal_problem(scenario: Scenario) -> str | None:
    world, goal = scenario.map, scenario.goal
    x0, x1 = goal.x - goal.half_size, goal.x + goal.half_size
    y0, y1 = goal.y - goal.half_size, goal.y + goal.half_size
    if not world.contains(goal.x, goal.y):
        return f"centre ({goal.x:g}, {goal.y:g}) is outside the map"
    right, top = world.origin_x + world.width, world.origin_y + world.height
    if x0 < world.origin_x or y0 < world.origin_y or x1 > right or y1 > top:
        return (f"the square [{x0:g}, {x1:g}] x [{y0:g}, {y1:g}] reaches outside the map "
                f"[{world.origin_x:g}, {right:g}] x [{world.origin_y:g}, {top:g}]")
    r = world.resolution
    ix0 = int(np.floor((x0 - world.origin_x) / r))
    ix1 = int(np.ceil((x1 - world.origin_x) / r))
    iy0 = int(np.floor((y0 - world.origin_y) / r))
    iy1 = int(np.ceil((y1 - world.origin_y) / r))
    blocked = int(world.occupied[iy0:iy1, ix0:ix1].sum())
    if blocked:
        return f"the square [{x0:g}, {x1:g}] x [{y0:g}, {y1:g}] overlaps {blocked} obstacle cells"
    return None


def check_scenario(scenario: Scenario | str | Path) -> CheckReport:
    """Check a loaded scenario (or a scenario path / shipped world name, loaded first).

    Reports the map (file, size, free fraction), whether the start pose is inside the map
    and free for the object, whether the goal square lies inside the map and free of
    obstacles, and the narrowest passage on the way from start to goal (see
    narrowest_passage: twice the bottleneck clearance of the free space between the start
    cell and the goal cell). The route needs rotation when that passage is narrower than the
    object's length; it is impassable when not wider than the object's width.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(resolve_scenario(scenario))
    world, spec = scenario.map, scenario.object
    start_problem = None
    try:
        validate_scenario(scenario)
    except WorldError as exc:
        if exc.field != "goal":  # the goal is reported below, with more detail
            start_problem = f"{exc.field}: {exc.reason}" if exc.field != "start" else exc.reason
    goal_problem = _goal_problem(scenario)

    clearance = clearance_map(scenario)
    narrowest = None
    route_problem = None
    start, goal = scenario.start, scenario.goal
    if world.contains(start.x, start.y) and world.contains(goal.x, goal.y):
        narrowest = narrowest_passage(clearance, _cell(scenario, start.x, start.y),
                                      _cell(scenario, goal.x, goal.y))
        if narrowest is None:
            route_problem = "no free path from the start to the goal"
        elif narrowest <= spec.width:
            route_problem = (f"the narrowest passage ({narrowest:g}) is not wider than the object "
                             f"({spec.width:g})")
    else:
        route_problem = "start or goal outside the map"
    return CheckReport(
        scenario=scenario.path, name=scenario.name, map_file=scenario.map_path,
        width=world.width, height=world.height, cols=world.cols, rows=world.rows,
        resolution=world.resolution, origin=(world.origin_x, world.origin_y),
        free_fraction=float(1.0 - world.occupied.mean()),
        object_length=spec.length, object_width=spec.width,
        start_valid=start_problem is None, start_problem=start_problem,
        goal_valid=goal_problem is None, goal_problem=goal_problem,
        narrowest_passage=narrowest, route_problem=route_problem, unknown_cells=world.unknown_cells,
        lengths=scenario_lengths(scenario), units=scenario.units)


def format_report(report: CheckReport) -> str:
    """Human-readable report, one fact per line; the first line names the scenario."""
    def verdict(valid: bool, problem: str | None) -> str:
        return "yes" if valid else f"NO ({problem})"

    lines = [
        f"scenario {report.name}: {report.scenario}",
        f"  map: {report.map_file}",
        f"  size: {report.width:g} x {report.height:g} "
        f"{'world units' if report.units == 'units' else report.units} ({report.cols} x {report.rows} cells, "
        f"resolution {report.resolution:g}, origin ({report.origin[0]:g}, {report.origin[1]:g}))",
        f"  free fraction: {report.free_fraction:.3f}",
        f"  unknown cells: {report.unknown_cells} (counted as obstacles)",
        f"  object: {report.object_length:g} x {report.object_width:g}",
        *_length_lines(report.lengths),
        f"  start valid: {verdict(report.start_valid, report.start_problem)}",
        f"  goal valid: {verdict(report.goal_valid, report.goal_problem)}",
    ]
    if report.narrowest_passage is None:
        lines.append(f"  narrowest passage: none ({report.route_problem})")
    else:
        relation = "<" if report.needs_rotation else ">="
        rotation = "yes" if report.needs_rotation else "no"
        lines.append(f"  narrowest passage start -> goal: {report.narrowest_passage:g} "
                     f"({relation} length {report.object_length:g}: needs rotation: {rotation})")
        if report.route_problem:
            lines.append(f"  route: NO ({report.route_problem})")
    lines.append(f"  result: {'ok' if report.ok else 'PROBLEMS'}")
    return "\n".join(lines)


def _length_lines(lengths: EffectiveLengths | None) -> list[str]:
    """The effective lengths, each with where it came from (the file's field, or scaled from the object)."""
    if lengths is None:
        return []
    lines = [f"  lengths (world units; scaled = the paper's value for 40 x 20 x {lengths.factor:g}):"]
    for name in LENGTH_NAMES:
        value = getattr(lengths.values, name)
        source = f"set by {LENGTH_FIELDS[name]}" if lengths.given(name) else "scaled"
        extra = ""
        if name == "sensor_range":
            levels = SimParams().sensor_levels
            bounds = ", ".join(f"{t:g}" for t in level_thresholds(value, levels))
            extra = f"; {levels} levels, rising at {bounds}"
        if name == "step_length":
            extra = f"; the tabu memory's pose bin: step / 4 = {value / 4:g}"
        lines.append(f"    {name}: {value:g} ({source}{extra})")
    return lines
