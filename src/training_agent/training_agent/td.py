"""The training agent of the paper (section 3.3): TD(0) over the x-y grid.

It has no sensors and does not know its shape. Its state is the grid cell of the object's
centre; it learns V by V(s) <- V(s) + alpha [r + gamma V(s') - V(s)] with r = 1 on reaching the
goal, and indicates the direction toward the best-valued of its 8 neighbouring cells.
Ties are broken by a seeded generator, so a run is reproducible for a given seed.

Speed: the cell, the 8 neighbours' argmax and the TD update are compiled kernels computing
exactly what the plain formulas compute (Python's float floor division, the same sums in the
same order); the seeded tie-break stays in Python, drawing from the same generator the same way.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .params import TrainingParams

# The 8 neighbours, counter-clockwise from east; the direction of neighbour k is k * 45 degrees.
NEIGHBOURS = np.array([(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)])
NEIGHBOUR_ANGLES = np.arange(8) * (math.pi / 4)
_ANGLES = [float(a) for a in NEIGHBOUR_ANGLES]
_STEPS = [(int(dr), int(dc)) for dc, dr in NEIGHBOURS]  # (row, col) offsets as Python ints


@numba.njit(cache=True, nogil=True)
def cell_of(origin_x, origin_y, cell_size, rows, cols, x, y):
    """Grid.cell: (row, col) of a point, clamped into the grid (Python's float //)."""
    col = min(cols - 1, max(0, int((x - origin_x) // cell_size)))
    row = min(rows - 1, max(0, int((y - origin_y) // cell_size)))
    return row, col


@numba.njit(cache=True, nogil=True)
def _best_neighbours(padded, dr, dc, origin_x, origin_y, cell_size, rows, cols, x, y, best):
    """The cell of (x, y) and the neighbours k whose value equals the largest, into best."""
    row, col = cell_of(origin_x, origin_y, cell_size, rows, cols, x, y)
    top = -np.inf
    for k in range(dr.shape[0]):
        value = padded[row + dr[k], col + dc[k]]
        if value > top:
            top = value
    count = 0
    for k in range(dr.shape[0]):
        if padded[row + dr[k], col + dc[k]] == top:
            best[count] = k
            count += 1
    return row, col, count


@numba.njit(cache=True, nogil=True)
def _td_update(v, origin_x, origin_y, cell_size, x, y, next_x, next_y, reached, collided, alpha, gamma,
               goal_reward, blocked_penalty, blocked_target_update, blocked_target_reward, has_target,
               target_row, target_col):
    """TDTrainingAgent.update's arithmetic on V (rows, cols); the target, when any, inside the grid."""
    rows, cols = v.shape
    r, c = cell_of(origin_x, origin_y, cell_size, rows, cols, x, y)
    if reached:
        v[r, c] += alpha * (goal_reward - v[r, c])
        return
    if collided:
        v[r, c] += alpha * (blocked_penalty + gamma * v[r, c] - v[r, c])
        if blocked_target_update and has_target and (target_row != r or target_col != c):
            v[target_row, target_col] += alpha * (blocked_target_reward + gamma * v[r, c]
                                                  - v[target_row, target_col])
        return
    r2, c2 = cell_of(origin_x, origin_y, cell_size, rows, cols, next_x, next_y)
    v[r, c] += alpha * (gamma * v[r2, c2] - v[r, c])


# A quotient this close above a whole number of cells is that number. The extent is cells x resolution:
# through the graph its resolution is OccupancyGrid's float32 (0.05 arrives as 0.0500000007, 240 cells
# over cells of 0.5 as 24.0000004 of them), and in float64 a third of a unit is off in its last bit too.
_WHOLE_CELLS = 1e-6


def cells_over(length: float, cell_size: float) -> int:
    """How many cells of cell_size cover length: at least one, and the same for a length a few parts in
    1e7 off (a map's extent in float32 or float64)."""
    quotient = length / cell_size
    return max(1, math.ceil(quotient - _WHOLE_CELLS * quotient))


class Grid:
    """The training agent's discretisation of the plane: cells of cell_size over the map's extent."""

    def __init__(self, origin_x: float, origin_y: float, width: float, height: float, cell_size: float):
        self.origin_x, self.origin_y, self.cell_size = origin_x, origin_y, cell_size
        self.cols = cells_over(width, cell_size)
        self.rows = cells_over(height, cell_size)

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
        self._dr = np.ascontiguousarray(NEIGHBOURS[:, 1] + 1, dtype=np.int64)
        self._dc = np.ascontiguousarray(NEIGHBOURS[:, 0] + 1, dtype=np.int64)
        self._best = np.empty(len(NEIGHBOURS), dtype=np.int64)
        self._frame = (float(grid.origin_x), float(grid.origin_y), float(grid.cell_size), int(grid.rows),
                       int(grid.cols))
        self.rng = np.random.default_rng([seed, 1])
        self.learning = True
        self._target: tuple[int, int] | None = None

    def begin_episode(self) -> None:
        self._target = None

    def direction(self, x: float, y: float) -> float:
        """Indicated direction (radians, world frame) toward the best-valued neighbouring cell."""
        best = self._best
        row, col, count = _best_neighbours(self._padded, self._dr, self._dc, *self._frame, x, y, best)
        k = int(best[0]) if count == 1 else int(best[int(self.rng.integers(count))])
        dr, dc = _STEPS[k]
        self._target = (row + dr, col + dc)
        return _ANGLES[k]

    def update(self, x: float, y: float, next_x: float, next_y: float, *,
               reached: bool, collided: bool, moved: bool) -> None:
        """TD(0) on the transition just made (a blocked step stays in its cell)."""
        if not self.learning:
            return
        p = self.params
        t = self._target
        rows, cols = self.v.shape
        if t is None or (0 <= t[0] < rows and 0 <= t[1] < cols):
            ox, oy, size, _, _ = self._frame
            _td_update(self.v, ox, oy, size, x, y, next_x, next_y, reached, collided, p.alpha, p.gamma,
                       p.goal_reward, p.blocked_penalty, p.blocked_target_update, p.blocked_target_reward,
                       t is not None, -1 if t is None else t[0], -1 if t is None else t[1])
            return
        s = self.grid.cell(x, y)  # a target outside the grid (a grid of one cell): numpy's indexing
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
