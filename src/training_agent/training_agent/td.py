"""The training agent of the paper (section 3.3): TD(0) over the x-y grid.

It has no sensors and does not know its shape. Its state is the grid cell of the object's
centre; it learns V by V(s) <- V(s) + alpha [r + gamma V(s') - V(s)] with r = 1 on reaching the
goal, and indicates the direction toward the best-valued of its 8 neighbouring cells.
Ties are broken by a seeded generator, so a run is reproducible for a given seed.
"""

from __future__ import annotations

import math

import numpy as np

from .params import TrainingParams

# The 8 neighbours, counter-clockwise from east; the direction of neighbour k is k * 45 degrees.
NEIGHBOURS = np.array([(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)])
NEIGHBOUR_ANGLES = np.arange(8) * (math.pi / 4)


class Grid:
    """The training agent's discretisation of the plane: cells of cell_size over the map's extent."""

    def __init__(self, origin_x: float, origin_y: float, width: float, height: float, cell_size: float):
        self.origin_x, self.origin_y, self.cell_size = origin_x, origin_y, cell_size
        self.cols = max(1, math.ceil(width / cell_size))
        self.rows = max(1, math.ceil(height / cell_size))

    def cell(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of a point, clamped into the grid."""
        col = min(self.cols - 1, max(0, int((x - self.origin_x) // self.cell_size)))
        row = min(self.rows - 1, max(0, int((y - self.origin_y) // self.cell_size)))
        return row, col

    def centre(self, row: int, col: int) -> tuple[float, float]:
        return (self.origin_x + (col + 0.5) * self.cell_size, self.origin_y + (row + 0.5) * self.cell_size)

    def inside(self, row: int, col: int) -> bool:
        return 0 <= row < self.rows and 0 <= col < self.cols


class TDTrainingAgent:
    """The paper's training agent (mode `paper`), with refinement 1 switchable in TrainingParams."""

    name = "paper"

    def __init__(self, grid: Grid, params: TrainingParams = TrainingParams(), seed: int = 0):
        params.validate()
        self.grid = grid
        self.params = params
        # V lives inside a border of -inf, so the 8 neighbours of any cell are one fancy index.
        self._padded = np.full((grid.rows + 2, grid.cols + 2), -np.inf)
        self.v = self._padded[1:-1, 1:-1]
        self.v[...] = params.initial_v
        self._dr = NEIGHBOURS[:, 1] + 1
        self._dc = NEIGHBOURS[:, 0] + 1
        self.rng = np.random.default_rng([seed, 1])
        self.learning = True
        self._target: tuple[int, int] | None = None

    def begin_episode(self) -> None:
        self._target = None

    def direction(self, x: float, y: float) -> float:
        """Indicated direction (radians, world frame) toward the best-valued neighbouring cell."""
        row, col = self.grid.cell(x, y)
        values = self._padded[row + self._dr, col + self._dc]
        best = np.flatnonzero(values == values.max())
        k = int(best[0] if len(best) == 1 else best[int(self.rng.integers(len(best)))])
        self._target = (row + int(NEIGHBOURS[k][1]), col + int(NEIGHBOURS[k][0]))
        return float(NEIGHBOUR_ANGLES[k])

    def update(self, x: float, y: float, next_x: float, next_y: float, *,
               reached: bool, collided: bool, moved: bool) -> None:
        """TD(0) on the transition just made (a blocked step stays in its cell)."""
        if not self.learning:
            return
        p = self.params
        s = self.grid.cell(x, y)
        if reached:
            self.v[s] += p.alpha * (p.goal_reward - self.v[s])  # terminal: V(goal) = 0
            return
        if collided:
            self.v[s] += p.alpha * (p.blocked_penalty + p.gamma * self.v[s] - self.v[s])
            if p.blocked_target_update and self._target is not None and self._target != s:
                t = self._target
                self.v[t] += p.alpha * (p.blocked_target_reward + p.gamma * self.v[s] - self.v[t])
            return
        s2 = self.grid.cell(next_x, next_y)
        self.v[s] += p.alpha * (p.gamma * self.v[s2] - self.v[s])

    def end_episode(self, reached: bool) -> None:
        pass

    # -- tables ------------------------------------------------------------------------
    def tables(self) -> dict[str, np.ndarray]:
        return {"v": self.v}

    def load_tables(self, tables: dict[str, np.ndarray]) -> None:
        v = tables.get("v")
        if v is None or v.shape != self.v.shape:
            got = None if v is None else v.shape
            raise ValueError(f"training agent: V grid of shape {got}, expected {self.v.shape}")
        self.v[...] = v
