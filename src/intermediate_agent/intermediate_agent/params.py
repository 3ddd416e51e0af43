"""Parameters of the intermediate (internal) agent (paper section 3.4 and our deadlock rule)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class IntermediateParams:
    sector: float = math.pi / 4  # candidates translate within +-45 degrees of the indicated direction
    # Refinement 2 (SPEC "Measured pitfalls"), the deadlock rule: widen the sector to
    # wide_sector after widen_after steps without motion, allow any moving action after
    # any_after steps, and at once when no untried candidate is left.
    deadlock_rule: bool = True
    wide_sector: float = math.pi / 2
    widen_after: int = 3
    any_after: int = 6
    # Mode `heading` (intermediate_agent.heading): the cells it learns crossing headings in, and the
    # bins in which it compares headings when turning to one.
    heading_cell: float = 10.0
    turn_bin: float = 0.08
    min_concentration: float = 0.7  # mean resultant length of a move's crossing headings to turn to them

    def validate(self) -> None:
        if not 0.0 < self.sector <= math.pi:
            raise ValueError(f"sector must be in (0, pi], got {self.sector}")
        if not self.sector <= self.wide_sector <= math.pi:
            raise ValueError(f"wide_sector must be in [sector, pi], got {self.wide_sector}")
        if not 1 <= self.widen_after <= self.any_after:
            raise ValueError(f"need 1 <= widen_after ({self.widen_after}) <= any_after ({self.any_after})")
        if not self.heading_cell > 0:
            raise ValueError(f"heading_cell must be positive, got {self.heading_cell}")
        if not 0.0 < self.turn_bin <= math.pi / 2:
            raise ValueError(f"turn_bin must be in (0, pi/2], got {self.turn_bin}")
        if not 0.0 <= self.min_concentration <= 1.0:
            raise ValueError(f"min_concentration must be in [0, 1], got {self.min_concentration}")
