"""A training agent that learns short routes: a model of its own moves, and shortest paths on it.

Same information as the paper's agent: the cell of its own position, the goal reward and the
outcome of its moves; no map, no knowledge of its shape. What it learns:
  - which cells it has visited;
  - for each cell and each of its 8 neighbours, how often trying to go there failed (a step
    that collided or did not move while indicating that neighbour), and whether it has ever
    gone from the cell to the neighbour;
  - the cells where it received the goal reward.
Edge costs are optimistic ("free until shown otherwise"): the length of the step between cell
centres, multiplied by (1 + failures / failure_scale); a move that works halves its failures. A wall
becomes expensive after a few failures, a narrow door that needs turning stays cheaper than a
long detour, and nothing is ever shut for good.
Before any goal is known the agent explores: it heads for the nearest unvisited cell (count-
based exploration, which stops once the goal is found). Once a goal cell is known it heads
down the shortest path to it. Paths are recomputed (Dijkstra, scipy) only when the model
changes in a way that can move them (a goal cell found, replan_after failed moves, or, while
exploring, no unvisited neighbour left); between, the direction is read off the distance field
with the current local edge costs.
The indicated direction points at the centre of the next cell on the path, so the object
keeps to cell centres instead of drifting along a cell's edge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from .params import TrainingParams
from .td import NEIGHBOURS, Grid

STEP_LENGTHS = np.hypot(NEIGHBOURS[:, 0], NEIGHBOURS[:, 1])


@dataclass(frozen=True)
class PlannerParams:
    failure_scale: float = 2.0  # each failure_scale failures add one edge length to the cost
    replan_after: int = 2  # failed moves (anywhere) after which the paths are recomputed


class PlannerTrainingAgent:
    """Mode `planner`: learned transition graph + shortest paths (see the module docstring)."""

    name = "planner"

    def __init__(self, grid: Grid, params: TrainingParams = TrainingParams(), seed: int = 0,
                 planner: PlannerParams = PlannerParams()):
        params.validate()
        self.grid = grid
        self.params = params
        self.planner = planner
        self.rng = np.random.default_rng([seed, 1])
        self.learning = True
        shape = (grid.rows, grid.cols)
        self.visited = np.zeros(shape, dtype=bool)
        self.goal = np.zeros(shape, dtype=bool)
        self.failures = np.zeros((*shape, 8), dtype=np.float64)
        self.known = np.zeros((*shape, 8), dtype=bool)  # the move to that neighbour has worked
        self.distance = np.zeros(shape)  # to the current targets (goal cells, or unvisited cells)
        self._stale = True
        self._failures_since_plan = 0
        self._target: tuple[int, int, int] | None = None  # (row, col, k) of the last indication
        self._edges = self._edge_index()

    # -- the graph ---------------------------------------------------------------------
    def _edge_index(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Flat (source, k, target) of every in-grid edge, computed once."""
        rows, cols = self.grid.rows, self.grid.cols
        r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
        sources, ks, targets = [], [], []
        for k, (dc, dr) in enumerate(NEIGHBOURS):
            r2, c2 = r + dr, c + dc
            ok = (r2 >= 0) & (r2 < rows) & (c2 >= 0) & (c2 < cols)
            sources.append((r * cols + c)[ok])
            ks.append(np.full(ok.sum(), k))
            targets.append((r2 * cols + c2)[ok])
        s, k, t = np.concatenate(sources), np.concatenate(ks), np.concatenate(targets)
        return s, k, t, STEP_LENGTHS[k] * self.grid.cell_size

    def edge_costs(self) -> np.ndarray:
        s, k, _, length = self._edges
        failures = self.failures.reshape(-1, 8)[s, k]
        return length * (1.0 + failures / self.planner.failure_scale)

    def replan(self) -> None:
        """Distance of every cell to the targets: goal cells once known, else unvisited cells."""
        s, _, t, _ = self._edges
        n = self.grid.rows * self.grid.cols
        targets = np.flatnonzero(self.goal.ravel() if self.goal.any() else ~self.visited.ravel())
        if len(targets) == 0:
            self.distance = np.zeros((self.grid.rows, self.grid.cols))
            self._stale = False
            return
        # Reverse edges: distance from a cell to the targets = distance from the targets backwards.
        graph = csr_matrix((self.edge_costs(), (t, s)), shape=(n, n))
        distance = dijkstra(graph, directed=True, indices=targets, min_only=True)
        self.distance = distance.reshape(self.grid.rows, self.grid.cols)
        self._stale = False
        self._failures_since_plan = 0

    # -- the training agent's interface --------------------------------------------------
    def begin_episode(self) -> None:
        self._target = None

    def direction(self, x: float, y: float) -> float:
        row, col = self.grid.cell(x, y)
        if self.learning and not self.visited[row, col]:
            self._visit(row, col)
        exploring = not self.goal.any()
        # Exploring next to an unvisited cell that has not refused us yet needs no global plan:
        # step into the cheapest such cell. Cells that keep refusing (walls) go to the global plan.
        local = exploring and self._has_open_unvisited_neighbour(row, col)
        if self._stale and not local:
            self.replan()
        best_k, best_value, ties = -1, math.inf, []
        for k, (dc, dr) in enumerate(NEIGHBOURS):
            r, c = row + int(dr), col + int(dc)
            if not self.grid.inside(r, c) or (local and (self.visited[r, c] or not self._open(row, col, k))):
                continue
            length = STEP_LENGTHS[k] * self.grid.cell_size
            cost = length * (1.0 + self.failures[row, col, k] / self.planner.failure_scale)
            value = cost if local else cost + self.distance[r, c]
            if value < best_value - 1e-9:
                best_k, best_value, ties = k, value, [k]
            elif abs(value - best_value) <= 1e-9:
                ties.append(k)
        if len(ties) > 1:
            best_k = ties[int(self.rng.integers(len(ties)))]
        dc, dr = NEIGHBOURS[best_k]
        self._target = (row, col, best_k)
        tx, ty = self.grid.centre(row + int(dr), col + int(dc))
        return math.atan2(ty - y, tx - x)

    def _open(self, row: int, col: int, k: int) -> bool:
        """The move has failed fewer than failure_scale times (its cost is under twice its length)."""
        return self.failures[row, col, k] < self.planner.failure_scale

    def _has_open_unvisited_neighbour(self, row: int, col: int) -> bool:
        for k, (dc, dr) in enumerate(NEIGHBOURS):
            r, c = row + int(dr), col + int(dc)
            if self.grid.inside(r, c) and not self.visited[r, c] and self._open(row, col, k):
                return True
        return False

    def update(self, x: float, y: float, next_x: float, next_y: float, *,
               reached: bool, collided: bool, moved: bool) -> None:
        if not self.learning:
            return
        s = self.grid.cell(x, y)
        s2 = self.grid.cell(next_x, next_y)
        if reached and not self.goal[s2]:
            self.goal[s2] = True
            self._stale = True
        if s2 != s:
            k = _neighbour_index(s, s2)
            if k is not None:
                self.known[s[0], s[1], k] = True
                self.failures[s[0], s[1], k] *= 0.5  # it works: forgive half its failures
            if not self.visited[s2]:
                self._visit(*s2)
            return
        if (collided or not moved) and self._target is not None and self._target[:2] == s:
            row, col, k = self._target
            self.failures[row, col, k] += 1.0
            self._failures_since_plan += 1
            if self._failures_since_plan >= self.planner.replan_after:
                self._stale = True

    def _visit(self, row: int, col: int) -> None:
        self.visited[row, col] = True
        if not self.goal.any():
            self._stale = True  # exploring: the nearest unvisited cell may have changed

    def end_episode(self, reached: bool) -> None:
        pass

    # -- tables ------------------------------------------------------------------------
    def tables(self) -> dict[str, np.ndarray]:
        return {"visited": self.visited, "goal": self.goal, "failures": self.failures, "known": self.known}

    def load_tables(self, tables: dict[str, np.ndarray]) -> None:
        for name, mine in self.tables().items():
            theirs = tables.get(name)
            if theirs is None or theirs.shape != mine.shape:
                got = None if theirs is None else theirs.shape
                raise ValueError(f"planner training agent: table {name!r} of shape {got}, "
                                 f"expected {mine.shape}")
        for name, mine in self.tables().items():
            mine[...] = tables[name]
        self._stale = True


def _neighbour_index(a: tuple[int, int], b: tuple[int, int]) -> int | None:
    dr, dc = b[0] - a[0], b[1] - a[1]
    for k, (ndc, ndr) in enumerate(NEIGHBOURS):
        if ndr == dr and ndc == dc:
            return k
    return None
