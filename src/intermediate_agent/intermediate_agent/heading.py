"""Mode `heading`: the tabu agent, plus what its own moves taught it about turning, for short frozen
routes.

While learning it chooses as the paper's agent does (the largest summed Q in the sector), and it
learns, for every cell (heading_cell units a side) and each of the 8 moves to a neighbour cell:
  - the headings with which the object crossed from the cell into that neighbour: their count and
    the sums of cos 2h and sin 2h (headings modulo pi, the rectangle is symmetric), that is their
    circular mean and how concentrated they are (the mean resultant length R, 1 = all alike);
  - how many steps indicated toward that neighbour from the cell did not move the object (a hard
    move: in front of a door, along a wall).
The move is read off the indicated direction (the nearest of the 8 cell-to-cell directions). Only
the object's own pose and the outcome of its moves are used: no map, no shape.

With learning off (frozen evaluation) it keeps the tabu agent's candidates (the sector, the deadlock
rule, the episode-local memory of what it did at each pose) and orders them:
  1. at a hard move whose crossings were concentrated (R >= min_concentration, from 2 crossings
     on): the heading after the step closest to their mean, in turn_bin bins, so the object turns
     the way it got through before, ahead of the door instead of in it. A door lets the object
     through at one heading only, so its crossings agree; in the open they do not, and the
     heading is left alone there (the last crossing's heading alone made the object turn for
     nothing in front of walls: `open` seed 4, 306-377 against 267-271);
  2. the translation best aligned with the indicated direction (the paper's summed Q prefers the
     least-used action, which zig-zags across the whole sector);
  3. the largest summed Q; remaining ties by the seeded generator.
Measured (docs/RESULTS.md "Short routes"): on `room`, frozen evaluations after 100 episodes went
from 438-8,525 (tabu) to 384-409 (OMPL 358), most of the difference in front of the door.

Speed: the rules run as compiled kernels on arrays (intermediate_agent.heading_kernels), the same a
compiled step loop runs (piano_training.fused_planner): what it learns is dense, per cell of an extent
that grows to take every cell it is shown (HeadingTables; a loop over a known world covers the world's
cells at once), the tabu memory a hash table; the seeded tie-break is drawn in the kernels from the
agent's own generator. Same results as the dictionaries and numpy rules they replace.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping

import numpy as np

from . import heading_kernels as hk
from .params import IntermediateParams
from .tabu import TabuIntermediateAgent, pose_bin_of

# The 8 cell-to-cell moves (d col, d row), counter-clockwise from east: move k points at k * 45 degrees.
MOVES = ((1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))
GROW = 8  # cells added on every side when a pose falls outside the learned extent


def heading_offset(a: np.ndarray | float, b: float) -> np.ndarray | float:
    """|a - b| modulo pi, in [0, pi/2]: how far heading a is from b for a centrally symmetric body."""
    return np.abs((np.asarray(a) - b + math.pi / 2) % math.pi - math.pi / 2)


def move_of(direction: float) -> int:
    """The cell-to-cell move nearest to a direction (rad, world frame)."""
    return int(round(direction / (math.pi / 4))) % 8


class HeadingTables:
    """What the heading agent learns, dense over the cells (col, row) from `origin` on, for each move k:
    the crossings (count, sum of cos 2h, sum of sin 2h) and the hard steps, with which entries exist
    (the saved tables list those). Shared by every copy of the world (IntermediateBatch)."""

    def __init__(self):
        self._allocate(np.zeros(2, dtype=np.int64), 0, 0)

    def _allocate(self, origin: np.ndarray, cols: int, rows: int) -> None:
        self.origin = origin
        self.stats = np.zeros((cols, rows, 8, 3))
        self.crossed = np.zeros((cols, rows, 8), dtype=bool)
        self.hard = np.zeros((cols, rows, 8), dtype=np.int64)
        self.tried_hard = np.zeros((cols, rows, 8), dtype=bool)
        self.targets = np.full((cols, rows, 8), math.nan)  # crossing headings, for frozen compiled loops

    def cover(self, col0: int, row0: int, col1: int, row1: int) -> None:
        """Make room for the cells col0..col1 x row0..row1 (inclusive), keeping what was learned."""
        cols, rows = self.stats.shape[:2]
        if cols:
            o = self.origin.tolist()
            col0, row0 = min(col0, o[0]), min(row0, o[1])
            col1, row1 = max(col1, o[0] + cols - 1), max(row1, o[1] + rows - 1)
            if (col0, row0, col1 - col0 + 1, row1 - row0 + 1) == (o[0], o[1], cols, rows):
                return
        old = (self.origin.tolist(), self.stats, self.crossed, self.hard, self.tried_hard, self.targets)
        self._allocate(np.array([col0, row0], dtype=np.int64), col1 - col0 + 1, row1 - row0 + 1)
        (c, r), *arrays = old
        i, j = c - col0, r - row0
        for new, array in zip((self.stats, self.crossed, self.hard, self.tried_hard, self.targets), arrays,
                              strict=True):
            new[i:i + array.shape[0], j:j + array.shape[1]] = array

    def index(self, col: int, row: int) -> tuple[int, int] | None:
        i, j = col - int(self.origin[0]), row - int(self.origin[1])
        return (i, j) if 0 <= i < self.stats.shape[0] and 0 <= j < self.stats.shape[1] else None

    def crossing_heading(self, col: int, row: int, k: int, min_concentration: float) -> float | None:
        """The mean heading of the crossings of move k from the cell, if the move was hard and its
        crossings concentrated; else None."""
        at = self.index(col, row)
        if at is None:
            return None
        count, cos2, sin2 = (float(v) for v in self.stats[at][k])
        if self.hard[at][k] == 0 or count < 2:  # (an entry never crossed counts 0)
            return None
        if math.hypot(cos2, sin2) / count < min_concentration:
            return None
        return 0.5 * math.atan2(sin2, cos2)

    def refresh_targets(self, min_concentration: float) -> None:
        """targets: crossing_heading of every cell and move, NaN for None (the crossings do not change
        while frozen, so a frozen episode reads them from here)."""
        self.targets[...] = math.nan
        for i, j, k in np.argwhere((self.hard != 0) & (self.stats[..., 0] >= 2)).tolist():
            heading = self.crossing_heading(i + int(self.origin[0]), j + int(self.origin[1]), k,
                                            min_concentration)
            if heading is not None:
                self.targets[i, j, k] = heading

    def keys(self, present: np.ndarray) -> np.ndarray:
        """(col, row, k) of the entries, sorted."""
        return (np.argwhere(present) + np.array([*self.origin.tolist(), 0])).astype(np.int64).reshape(-1, 3)

    def load(self, crossing_keys: np.ndarray, crossing_stats: np.ndarray, hard_keys: np.ndarray,
             hard_count: np.ndarray) -> None:
        self._allocate(np.zeros(2, dtype=np.int64), 0, 0)
        both = np.concatenate([crossing_keys, hard_keys]).reshape(-1, 3)
        if len(both):
            self.cover(int(both[:, 0].min()), int(both[:, 1].min()), int(both[:, 0].max()),
                       int(both[:, 1].max()))
        for (col, row, k), values in zip(crossing_keys.tolist(), crossing_stats.tolist(), strict=True):
            at = (*self.index(col, row), k)
            self.stats[at], self.crossed[at] = values, True
        for (col, row, k), count in zip(hard_keys.tolist(), hard_count.tolist(), strict=True):
            at = (*self.index(col, row), k)
            self.hard[at], self.tried_hard[at] = count, True


class _TableView(Mapping):
    """The learned entries as the dictionary they used to be, (col, row, k) -> value."""

    def __init__(self, store: HeadingTables):
        self.store = store

    def _present(self) -> np.ndarray:
        raise NotImplementedError

    def _value(self, at: tuple[int, int, int]):
        raise NotImplementedError

    def __getitem__(self, key: tuple[int, int, int]):
        col, row, k = key
        at = self.store.index(col, row)
        if at is None or not 0 <= k < 8 or not self._present()[(*at, k)]:
            raise KeyError(key)
        return self._value((*at, k))

    def __iter__(self) -> Iterator[tuple[int, int, int]]:
        return iter(tuple(key) for key in self.store.keys(self._present()).tolist())

    def __len__(self) -> int:
        return int(self._present().sum())


class CrossingsView(_TableView):
    def _present(self) -> np.ndarray:
        return self.store.crossed

    def _value(self, at: tuple[int, int, int]) -> list[float]:
        return [float(v) for v in self.store.stats[at]]


class HardView(_TableView):
    def _present(self) -> np.ndarray:
        return self.store.tried_hard

    def _value(self, at: tuple[int, int, int]) -> int:
        return int(self.store.hard[at])


class HeadingIntermediateAgent(TabuIntermediateAgent):
    name = "heading"

    def __init__(self, corner_actions: np.ndarray, translation_angle: np.ndarray, moves: np.ndarray,
                 params: IntermediateParams = IntermediateParams(), seed: int = 0, *,
                 rotation: np.ndarray | None = None, pose_bin: float = 1.0):
        self._hs = np.zeros(hk.HS_SIZE, dtype=np.int64)  # the kernels' per-episode state (heading_kernels)
        self._hf = np.zeros(1)
        super().__init__(corner_actions, translation_angle, moves, params, seed, pose_bin=pose_bin)
        if rotation is None:
            raise ValueError("the heading intermediate agent needs the joint actions' rotations")
        self.rotation = np.ascontiguousarray(rotation, dtype=np.float64)
        store = HeadingTables()
        # (col, row, move) -> [crossings, sum of cos 2h, sum of sin 2h] of their headings h; and the steps
        # that did not move. Views of one HeadingTables: IntermediateBatch shares them between copies.
        self.crossings, self.hard = CrossingsView(store), HardView(store)
        n = len(self.moves)
        self._scratch, self._mask = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        self._sort_keys = np.zeros((n, 3))
        self._reserve(64)
        self._geometry = (self._actions, self._ux, self._uy, self.translates, self.moves, self.rotation)
        p = self.params
        self._rule = (math.cos(p.sector) - 1e-9, math.cos(p.wide_sector) - 1e-9, int(p.widen_after),
                      int(p.any_after), bool(p.deadlock_rule), float(p.turn_bin))

    @classmethod
    def for_table(cls, table, params: IntermediateParams = IntermediateParams(), seed: int = 0):
        return cls(table.corner_actions, table.translation_angle, table.moves, params, seed,
                   rotation=table.rotation, pose_bin=pose_bin_of(table))

    @property
    def store(self) -> HeadingTables:
        return self.crossings.store

    # -- the per-episode scalars, in the kernels' int vector ---------------------------------
    @property
    def still_steps(self) -> int:
        return int(self._hs[hk.STILL])

    @still_steps.setter
    def still_steps(self, value: int) -> None:
        self._hs[hk.STILL] = value

    @property
    def last_level(self) -> int:
        return int(self._hs[hk.LEVEL])

    @last_level.setter
    def last_level(self, value: int) -> None:
        self._hs[hk.LEVEL] = value

    @property
    def _cell(self) -> tuple[int, int] | None:
        """(col, row) of the last pose's cell."""
        hs = self._hs
        return (int(hs[hk.COL]), int(hs[hk.ROW])) if hs[hk.HAS_CELL] else None

    @_cell.setter
    def _cell(self, cell: tuple[int, int] | None) -> None:
        self._hs[hk.HAS_CELL] = cell is not None
        if cell is not None:
            self._hs[[hk.COL, hk.ROW]] = cell
            self.store.cover(cell[0], cell[1], cell[0], cell[1])

    def _reserve(self, capacity: int) -> None:
        """Room for `capacity` binned poses in the tabu memory (what it holds is kept)."""
        count = int(self._hs[hk.DONE])
        keys, masks = np.zeros((capacity, 3), dtype=np.int64), np.zeros((capacity, -(-len(self.moves) // 64)),
                                                                         dtype=np.uint64)
        if count:
            keys[:count], masks[:count] = self._keys[:count], self._masks[:count]
        self._keys, self._masks = keys, masks
        self._slots = np.zeros(1 << (2 * capacity - 1).bit_length(), dtype=np.int64)
        hk.rehash(keys, self._slots, count)

    # -- the rules -----------------------------------------------------------------------------
    def begin_episode(self) -> None:
        self._hs[[hk.STILL, hk.HAS_KEY, hk.DONE, hk.HAS_CELL]] = 0
        self.tried[:] = False
        self._slots[:] = 0

    def set_pose(self, x: float, y: float, theta: float) -> None:
        store = self.store
        while hk.set_pose(x, y, theta, bool(self.learning), self._hs, self._hf, self.pose_bin,
                          self.heading_bin, self.params.heading_cell, store.origin, store.stats,
                          store.crossed) == hk.OUTSIDE:
            size = self.params.heading_cell
            col, row = math.floor(x / size), math.floor(y / size)
            store.cover(col - GROW, row - GROW, col + GROW, row + GROW)

    def observe(self, joint: int, moved: bool) -> None:
        store = self.store
        while hk.observe(int(joint), bool(moved), bool(self.learning), bool(self.while_learning),
                         self._rule[4], self._hs, self.tried, store.origin, store.hard, store.tried_hard,
                         self._keys, self._masks, self._slots) == hk.FULL:
            self._reserve(2 * len(self._keys))

    def choose_from_tables(self, tables, rows, direction: float, theta: float) -> int:
        target = math.nan
        if not self.learning and self._hs[hk.HAS_CELL]:
            heading = self.crossing_heading(direction)
            target = math.nan if heading is None else heading
        return int(hk.choose(tables, rows, float(direction), float(theta), target, bool(self.learning),
                             bool(self.while_learning), self._hs, self.tried, self._scratch, self._mask,
                             self._keys, self._masks, self._slots, self._geometry, self._rule, self._best,
                             self._sort_keys, self.rng))

    def crossing_heading(self, direction: float) -> float | None:
        """The heading to turn to here: the mean heading of the crossings toward the indicated move,
        if that move was hard while learning and its crossings were concentrated; else None."""
        col, row = self._cell
        return self.store.crossing_heading(col, row, move_of(direction), self.params.min_concentration)

    # -- tables (saved with the run's, `intermediate_*` in tables.npz) --------------------------
    def tables(self) -> dict[str, np.ndarray]:
        store = self.store
        crossing_keys, hard_keys = store.keys(store.crossed), store.keys(store.tried_hard)
        at_c, at_h = np.nonzero(store.crossed), np.nonzero(store.tried_hard)
        return {"crossing_keys": crossing_keys, "crossing_stats": store.stats[at_c].reshape(-1, 3).copy(),
                "hard_keys": hard_keys, "hard_count": store.hard[at_h].astype(np.int64)}

    def load_tables(self, tables: dict[str, np.ndarray]) -> None:
        expected = {"crossing_keys": 2, "crossing_stats": 2, "hard_keys": 2, "hard_count": 1}
        for name, ndim in expected.items():
            array = tables.get(name)
            if array is None or array.ndim != ndim or (ndim == 2 and array.shape[1] != 3):
                got = None if array is None else array.shape
                raise ValueError(f"heading intermediate agent: table {name!r} of shape {got}, expected "
                                 f"{'(n, 3)' if ndim == 2 else '(n,)'}")
        for keys_name, values_name in (("crossing_keys", "crossing_stats"), ("hard_keys", "hard_count")):
            if len(tables[keys_name]) != len(tables[values_name]):
                raise ValueError(f"heading intermediate agent: {len(tables[keys_name])} {keys_name} but "
                                 f"{len(tables[values_name])} {values_name}")
        self.store.load(np.asarray(tables["crossing_keys"], dtype=np.int64),
                        np.asarray(tables["crossing_stats"], dtype=np.float64),
                        np.asarray(tables["hard_keys"], dtype=np.int64),
                        np.asarray(tables["hard_count"], dtype=np.int64))
