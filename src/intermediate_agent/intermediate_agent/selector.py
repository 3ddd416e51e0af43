"""The intermediate agent: from the 256 joint actions, the one that goes the indicated way
with the largest summed Q-value of the four corners (paper section 3.4, Fig. 6).

Candidates are the joint actions whose world-frame translation lies within the sector of the
indicated direction. Among them the largest Q_0(a_0) + ... + Q_3(a_3) wins; ties are broken by
a seeded generator (reproducible for a seed).

Deadlock rule (the paper's "geometric ambiguity": the route says go, the corners cannot):
  level 0  the sector (+-45 deg)                      normally
  level 1  the wide sector (+-90 deg)                 after widen_after steps without motion
  level 2  every joint action that moves the object   after any_after steps without motion
Joint actions tried since the object last moved are not tried again at the same pose (the
physics is deterministic, they would fail again); when a level has no untried candidate the
next level is used at once. If every moving action has failed, the memory is cleared.
With deadlock_rule off, only level 0 is used and nothing is remembered (the paper as written).
"""

from __future__ import annotations

import math

import numpy as np

from .params import IntermediateParams

N_CORNERS = 4


class IntermediateAgent:
    name = "paper"

    def __init__(self, corner_actions: np.ndarray, translation_angle: np.ndarray, moves: np.ndarray,
                 params: IntermediateParams = IntermediateParams(), seed: int = 0):
        """corner_actions (256, 4), translation_angle (256,) body frame, nan when none; moves (256,)."""
        params.validate()
        self.params = params
        self.corner_actions = np.asarray(corner_actions)
        self.translation_angle = np.asarray(translation_angle, dtype=np.float64)
        self.translates = ~np.isnan(self.translation_angle)
        self.moves = np.asarray(moves, dtype=bool)
        body_angle = np.nan_to_num(self.translation_angle)
        self._ux, self._uy = np.cos(body_angle), np.sin(body_angle)
        self._actions_of = [np.ascontiguousarray(self.corner_actions[:, i]) for i in range(N_CORNERS)]
        self.rng = np.random.default_rng([seed, 2])
        self.still_steps = 0
        self.tried = np.zeros(len(self.moves), dtype=bool)
        self.last_level = 0

    @classmethod
    def for_table(cls, table, params: IntermediateParams = IntermediateParams(), seed: int = 0):
        """Build from piano_sim's JointActionTable (or anything with the same three arrays)."""
        return cls(table.corner_actions, table.translation_angle, table.moves, params, seed)

    def begin_episode(self) -> None:
        self.still_steps = 0
        self.tried[:] = False

    def summed_q(self, proposals: np.ndarray) -> np.ndarray:
        """(4, 4) proposals (corner, action) -> (256,) sum over corners of Q_i(a_i)."""
        a = self._actions_of
        return proposals[0][a[0]] + proposals[1][a[1]] + proposals[2][a[2]] + proposals[3][a[3]]

    def in_sector(self, direction: float, theta: float, half_width: float) -> np.ndarray:
        """Joint actions translating within +-half_width of direction (world frame) at heading theta.

        |offset| <= w  <=>  cos(offset) >= cos(w), with cos(offset) a dot product of unit vectors.
        """
        relative = direction - theta  # the indicated direction in the body frame
        cos_offset = self._ux * math.cos(relative) + self._uy * math.sin(relative)
        return self.translates & (cos_offset >= math.cos(half_width) - 1e-9)

    def candidates(self, direction: float, theta: float) -> tuple[np.ndarray, int]:
        p = self.params
        if not p.deadlock_rule:
            return self.in_sector(direction, theta, p.sector), 0
        level = 0 if self.still_steps < p.widen_after else (1 if self.still_steps < p.any_after else 2)
        while True:
            if level == 0:
                mask = self.in_sector(direction, theta, p.sector)
            elif level == 1:
                mask = self.in_sector(direction, theta, p.wide_sector)
            else:
                mask = self.moves.copy()
            mask &= ~self.tried
            if mask.any():
                return mask, level
            if level == 2:
                self.tried[:] = False
                return self.moves.copy(), level
            level += 1

    def choose(self, proposals: np.ndarray, direction: float, theta: float) -> int:
        """The joint action for this step. proposals: (4, 4) Q-values, row = corner."""
        proposals = np.asarray(proposals, dtype=np.float64)
        mask, self.last_level = self.candidates(direction, theta)
        values = np.where(mask, self.summed_q(proposals), -np.inf)
        best = np.flatnonzero(values == values.max())
        return int(best[0] if len(best) == 1 else best[int(self.rng.integers(len(best)))])

    def observe(self, joint: int, moved: bool) -> None:
        """The outcome of the executed joint action."""
        if moved:
            self.still_steps = 0
            self.tried[:] = False
        else:
            self.still_steps += 1
            if self.params.deadlock_rule:
                self.tried[joint] = True
