"""An adaptive intermediate agent (the paper's future work): the paper's rule plus a short-term
memory of what it already did where, within an episode.

The physics is deterministic, so a greedy policy that returns to a pose it has been at repeats
what it did there, and can cycle for ever (for example turning back and forth in front of a
door, with frozen tables in evaluation). This agent remembers, for the current episode only,
which joint actions it has taken at each pose (binned to pose_bin units and heading_bin
radians; built from a joint-action table, pose_bin is its shortest translation, one corner's push,
step_length / 4: the memory follows the step and with it the object, piano_sim.lengths) and does not
take them again there while an untried candidate remains (the same escalation as the paper's
deadlock rule). Nothing is learned across episodes: the memory is working memory, cleared by
begin_episode. By default the memory is used only in episodes without learning (frozen
evaluation): while learning, the corners' Q-values and the training
agent's model change after every failure and break cycles themselves, and measured on `mouse`
the memory then hindered training (0 of 60 episodes reached the goal with it, 26 without).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from .params import IntermediateParams
from .selector import IntermediateAgent


class TabuIntermediateAgent(IntermediateAgent):
    name = "tabu"

    def __init__(self, corner_actions: np.ndarray, translation_angle: np.ndarray, moves: np.ndarray,
                 params: IntermediateParams = IntermediateParams(), seed: int = 0, *,
                 pose_bin: float = 1.0, heading_bin: float = 0.02, while_learning: bool = False):
        super().__init__(corner_actions, translation_angle, moves, params, seed)
        self.while_learning = while_learning
        self.pose_bin = pose_bin
        self.heading_bin = heading_bin
        self._done: dict[tuple[int, int, int], np.ndarray] = {}
        self._key: tuple[int, int, int] | None = None

    @classmethod
    def for_table(cls, table, params: IntermediateParams = IntermediateParams(), seed: int = 0):
        return cls(table.corner_actions, table.translation_angle, table.moves, params, seed,
                   pose_bin=pose_bin_of(table))

    def begin_episode(self) -> None:
        super().begin_episode()
        self._done.clear()
        self._key = None

    def set_pose(self, x: float, y: float, theta: float) -> None:
        self._key = (int(x // self.pose_bin), int(y // self.pose_bin), int(theta // self.heading_bin))

    def choose_from_tables(self, tables, rows, direction: float, theta: float) -> int:
        if self.learning and not self.while_learning:
            return super().choose_from_tables(tables, rows, direction, theta)
        with self.taken_here_counts_as_tried():
            return super().choose_from_tables(tables, rows, direction, theta)

    @contextmanager
    def taken_here_counts_as_tried(self) -> Iterator[None]:
        """Inside: the joint actions already taken at this pose count as tried, in a copy of the
        tried mask (the choice reads it, and may clear it when nothing untried is left)."""
        done_here = self._done.get(self._key) if self._key is not None else None
        if done_here is None or not self.params.deadlock_rule:
            yield
            return
        tried = self.tried
        self.tried = tried | done_here
        try:
            yield
        finally:
            self.tried = tried

    def observe(self, joint: int, moved: bool) -> None:
        if self._key is not None and (self.while_learning or not self.learning):
            done = self._done.get(self._key)
            if done is None:
                done = self._done[self._key] = np.zeros(len(self.moves), dtype=bool)
            done[joint] = True
        super().observe(joint, moved)


def pose_bin_of(table) -> float:
    """The memory's pose bin for a joint-action table: its shortest translation, one corner's push
    (step_length / 4: 1 for the paper's step of 4); 1 for a table that does not say its step."""
    return float(getattr(table, "step_length", 4.0)) / 4.0
