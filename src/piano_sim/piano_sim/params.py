"""The simulator's parameters, with the paper's defaults (section 4), in one place; scenario_sim_params
gives a scenario's (its lengths follow its object, piano_sim.lengths)."""

from __future__ import annotations

from dataclasses import dataclass

from piano_contract.encoding import SENSOR_LEVELS, SENSOR_RANGE

from .lengths import effective_lengths


@dataclass(frozen=True)
class SimParams:
    # "movement length is 4 per step": a unanimous push moves the centre 4 (for the paper's 40 x 20 object;
    # a scenario's: scenario_sim_params)
    step_length: float = 4.0
    sensor_range: float = SENSOR_RANGE  # sensor range = 30
    sensor_levels: int = SENSOR_LEVELS  # sensibility = 6 levels
    max_steps: int = 5000  # "the max step number is 5000"

    def validate(self) -> None:
        if not self.step_length > 0:
            raise ValueError(f"step_length must be positive, got {self.step_length}")
        if not self.sensor_range > 0:
            raise ValueError(f"sensor_range must be positive, got {self.sensor_range}")
        if self.sensor_levels < 2:
            raise ValueError(f"sensor_levels must be at least 2, got {self.sensor_levels}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be at least 1, got {self.max_steps}")


def scenario_sim_params(scenario, max_steps: int = SimParams.max_steps, *, step_length: float | None = None,
                        sensor_range: float | None = None) -> SimParams:
    """The simulator's parameters on a scenario (piano_sim.world.Scenario): its effective step length and
    sensor range (piano_sim.lengths), unless given (None or 0: not given; the simulator node's parameters),
    what `piano train` and the node graph simulate it with."""
    lengths = effective_lengths(scenario, step_length=step_length, sensor_range=sensor_range)
    return SimParams(step_length=lengths.step_length, sensor_range=lengths.sensor_range, max_steps=max_steps)
