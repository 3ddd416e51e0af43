"""The model's lengths in world units, and how a scenario's object scales them (docs/worlds.md, "Lengths").

The paper states its lengths for a 40 x 20 object: a step of 4, a sensor range of 30 (six levels, equal
bins of 6), a training cell of 10; this project adds the heading agent's cell (10) and the goal's default
half size (20). (The tabu memory's pose bin is no length of its own: the step / 4, one corner's push.)
A scenario's object of length L scales them all by L / 40 by default, so a 1.6 x 0.8 m object gets a
step of 0.16 m and a range of 1.2 m. The long side sets the factor (the sensors, the grids and the goal
are measured against the object's reach); only the step also keeps within the paper's step / width ratio
(1/5), so an object thinner than 2:1 gets a shorter step than L / 10 rather than one that sweeps most of
its own width. A scenario may set any of them (world units); `refusal` names a combination that cannot
work. Plain Python, read by the loader, `piano check`, the run options and the node graph's plan alike.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields

from .geometry import ObjectSpec

PAPER_OBJECT = ObjectSpec()  # 40 x 20, the object the paper's lengths are stated for
SCALED, GIVEN = "scaled", "scenario"  # where an effective length came from


@dataclass(frozen=True)
class Lengths:
    """The model's lengths in world units; the defaults are the paper's, for its 40 x 20 object."""

    step_length: float = 4.0  # centre translation of a unanimous push ("movement length 4")
    sensor_range: float = 30.0  # range of the corners' rays; the levels are range / (levels - 1) wide
    cell_size: float = 10.0  # the training agent's x-y grid
    heading_cell: float = 10.0  # the heading intermediate agent's grid of learned crossings
    goal_half_size: float = 20.0  # the goal square's default half size (goal.half_size overrides)


PAPER_LENGTHS = Lengths()
LENGTH_NAMES = tuple(f.name for f in fields(Lengths))
SCENARIO_KEYS = tuple(name for name in LENGTH_NAMES if name != "goal_half_size")  # keys of `lengths:`


@dataclass(frozen=True)
class EffectiveLengths:
    """A scenario's lengths, with where each came from (SCALED from the object, or GIVEN by the file)."""

    values: Lengths
    sources: Mapping[str, str]
    factor: float  # object length / 40

    def given(self, name: str) -> bool:
        return self.sources[name] == GIVEN


def scale_factor(spec: ObjectSpec) -> float:
    """The factor of every scaled length: the object's long side over the paper's 40."""
    return spec.length / PAPER_OBJECT.length


def scaled_lengths(spec: ObjectSpec) -> Lengths:
    """The paper's lengths scaled to the object; the step also keeps within the paper's step / width."""
    factor = scale_factor(spec)
    values = {name: getattr(PAPER_LENGTHS, name) * factor for name in LENGTH_NAMES}
    width_factor = spec.width / PAPER_OBJECT.width
    values["step_length"] = PAPER_LENGTHS.step_length * min(factor, width_factor)
    return Lengths(**values)


def resolve_lengths(spec: ObjectSpec, given: Mapping[str, float] | None = None) -> EffectiveLengths:
    """The effective lengths of an object: the given ones (world units) as they are, the others scaled."""
    given = dict(given or {})
    unknown = sorted(set(given) - set(LENGTH_NAMES))
    if unknown:
        raise KeyError(f"unknown length {unknown[0]!r} (known: {', '.join(LENGTH_NAMES)})")
    scaled = scaled_lengths(spec)
    values = {name: float(given.get(name, getattr(scaled, name))) for name in LENGTH_NAMES}
    sources = {name: GIVEN if name in given else SCALED for name in LENGTH_NAMES}
    return EffectiveLengths(Lengths(**values), sources, scale_factor(spec))


def scenario_lengths(scenario) -> EffectiveLengths:
    """The effective lengths of a loaded scenario (piano_sim.world.Scenario): what every run uses."""
    return resolve_lengths(scenario.object, scenario.lengths_given)


def effective_lengths(scenario=None, **given: float | None) -> Lengths:
    """The lengths a run or a node uses: each given one (world units; None or 0, a ROS parameter left unset,
    is not given) wins, else the scenario's effective one (scenario_lengths), else the paper's.

    A node that loads the scenario calls it with its own length parameters, e.g. the simulator node:
    effective_lengths(scenario, step_length=step_length_parameter, sensor_range=sensor_range_parameter).
    """
    chosen = {name: float(value) for name, value in given.items() if value}
    unknown = sorted(set(given) - set(LENGTH_NAMES))
    if unknown:
        raise KeyError(f"unknown length {unknown[0]!r} (known: {', '.join(LENGTH_NAMES)})")
    if scenario is None:
        return Lengths(**{**{name: getattr(PAPER_LENGTHS, name) for name in LENGTH_NAMES}, **chosen})
    return resolve_lengths(scenario.object, {**dict(scenario.lengths_given), **chosen}).values


def level_thresholds(sensor_range: float, levels: int) -> list[float]:
    """The ranges at which the level rises: level k is [k, k + 1) x range / (levels - 1); beyond: the top."""
    width = sensor_range / (levels - 1)
    return [k * width for k in range(1, levels)]


def refusal(lengths: EffectiveLengths, spec: ObjectSpec, map_size: tuple[float, float] | None = None
            ) -> tuple[str, str] | None:
    """The first combination that cannot work, as (length name, reason), or None.

    The name is the given length of the pair when only one was given (the scaled one follows the object);
    map_size (width, height) adds the check that the training grid has more than one cell.
    """
    v = lengths.values
    for name in LENGTH_NAMES:
        value = getattr(v, name)
        if not (math.isfinite(value) and value > 0):
            return name, f"must be a positive length, got {value:g}"
    pairs = [
        ("step_length", None, v.step_length > spec.width,
         f"a step of {v.step_length:g} is longer than the object's width {spec.width:g}"),
        ("sensor_range", "step_length", v.sensor_range < v.step_length,
         f"the sensor range {v.sensor_range:g} is shorter than a step ({v.step_length:g}): the corners "
         "would hit what they cannot sense"),
        ("cell_size", "step_length", v.cell_size < v.step_length,
         f"the training cell {v.cell_size:g} is smaller than a step ({v.step_length:g}): moves would "
         "jump over cells"),
        ("heading_cell", "step_length", v.heading_cell < v.step_length,
         f"the heading cell {v.heading_cell:g} is smaller than a step ({v.step_length:g}): crossings "
         "would skip cells"),
        ("goal_half_size", "step_length", 2 * v.goal_half_size < v.step_length,
         f"the goal square (side {2 * v.goal_half_size:g}) is narrower than a step "
         f"({v.step_length:g}): the centre can step over it"),
    ]
    if map_size is not None:
        width, height = map_size
        pairs.append(("cell_size", None, v.cell_size >= width and v.cell_size >= height,
                      f"the training cell {v.cell_size:g} covers the whole map ({width:g} x {height:g}): "
                      "the training agent could indicate no direction"))
    for name, other, bad, reason in pairs:
        if bad:
            blamed = other if other is not None and lengths.given(other) and not lengths.given(name) else name
            return blamed, reason
    return None
