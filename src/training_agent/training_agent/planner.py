"""A training agent that learns short routes: a model of its own moves, and shortest paths on it.

Same information as the paper's agent: the cell of its own position, the goal reward and the
outcome of its moves; no map, no knowledge of its shape. What it learns:
  - which cells it has visited;
  - for each cell and each of its 8 neighbours, how often trying to go there failed (a step
    that collided or did not move while indicating that neighbour), and whether it has ever
    gone from the cell to the neighbour;
  - the cells where it received the goal reward.
Edge costs are optimistic ("free until shown otherwise"): the length of the step between cell
centres, multiplied by (1 + (failures of the move + failed entries into its target, when that
cell was never entered) / failure_scale); a move that works halves its failures. A wall becomes
expensive from every side after a few failures, a narrow door that needs turning stays cheaper
than a long detour, and nothing is ever shut for good. While exploring, stall_steps steps that
move but stay in the cell count as one failure too (a cell the object slides along but cannot
get into would otherwise hold it for ever).
Before any goal is known the agent explores: it heads for the nearest cell of an unvisited
exploration block (explore_block x explore_block cells; count-based exploration, which stops
once the goal is found). A goal square at least twice a block's side wide holds a whole block,
so visiting every block finds it; 2 x 2 blocks of 10-unit cells need a goal of 40 or more, as
every shipped world has, and cover a room in a quarter of the visits cells would need. A cell
that has refused refuse_limit entries (summed over the moves into it) is no longer a target: it
is most likely inside a wall. Once a goal cell is known the agent heads down the shortest path
to it. Paths are recomputed (Dijkstra, scipy) when a goal cell is found, after replan_after
failed moves, when exploration reaches the cell it was heading for, and whenever failures since
the last plan make the planned move dearer than planned; between, the direction is read off the
distance field with the current local edge costs. That last rule keeps every indication a step
of a shortest path, so two cells can never point at each other (on `rooms` they did, for
thousands of steps, with no failure left to trigger a replan).
The indicated direction points at the centre of the next cell on the path, so the object
keeps to cell centres instead of drifting along a cell's edge.
With learning off (frozen evaluation) the tables do not change, but, like the tabu intermediate
agent, the agent keeps a working memory for the episode: failed moves raise their cost in an
episode-local copy of the failure counts and trigger replans, so that a frozen policy stuck at
a wall turns elsewhere instead of pointing into it for ever. The copy is dropped at the next
episode's start (eval_memory=False: the frozen tables alone). Exploration is optimistic, a frozen
policy is not: with learning off, a move never made costs eval_unknown_cost times more, so the
evaluation keeps to moves that have worked.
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
    explore_block: int = 2  # exploration targets blocks of this many cells a side
    refuse_limit: float = 4.0  # failed entries after which an unvisited cell is no target
    eval_memory: bool = True  # with learning off, failures of this episode count (working memory)
    stall_steps: int = 8  # exploring: steps inside the cell toward one neighbour that count as a failure
    eval_unknown_cost: float = 100.0  # with learning off, a move never made costs this many times more

    def validate(self) -> None:
        if not self.failure_scale > 0:
            raise ValueError(f"failure_scale must be positive, got {self.failure_scale}")
        if self.replan_after < 1 or self.explore_block < 1 or self.stall_steps < 1:
            raise ValueError("replan_after, explore_block and stall_steps must be at least 1")
        if not self.eval_unknown_cost >= 1.0:
            raise ValueError(f"eval_unknown_cost must be at least 1, got {self.eval_unknown_cost}")
        if not self.refuse_limit > 0:
            raise ValueError(f"refuse_limit must be positive, got {self.refuse_limit}")


class PlannerTrainingAgent:
    """Mode `planner`: learned transition graph + shortest paths (see the module docstring)."""

    name = "planner"

    def __init__(self, grid: Grid, params: TrainingParams = TrainingParams(), seed: int = 0,
                 planner: PlannerParams = PlannerParams()):
        params.validate()
        planner.validate()
        self.grid = grid
        self.params = params
        self.planner = planner
        self.rng = np.random.default_rng([seed, 1])
        self.learning = True
        shape = (grid.rows, grid.cols)
        self.visited = np.zeros(shape, dtype=bool)
        b = planner.explore_block
        self._block_of = (np.arange(grid.rows)[:, None] // b, np.arange(grid.cols)[None, :] // b)
        self.block_visited = np.zeros((-(-grid.rows // b), -(-grid.cols // b)), dtype=bool)
        self.goal = np.zeros(shape, dtype=bool)
        self.failures = np.zeros((*shape, 8), dtype=np.float64)
        self._failures = self.failures  # what the costs read: the table, or this episode's copy (eval)
        self._entry_penalty = np.zeros(shape)  # per unvisited cell: failed entries into it (at the last plan)
        self._plan_failures = self.failures.copy()  # the failure counts the distance field was computed with
        self._unknown_factor = np.ones((*shape, 8))  # cost factor of each move: > 1 for unknown ones in eval
        self.known = np.zeros((*shape, 8), dtype=bool)  # the move to that neighbour has worked
        self.distance = np.zeros(shape)  # to the current targets (goal cells, or unvisited cells)
        self._stale = True
        self._failures_since_plan = 0
        self._target: tuple[int, int, int] | None = None  # (row, col, k) of the last indication
        self._stalled = 0  # steps that moved but stayed in the cell, pointed at the same neighbour
        self._edges = self._edge_index()
        self._graph = self._reverse_graph()

    # -- the graph ---------------------------------------------------------------------
    def _edge_index(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(source cell, flat index of the move = source * 8 + k, target cell, length) of every
        in-grid move, computed once, in the order of the reversed graph's CSR data (by target, then
        source), so that a replan writes the costs straight into it."""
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
        order = np.lexsort((s, t))
        s, k, t = s[order], k[order], t[order]
        return s, s * 8 + k, t, STEP_LENGTHS[k] * self.grid.cell_size

    def _reverse_graph(self) -> csr_matrix:
        """The reversed moves (target -> source) as a CSR matrix built once: replans only rewrite
        its data (the edges are already in its order)."""
        s, _, t, _ = self._edges
        n = self.grid.rows * self.grid.cols
        indptr = np.concatenate([[0], np.cumsum(np.bincount(t, minlength=n))])
        return csr_matrix((np.ones(len(s)), s, indptr), shape=(n, n))

    def refused(self) -> np.ndarray:
        """Failed entries into each cell, summed over the moves into it (flat)."""
        _, move, t, _ = self._edges
        return np.bincount(t, weights=self._failures.ravel()[move], minlength=self.grid.rows * self.grid.cols)

    def edge_costs(self) -> np.ndarray:
        """Length x (1 + (failures of the move + failed entries into an unvisited target) / failure_scale):
        a cell never entered that refuses from every side (a wall) gets dear from every side too,
        instead of staying a free way through for the moves that have not tried it yet."""
        _, move, t, length = self._edges
        failures = self._failures.ravel()[move] + self._entry_penalty.ravel()[t]
        costs = length * (1.0 + failures / self.planner.failure_scale)
        if not self.learning:
            costs *= self._unknown_factor.ravel()[move]
        return costs

    def exploration_targets(self, refused: np.ndarray) -> np.ndarray:
        """Cells of unvisited blocks that have not refused refuse_limit entries (flat indices)."""
        unvisited = ~self.block_visited[self._block_of].ravel()
        return np.flatnonzero(unvisited & (refused < self.planner.refuse_limit))

    def replan(self) -> None:
        """Distance of every cell to the targets: goal cells once known, else exploration targets."""
        refused = self.refused()
        self._entry_penalty = np.where(self.visited, 0.0, refused.reshape(self.visited.shape))
        targets = np.flatnonzero(self.goal.ravel()) if self.goal.any() else self.exploration_targets(refused)
        if len(targets) == 0:
            self.distance = np.zeros((self.grid.rows, self.grid.cols))
            self._stale = False
            return
        # Reverse edges: distance from a cell to the targets = distance from the targets backwards.
        graph = self._graph
        graph.data = self.edge_costs()
        self._plan_failures = self._failures.copy()
        distance = dijkstra(graph, directed=True, indices=targets, min_only=True)
        self.distance = distance.reshape(self.grid.rows, self.grid.cols)
        self._stale = False
        self._failures_since_plan = 0

    # -- the training agent's interface --------------------------------------------------
    def begin_episode(self) -> None:
        self._target, self._stalled = None, 0
        working = not self.learning and self.planner.eval_memory
        self._failures = self.failures.copy() if working else self.failures
        # Exploration is optimistic, evaluation is not: a frozen policy keeps to moves that have worked.
        self._unknown_factor = (np.where(self.known, 1.0, self.planner.eval_unknown_cost) if not self.learning
                                else np.ones_like(self.failures))
        self._stale = True

    def direction(self, x: float, y: float) -> float:
        row, col = self.grid.cell(x, y)
        if self.learning and not self.visited[row, col]:
            self._visit(row, col)
        exploring = not self.goal.any()
        # Exploring next to an unvisited cell that has not refused us yet needs no global plan:
        # step into the cheapest such cell. Cells that keep refusing (walls) go to the global plan.
        local = exploring and self._has_open_unvisited_neighbour(row, col)
        # While exploring, the plan holds until the cell it led to is reached (a target's block
        # visited on the way changes only which target is nearest).
        if not local and (self._stale or (exploring and self.distance[row, col] == 0.0)):
            self.replan()
        best_k, best_value, ties = self._best_moves(row, col, local)
        if not local and best_value > self.distance[row, col] + 1e-6:
            # Failures since the plan made the planned way dearer: plan again now, or two cells can
            # end up pointing at each other with no failure left to trigger a replan.
            self.replan()
            best_k, best_value, ties = self._best_moves(row, col, local)
        if len(ties) > 1:
            best_k = ties[int(self.rng.integers(len(ties)))]
        dc, dr = NEIGHBOURS[best_k]
        if self._target != (row, col, best_k):
            self._target, self._stalled = (row, col, best_k), 0
        tx, ty = self.grid.centre(row + int(dr), col + int(dc))
        return math.atan2(ty - y, tx - x)

    def _best_moves(self, row: int, col: int, local: bool) -> tuple[int, float, list[int]]:
        """The neighbours of least cost (+ distance, unless local): (one of them, the cost, all)."""
        best_k, best_value, ties = -1, math.inf, []
        for k, (dc, dr) in enumerate(NEIGHBOURS):
            r, c = row + int(dr), col + int(dc)
            if not self.grid.inside(r, c) or (local and not self._explorable(row, col, k)):
                continue
            length = STEP_LENGTHS[k] * self.grid.cell_size
            # Failures since the plan count at once; a forgiven move stays at its planned cost until the
            # next plan (else two cells whose moves were forgiven can point at each other for ever).
            failures = (max(self._failures[row, col, k], self._plan_failures[row, col, k])
                        + self._entry_penalty[r, c])
            cost = length * (1.0 + failures / self.planner.failure_scale) * self._unknown_factor[row, col, k]
            value = cost if local else cost + self.distance[r, c]
            if value < best_value - 1e-9:
                best_k, best_value, ties = k, value, [k]
            elif abs(value - best_value) <= 1e-9:
                ties.append(k)
        return best_k, best_value, ties

    def _explorable(self, row: int, col: int, k: int) -> bool:
        """Neighbour k lies in an unvisited block and the move there has failed fewer than
        failure_scale times (its cost is under twice its length)."""
        dc, dr = NEIGHBOURS[k]
        r, c = row + int(dr), col + int(dc)
        b = self.planner.explore_block
        return (not self.block_visited[r // b, c // b]
                and self._failures[row, col, k] < self.planner.failure_scale)

    def _has_open_unvisited_neighbour(self, row: int, col: int) -> bool:
        for k, (dc, dr) in enumerate(NEIGHBOURS):
            if self.grid.inside(row + int(dr), col + int(dc)) and self._explorable(row, col, k):
                return True
        return False

    def update(self, x: float, y: float, next_x: float, next_y: float, *,
               reached: bool, collided: bool, moved: bool) -> None:
        if not self.learning and self._failures is self.failures:
            return  # frozen, and no working memory
        s = self.grid.cell(x, y)
        s2 = self.grid.cell(next_x, next_y)
        if not self.learning:  # frozen: only this episode's copy of the failures changes
            if s2 == s:
                self._count_failure(s, collided, moved)
            return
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
        self._count_failure(s, collided, moved)

    def _count_failure(self, cell: tuple[int, int], collided: bool, moved: bool) -> None:
        """A step that stayed in the cell the last indication was made from fails when it collided
        or did not move; while exploring, also every stall_steps steps that moved without leaving the
        cell (the object slides or turns along a wall but does not get in: the cell is hard to enter,
        and as an exploration target it would hold the agent for ever)."""
        if self._target is None or self._target[:2] != cell:
            return
        if moved and not collided:
            if self.goal.any():
                return  # with a route known, slow progress (turning through a door) is no failure
            self._stalled += 1
            if self._stalled < self.planner.stall_steps:
                return
        self._stalled = 0
        row, col, k = self._target
        self._failures[row, col, k] += 1.0
        self._failures_since_plan += 1
        if self._failures_since_plan >= self.planner.replan_after:
            self._stale = True

    def _visit(self, row: int, col: int) -> None:
        self.visited[row, col] = True
        b = self.planner.explore_block
        self.block_visited[row // b, col // b] = True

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
        rows, cols = np.nonzero(self.visited)
        self.block_visited[:] = False
        self.block_visited[rows // self.planner.explore_block, cols // self.planner.explore_block] = True
        self._stale = True


def _neighbour_index(a: tuple[int, int], b: tuple[int, int]) -> int | None:
    dr, dc = b[0] - a[0], b[1] - a[1]
    for k, (ndc, ndr) in enumerate(NEIGHBOURS):
        if ndr == dr and ndc == dc:
            return k
    return None
