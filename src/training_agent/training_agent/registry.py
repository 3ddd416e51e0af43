"""The training agents one can choose (`--training-agent`), by name."""

from __future__ import annotations

from .params import TrainingParams
from .planner import PlannerTrainingAgent
from .td import Grid, TDTrainingAgent

TRAINING_AGENTS = {"paper": TDTrainingAgent, "planner": PlannerTrainingAgent}


def make_training_agent(mode: str, grid: Grid, params: TrainingParams = TrainingParams(), seed: int = 0):
    try:
        cls = TRAINING_AGENTS[mode]
    except KeyError:
        choices = ", ".join(TRAINING_AGENTS)
        raise ValueError(f"unknown training agent {mode!r} (choose from {choices})") from None
    return cls(grid, params, seed)
