"""Parameters of a corner learning agent, with the paper's defaults (sections 3.2 and 4)."""

from __future__ import annotations

from dataclasses import dataclass

from piano_contract.encoding import RAYS_PER_CORNER, SENSOR_LEVELS, SENSOR_RANGE


@dataclass(frozen=True)
class LearnerParams:
    alpha: float = 0.1  # step-size parameter alpha_i
    gamma: float = 0.9  # discount rate gamma_i
    initial_q: float = 2.0  # initial Q-values
    penalty: float = -1.0 / 5000  # r_i = -1 / (max step number), on collision
    sensor_range: float = SENSOR_RANGE
    sensor_levels: int = SENSOR_LEVELS
    rays: int = RAYS_PER_CORNER

    @property
    def n_states(self) -> int:
        """Five sensor levels and the peer bit: 6^5 * 2 = 15,552."""
        return self.sensor_levels ** self.rays * 2

    def validate(self) -> None:
        if not 0.0 < self.alpha <= 1.0:
            raise ValueError(f"alpha must be in (0, 1], got {self.alpha}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma}")
        if self.penalty > 0:
            raise ValueError(f"penalty must be <= 0 (a penalty), got {self.penalty}")
        if self.sensor_levels < 2 or self.rays < 1:
            raise ValueError("sensor_levels must be >= 2 and rays >= 1")
