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
"""

from __future__ import annotations

import math

import numpy as np

from .params import IntermediateParams
from .tabu import TabuIntermediateAgent

# The 8 cell-to-cell moves (d col, d row), counter-clockwise from east: move k points at k * 45 degrees.
MOVES = ((1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))
_MOVE_OF = {move: k for k, move in enumerate(MOVES)}


def heading_offset(a: np.ndarray | float, b: float) -> np.ndarray | float:
    """|a - b| modulo pi, in [0, pi/2]: how far heading a is from b for a centrally symmetric body."""
    return np.abs((np.asarray(a) - b + math.pi / 2) % math.pi - math.pi / 2)


def move_of(direction: float) -> int:
    """The cell-to-cell move nearest to a direction (rad, world frame)."""
    return int(round(direction / (math.pi / 4))) % 8


class HeadingIntermediateAgent(TabuIntermediateAgent):
    name = "heading"

    def __init__(self, corner_actions: np.ndarray, translation_angle: np.ndarray, moves: np.ndarray,
                 params: IntermediateParams = IntermediateParams(), seed: int = 0, *,
                 rotation: np.ndarray | None = None):
        super().__init__(corner_actions, translation_angle, moves, params, seed)
        if rotation is None:
            raise ValueError("the heading intermediate agent needs the joint actions' rotations")
        self.rotation = np.asarray(rotation, dtype=np.float64)
        # (col, row, move) -> [crossings, sum of cos 2h, sum of sin 2h] of their headings h
        self.crossings: dict[tuple[int, int, int], list[float]] = {}
        self.hard: dict[tuple[int, int, int], int] = {}  # (col, row, move) -> steps that did not move
        self._cell: tuple[int, int] | None = None
        self._theta = 0.0
        self._move = 0

    @classmethod
    def for_table(cls, table, params: IntermediateParams = IntermediateParams(), seed: int = 0):
        return cls(table.corner_actions, table.translation_angle, table.moves, params, seed,
                   rotation=table.rotation)

    def begin_episode(self) -> None:
        super().begin_episode()
        self._cell = None

    def set_pose(self, x: float, y: float, theta: float) -> None:
        super().set_pose(x, y, theta)
        size = self.params.heading_cell
        cell = (int(math.floor(x / size)), int(math.floor(y / size)))
        if self.learning and self._cell is not None and cell != self._cell:
            k = _MOVE_OF.get((cell[0] - self._cell[0], cell[1] - self._cell[1]))
            if k is not None:  # the heading it crossed with, doubled: h and h + pi are the same
                stats = self.crossings.setdefault((*self._cell, k), [0.0, 0.0, 0.0])
                stats[0] += 1.0
                stats[1] += math.cos(2.0 * self._theta)
                stats[2] += math.sin(2.0 * self._theta)
        self._cell, self._theta = cell, theta

    def observe(self, joint: int, moved: bool) -> None:
        if self.learning and not moved and self._cell is not None:
            key = (*self._cell, self._move)
            self.hard[key] = self.hard.get(key, 0) + 1
        super().observe(joint, moved)

    def choose_from_tables(self, tables, rows, direction: float, theta: float) -> int:
        self._move = move_of(direction)
        if self.learning:
            return super().choose_from_tables(tables, rows, direction, theta)
        with self.taken_here_counts_as_tried():
            mask, self.last_level = self.candidates(direction, theta)
        return self._best_of(np.flatnonzero(mask), tables, rows, direction, theta)

    def _best_of(self, candidates: np.ndarray, tables, rows, direction: float, theta: float) -> int:
        a = self.corner_actions[candidates]
        summed = (tables[0][rows[0], a[:, 0]] + tables[1][rows[1], a[:, 1]]
                  + tables[2][rows[2], a[:, 2]] + tables[3][rows[3], a[:, 3]])
        relative = direction - theta
        cos_offset = self._ux[candidates] * math.cos(relative) + self._uy[candidates] * math.sin(relative)
        aligned = np.where(self.translates[candidates], cos_offset, -1.0)
        keys = [summed, np.round(aligned, 9)]  # np.lexsort: the last key is the first criterion
        target = self.crossing_heading(direction) if self._cell is not None else None
        if target is not None:
            keys.append(-np.round(heading_offset(theta + self.rotation[candidates], target)
                                  / self.params.turn_bin))
        order = np.lexsort(keys)
        top = order[-1]
        ties = [j for j in order if all(key[j] == key[top] for key in keys)]
        pick = ties[0] if len(ties) == 1 else ties[int(self.rng.integers(len(ties)))]
        return int(candidates[pick])

    def crossing_heading(self, direction: float) -> float | None:
        """The heading to turn to here: the mean heading of the crossings toward the indicated move,
        if that move was hard while learning and its crossings were concentrated; else None."""
        key = (*self._cell, move_of(direction))
        stats = self.crossings.get(key)
        if self.hard.get(key, 0) == 0 or stats is None or stats[0] < 2:
            return None
        count, cos2, sin2 = stats
        if math.hypot(cos2, sin2) / count < self.params.min_concentration:
            return None
        return 0.5 * math.atan2(sin2, cos2)

    # -- tables (saved with the run's, `intermediate_*` in tables.npz) --------------------------
    def tables(self) -> dict[str, np.ndarray]:
        def keys(table: dict) -> np.ndarray:
            return np.array(sorted(table), dtype=np.int64).reshape(-1, 3)

        crossing_keys, hard_keys = keys(self.crossings), keys(self.hard)
        return {"crossing_keys": crossing_keys,
                "crossing_stats": np.array([self.crossings[tuple(k)] for k in crossing_keys.tolist()],
                                           dtype=np.float64).reshape(-1, 3),
                "hard_keys": hard_keys,
                "hard_count": np.array([self.hard[tuple(k)] for k in hard_keys.tolist()], dtype=np.int64)}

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
        self.crossings = {tuple(k): [float(x) for x in v] for k, v in zip(
            tables["crossing_keys"].tolist(), tables["crossing_stats"].tolist(), strict=True)}
        self.hard = {tuple(k): int(v) for k, v in zip(tables["hard_keys"].tolist(),
                                                      tables["hard_count"].tolist(), strict=True)}
