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
to it. Paths are recomputed (Dijkstra) when a goal cell is found, after replan_after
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

Speed: the rules run as compiled kernels on plain arrays (training_agent.shortest: a binary-heap
Dijkstra on the cell grid, the indicated move with its seeded tie-break and angle, the update), with
exactly the results of the reference kept here (numpy edge costs, scipy's dijkstra:
`reference_distance`) and of the Python rules before them (the tie drawn from the same generator the
same way); a compiled step loop calls the same kernels (piano_training.fused_planner). A replan repairs
the last field where little changed, finding what changed from the cells the kernels logged as they
changed them (shortest's change log) rather than by comparing every cell with the plan. Copies learning
into the same tables (training_agent.batch) share one learning plan (share_plan): a replan brings it up to
date and copies its field, instead of each copy repairing its own from all the copies' changes.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from . import shortest as sp
from .params import TrainingParams
from .td import NEIGHBOURS, Grid

STEP_LENGTHS = np.hypot(NEIGHBOURS[:, 0], NEIGHBOURS[:, 1])
TABLES = ("visited", "block_visited", "goal", "failures", "known")

# Each agent's tables and their change log (shortest.change_log), by the id of the failures table while
# it lives: an agent given another agent's tables (training_agent.batch.share_tables) shares its log.
_LOGS: dict[int, tuple[tuple[weakref.ref, ...], np.ndarray]] = {}


def _register(tables: dict[str, np.ndarray], log: np.ndarray) -> None:
    key = id(tables["failures"])
    entry = None

    def drop(_ref, key=key) -> None:
        if _LOGS.get(key) is entry:
            del _LOGS[key]

    entry = (tuple(weakref.ref(tables[name], drop if name == "failures" else None) for name in TABLES), log)
    _LOGS[key] = entry


def _log_of(tables: dict[str, np.ndarray]) -> np.ndarray | None:
    """The change log of this set of tables, if an agent made them all together."""
    entry = _LOGS.get(id(tables["failures"]))
    if entry is None or any(ref() is not tables[name] for ref, name in zip(entry[0], TABLES, strict=True)):
        return None
    return entry[1]


# No shared plan (share_plan): the kernels' empty buffers.
_NO_SHARED_PLAN = (np.zeros(0), np.zeros(0, dtype=np.int64))


def _table(name: str) -> property:
    def get(self) -> np.ndarray:
        return self._tables[name]

    def put(self, value: np.ndarray) -> None:
        self._tables[name] = value
        self._tables_replaced()

    return property(get, put, doc=f"the {name} table (replacing it takes the new tables' change log)")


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
    """Mode `planner`: learned transition graph + shortest paths (see the module docstring).

    The tables (visited, block_visited, goal, failures, known) may be replaced by another agent's arrays
    (training_agent.batch shares them between copies of the world); the kernels read them at each call,
    and log the cells they change (shortest's change log, shared with the tables). Whoever writes the
    tables outside the kernels calls tables_changed (load_tables and replan do)."""

    visited, block_visited, goal, failures, known = (_table(name) for name in TABLES)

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
        n = grid.rows * grid.cols
        b = planner.explore_block
        self._block_of = (np.arange(grid.rows)[:, None] // b, np.arange(grid.cols)[None, :] // b)
        self._tables = {"visited": np.zeros(shape, dtype=bool),
                        "block_visited": np.zeros((-(-grid.rows // b), -(-grid.cols // b)), dtype=bool),
                        "goal": np.zeros(shape, dtype=bool),
                        "failures": np.zeros((*shape, 8), dtype=np.float64),
                        "known": np.zeros((*shape, 8), dtype=bool)}  # known: the move has worked
        self._log = sp.change_log(n)  # the cells whose inputs the kernels changed (shortest.py)
        _register(self._tables, self._log)
        self._failures = self.failures  # what the costs read: the table, or this episode's copy (eval)
        # The kernels' private state (shortest.py): views into one float buffer and one int buffer.
        self._work = np.zeros(sp.FLOAT_SLOTS * n)
        self._plan_failures = self._work[:8 * n].reshape(*shape, 8)  # failures the field was computed with
        self._unknown_factor = self._work[8 * n:16 * n].reshape(*shape, 8)  # > 1 for unknown moves in eval
        self._unknown_factor[...] = 1.0
        self._entry_penalty = self._work[16 * n:17 * n].reshape(shape)  # unvisited cells' failed entries
        self.distance = self._work[17 * n:18 * n].reshape(shape)  # to the targets (goal or unvisited cells)
        self._state = sp.int_buffer(n)
        self._state[[sp.STALE, sp.BLOCK, sp.STALL_STEPS, sp.REPLAN_AFTER, sp.TRACKED]] = (
            1, b, planner.stall_steps, planner.replan_after, 1)
        self._params = np.zeros(sp.LENGTHS + 8)
        self._params[[sp.ORIGIN_X, sp.ORIGIN_Y, sp.CELL, sp.SCALE, sp.REFUSE_LIMIT]] = (
            grid.origin_x, grid.origin_y, grid.cell_size, planner.failure_scale, planner.refuse_limit)
        self._params[sp.LENGTHS:] = STEP_LENGTHS * self.grid.cell_size
        self._shared = _NO_SHARED_PLAN  # (work, state) of the plan shared with other copies (share_plan)

    # -- the tables' change log -----------------------------------------------------------------
    def _tables_replaced(self) -> None:
        """A table was replaced: plan from scratch, and share the change log of the new tables when an
        agent made them together (else no log has every change: every repair compares every cell)."""
        log = _log_of(self._tables)
        self._shared = _NO_SHARED_PLAN  # (a plan of the old tables)
        self._state[sp.FULL] = 1
        self._state[sp.TRACKED] = log is not None
        if log is None:
            log = sp.change_log(self.grid.rows * self.grid.cols)
        self._log = log

    def tables_changed(self) -> None:
        """The tables were written outside the kernels: the next repair of every agent sharing them
        compares every cell with its plan."""
        sp.log_change(self._log, sp.EVERYTHING)

    # -- the rules' scalars, kept in the kernels' int buffer ------------------------------------
    @property
    def _stale(self) -> bool:
        return bool(self._state[sp.STALE])

    @_stale.setter
    def _stale(self, value: bool) -> None:
        self._state[sp.STALE] = int(value)

    @property
    def _target(self) -> tuple[int, int, int] | None:
        """(row, col, k) of the last indication."""
        s = self._state
        if not s[sp.HAS_TARGET]:
            return None
        return int(s[sp.TARGET_ROW]), int(s[sp.TARGET_COL]), int(s[sp.TARGET_K])

    @property
    def replans(self) -> tuple[int, int]:
        """Distance fields computed so far, and how many of them were repairs of the last one."""
        return int(self._state[sp.REPLANS]), int(self._state[sp.REPAIRS])

    # -- the reference (numpy and scipy), for tests and comparisons --------------------------------
    def _edge_index(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(source cell, flat index of the move = source * 8 + k, target cell, length) of every
        in-grid move, sorted by target, then source (the reversed graph's CSR order)."""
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

    def refused(self) -> np.ndarray:
        """Failed entries into each cell, summed over the moves into it (flat)."""
        _, move, t, _ = self._edge_index()
        return np.bincount(t, weights=self._failures.ravel()[move], minlength=self.grid.rows * self.grid.cols)

    def edge_costs(self, entry_penalty: np.ndarray | None = None) -> np.ndarray:
        """Length x (1 + (failures of the move + failed entries into an unvisited target) / failure_scale),
        in _edge_index's order: a cell never entered that refuses from every side (a wall) gets dear from
        every side too, instead of staying a free way through for the moves that have not tried it yet.
        entry_penalty (flat): the failed entries counted per cell (default: those of the last plan)."""
        _, move, t, length = self._edge_index()
        entry = self._entry_penalty.ravel() if entry_penalty is None else entry_penalty
        failures = self._failures.ravel()[move] + entry[t]
        costs = length * (1.0 + failures / self.planner.failure_scale)
        if not self.learning:
            costs *= self._unknown_factor.ravel()[move]
        return costs

    def exploration_targets(self, refused: np.ndarray) -> np.ndarray:
        """Cells of unvisited blocks that have not refused refuse_limit entries (flat indices)."""
        unvisited = ~self.block_visited[self._block_of].ravel()
        return np.flatnonzero(unvisited & (refused < self.planner.refuse_limit))

    def reference_distance(self) -> np.ndarray:
        """The distance field replan computes, as it was computed before the kernels: numpy edge costs
        and scipy's dijkstra of the reversed move graph (changes nothing)."""
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import dijkstra

        refused = self.refused()
        targets = np.flatnonzero(self.goal.ravel()) if self.goal.any() else self.exploration_targets(refused)
        if len(targets) == 0:
            return np.zeros((self.grid.rows, self.grid.cols))
        entry = np.where(self.visited.ravel(), 0.0, refused)
        s, _, t, _ = self._edge_index()
        n = self.grid.rows * self.grid.cols
        indptr = np.concatenate([[0], np.cumsum(np.bincount(t, minlength=n))])
        graph = csr_matrix((self.edge_costs(entry), s, indptr), shape=(n, n))  # reversed: target -> source
        distance = dijkstra(graph, directed=True, indices=targets, min_only=True)
        return distance.reshape(self.grid.rows, self.grid.cols)

    # -- the training agent's interface --------------------------------------------------
    def replan(self) -> None:
        """Distance of every cell to the targets: goal cells once known, else exploration targets (from
        the tables as they are: they may have been written since the last plan)."""
        self.tables_changed()
        sp.replan(self.learning, self.visited, self.block_visited, self.goal, self._failures, self._work,
                  self._state, self._params, bool(self.goal.any()), self._log, *self._shared)

    def begin_episode(self) -> None:
        self._state[[sp.HAS_TARGET, sp.STALLED]] = 0
        working = not self.learning and self.planner.eval_memory
        self._failures = self.failures.copy() if working else self.failures
        # Exploration is optimistic, evaluation is not: a frozen policy keeps to moves that have worked.
        if self.learning:
            self._unknown_factor[...] = 1.0
        else:
            self._unknown_factor[...] = np.where(self.known, 1.0, self.planner.eval_unknown_cost)
            self._state[sp.FULL] = 1  # every move's cost may have changed
        self._state[sp.STALE] = 1

    def direction(self, x: float, y: float) -> float:
        return sp.indicate(x, y, self.learning, self.visited, self.block_visited, self.goal, self._failures,
                           self._work, self._state, self._params, self.rng, self._log, *self._shared)

    def update(self, x: float, y: float, next_x: float, next_y: float, *,
               reached: bool, collided: bool, moved: bool) -> None:
        if not self.learning and self._failures is self.failures:
            return  # frozen, and no working memory
        sp.update(x, y, next_x, next_y, reached, collided, moved, self.learning, self.visited,
                  self.block_visited, self.goal, self.failures, self._failures, self.known, self._state,
                  self._params, self._log)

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
        self.tables_changed()
        self._stale = True


def share_plan(agents: list[PlannerTrainingAgent]) -> None:
    """One plan for the copies learning into agents[0]'s tables (batch.share_tables): a learning copy's
    replan takes its field from it instead of repairing its own from every copy's changes (shortest's
    shared plan)."""
    first = agents[0]
    if any(agent._log is not first._log or not agent._state[sp.TRACKED]
           or any(agent._tables[name] is not first._tables[name] for name in TABLES) for agent in agents):
        raise ValueError("share_plan: the agents must share their tables and their change log")
    n = first.grid.rows * first.grid.cols
    state = sp.shared_int_buffer(n)
    state[[sp.BLOCK, sp.TRACKED]] = first._state[sp.BLOCK], 1
    shared = (np.zeros(sp.FLOAT_SLOTS * n), state)
    for agent in agents:
        agent._shared = shared
        agent._state[[sp.FAILURES_READ, sp.TAKEN]] = -1  # (its plan may be one of its own)
