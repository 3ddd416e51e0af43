"""Parameters of the training agent, with the paper's defaults (sections 3.3 and 4)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TrainingParams:
    alpha: float = 0.1  # step-size parameter alpha_e
    gamma: float = 0.9  # discount rate gamma_e
    initial_v: float = 2.0  # initial V-value
    goal_reward: float = 1.0  # r_e = 1 when the agents reach the goal
    cell_size: float = 10.0  # x-y grid of the state (SPEC default)
    blocked_penalty: float = -1.0 / 5000  # reward of V(s) when a step is blocked (the paper's penalty)
    # Refinement 1 (SPEC "Measured pitfalls"): after a blocked step, the cell pointed at gets
    # V[target] += alpha (blocked_target_reward + gamma V[current] - V[target]).
    blocked_target_update: bool = True
    blocked_target_reward: float = 0.0

    def validate(self) -> None:
        if not 0.0 < self.alpha <= 1.0:
            raise ValueError(f"alpha must be in (0, 1], got {self.alpha}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma}")
        if not self.cell_size > 0:
            raise ValueError(f"cell_size must be positive, got {self.cell_size}")
