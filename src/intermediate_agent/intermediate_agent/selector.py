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

Speed: `choose` runs the candidates, the summed Q and the argmax in one compiled kernel
(`_choose_kernel`), which computes exactly what `candidates`, `summed_q` and the numpy mask and
argmax compute (same sums in the same order, same tests); the seeded tie-break stays in Python,
drawing from the same generator in the same way.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .params import IntermediateParams

N_CORNERS = 4


@numba.njit(cache=True, nogil=True)
def _choose_kernel(tables, rows, actions, ux, uy, translates, moves, tried, cos_rel, sin_rel, cos_narrow,
                   cos_wide, start_level, deadlock, best):
    """candidates + summed Q + argmax: the best joint actions into best; returns (count, level).

    Q_i(a_i) = tables[i][rows[i], a_i], summed over the corners from corner 0 on. tried is
    cleared here when every moving action has failed, as `candidates` does. One pass over the joint
    actions per level: the largest sum so far and the actions that share it, in increasing order
    (what flatnonzero(values == values.max()) gives). No candidate at all (deadlock rule off): every
    joint action ties at -inf, as the masked argmax gives.
    """
    n = actions.shape[0]
    level = start_level
    while True:
        count = _best_of_level(tables, rows, actions, ux, uy, translates, moves, tried, cos_rel, sin_rel,
                               cos_narrow if level == 0 else cos_wide, level, deadlock, best)
        if count > 0 or not deadlock:
            break
        if level == 2:
            tried[:] = False
            count = _best_of_level(tables, rows, actions, ux, uy, translates, moves, tried, cos_rel, sin_rel,
                                   cos_wide, 2, deadlock, best)
            break
        level += 1
    if count == 0:
        for j in range(n):
            best[j] = j
        count = n
    return count, level


@numba.njit(cache=True, nogil=True)
def _best_of_level(tables, rows, actions, ux, uy, translates, moves, tried, cos_rel, sin_rel, cos_limit,
                   level, deadlock, best):
    """The candidates of one level with the largest summed Q into best; their count (0: none)."""
    top = -np.inf
    count = 0
    for j in range(actions.shape[0]):
        if level == 2:
            m = moves[j]
        else:
            m = translates[j] and ux[j] * cos_rel + uy[j] * sin_rel >= cos_limit
        if not m or (deadlock and tried[j]):
            continue
        value = (tables[0][rows[0], actions[j, 0]] + tables[1][rows[1], actions[j, 1]]
                 + tables[2][rows[2], actions[j, 2]] + tables[3][rows[3], actions[j, 3]])
        if value > top:
            top = value
            count = 0
        if value == top:
            best[count] = j
            count += 1
    return count


_ROWS = np.arange(N_CORNERS, dtype=np.int64)


class IntermediateAgent:
    name = "paper"
    learning = True  # set per episode by the trainer / node: False in frozen evaluation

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
        self._actions = np.ascontiguousarray(self.corner_actions, dtype=np.int64)
        self._best = np.empty(len(self.moves), dtype=np.int64)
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

    def set_pose(self, x: float, y: float, theta: float) -> None:
        """The pose of this step, before choose(); the paper's agent does not use it."""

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
        proposals = np.ascontiguousarray(proposals, dtype=np.float64)
        return self.choose_from_tables((proposals, proposals, proposals, proposals), _ROWS, direction, theta)

    def choose_from_tables(self, tables: tuple[np.ndarray, ...], rows: np.ndarray, direction: float,
                           theta: float) -> int:
        """choose() with the proposals read in place: proposal i = tables[i][rows[i]].

        tables: the four corners' Q tables (float64, C-contiguous), rows (4,) int64 their states.
        """
        p = self.params
        if not p.deadlock_rule:
            start = 0
        else:
            still = self.still_steps
            start = 0 if still < p.widen_after else (1 if still < p.any_after else 2)
        relative = direction - theta  # the indicated direction in the body frame
        best = self._best
        count, self.last_level = _choose_kernel(
            tables, rows, self._actions, self._ux, self._uy, self.translates, self.moves, self.tried,
            math.cos(relative), math.sin(relative), math.cos(p.sector) - 1e-9, math.cos(p.wide_sector) - 1e-9,
            start, p.deadlock_rule,
            best)
        return int(best[0]) if count == 1 else int(best[int(self.rng.integers(count))])

    def tables(self) -> dict[str, np.ndarray]:
        """What it has learned, to save with the run's tables (the paper's agent learns nothing)."""
        return {}

    def load_tables(self, tables: dict[str, np.ndarray]) -> None:
        """Start from saved tables(); the paper's agent has none and ignores any."""

    def observe(self, joint: int, moved: bool) -> None:
        """The outcome of the executed joint action."""
        if moved:
            self.still_steps = 0
            self.tried[:] = False
        else:
            self.still_steps += 1
            if self.params.deadlock_rule:
                self.tried[joint] = True
