"""The intermediate agents one can choose (`--intermediate-agent`), by name."""

from __future__ import annotations

from .heading import HeadingIntermediateAgent
from .params import IntermediateParams
from .selector import IntermediateAgent
from .tabu import TabuIntermediateAgent

INTERMEDIATE_AGENTS = {"paper": IntermediateAgent, "tabu": TabuIntermediateAgent,
                       "heading": HeadingIntermediateAgent}


def make_intermediate_agent(mode: str, table, params: IntermediateParams = IntermediateParams(),
                            seed: int = 0):
    """table: piano_sim's JointActionTable (corner_actions, translation_angle, moves, rotation)."""
    try:
        cls = INTERMEDIATE_AGENTS[mode]
    except KeyError:
        choices = ", ".join(INTERMEDIATE_AGENTS)
        raise ValueError(f"unknown intermediate agent {mode!r} (choose from {choices})") from None
    return cls.for_table(table, params, seed)
