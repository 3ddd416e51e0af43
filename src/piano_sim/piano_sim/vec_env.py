"""N copies of the world stepped together, and the schedule of a run's episodes over them.

Every copy is a PianoEnv of the same scenario. A run trains `episodes` episodes on every copy, each
copy counting its own, then evaluates `eval_episodes` episodes on copy 0 alone (learning off). A
copy whose episode ended (terminated or truncated) is, at the next step, reset into its next
episode (its push of that step is ignored), or leaves the batch when it has none left; the last
observation of the run has `done`. The simulator node publishes these observations and the
in-process trainer reads them: both step the same code.
Episode e of copy c is reset with seed = seed + c * (episodes + eval_episodes) + e, distinct per copy
and, for copy 0, the seed of a run with one copy (the reset itself is deterministic).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .env import PianoEnv
from .params import SimParams
from .world import Scenario


@dataclass
class Batch:
    """The observation of the copies in the batch (arrays in the order of `copy`)."""

    copy: np.ndarray  # (N,) int64
    episode: np.ndarray
    step: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    collided: np.ndarray  # (N,) bool
    moved: np.ndarray
    reached: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    learning: np.ndarray
    path_length: np.ndarray
    collisions: np.ndarray
    ranges: np.ndarray  # (N, 4, 5) float32
    done: bool

    @property
    def final(self) -> np.ndarray:
        return self.terminated | self.truncated

    def __len__(self) -> int:
        return len(self.copy)


class VecPianoEnv:
    """The copies and the run's schedule. `start()` gives observation 0, `step(joints)` the next."""

    def __init__(self, scenario: Scenario, params: SimParams, copies: int, episodes: int, eval_episodes: int,
                 seed: int = 0):
        if copies < 1:
            raise ValueError(f"copies must be at least 1, got {copies}")
        if episodes < 0 or eval_episodes < 0 or episodes + eval_episodes < 1:
            raise ValueError("the run needs at least one episode")
        self.envs = [PianoEnv(scenario, params) for _ in range(copies)]
        self.copies, self.episodes, self.eval_episodes, self.seed = copies, episodes, eval_episodes, seed
        self.episode = np.full(copies, -1, dtype=np.int64)  # each copy's current episode
        self.active: list[int] = []
        self.evaluating = False
        self._last: Batch | None = None

    @property
    def table(self):
        return self.envs[0].table

    def episode_seed(self, copy: int, episode: int) -> int:
        return self.seed + copy * (self.episodes + self.eval_episodes) + episode

    def learning(self, copy: int) -> bool:
        return self.episode[copy] < self.episodes

    def start(self) -> Batch:
        if self.episodes > 0:
            self.active = list(range(self.copies))
        else:
            self.active, self.evaluating = [0], True
        return self._observe({c: (self._reset(c), None) for c in self.active})

    def step(self, joints) -> Batch:
        """joints: one joint action per copy of the last observation (ignored for final copies)."""
        last = self._last
        if last is None or last.done:
            raise RuntimeError("step() before start() or after the run's last observation")
        if len(joints) != len(last):
            raise ValueError(f"{len(joints)} joint actions for a batch of {len(last)} copies")
        outcome: dict[int, tuple] = {}
        for n, c in enumerate(last.copy.tolist()):
            if last.final[n]:
                if self._more(c):
                    outcome[c] = (self._reset(c), None)
            else:
                obs, _, terminated, truncated, info = self.envs[c].step(int(joints[n]))
                outcome[c] = (obs, (info.collided, info.moved, info.reached, terminated, truncated))
        if not outcome and not self.evaluating and self.eval_episodes > 0:
            self.evaluating = True  # every copy has trained: evaluate on copy 0
            outcome[0] = (self._reset(0), None)
        self.active = sorted(outcome)
        return self._observe(outcome)

    def _more(self, c: int) -> bool:
        if self.evaluating:
            return self.episode[c] + 1 < self.episodes + self.eval_episodes
        return self.episode[c] + 1 < self.episodes

    def _reset(self, c: int):
        self.episode[c] += 1
        return self.envs[c].reset(seed=self.episode_seed(c, int(self.episode[c])))[0]

    def _observe(self, outcome: dict[int, tuple]) -> Batch:
        """outcome: copy -> (its observation, (collided, moved, reached, terminated, truncated) or None)."""
        copies = np.array(self.active, dtype=np.int64)
        n = len(copies)
        flags = np.zeros((5, n), dtype=bool)
        x, y, theta, path, collisions = (np.empty(n) for _ in range(5))
        steps = np.empty(n, dtype=np.int64)
        ranges = np.empty((n, 4, 5), dtype=np.float32)
        for k, c in enumerate(copies.tolist()):
            env = self.envs[c]
            obs, result = outcome[c]
            if result is not None:
                flags[:, k] = result
            x[k], y[k], theta[k] = obs.x, obs.y, obs.theta
            ranges[k] = obs.ranges
            steps[k], path[k], collisions[k] = env.stats.steps, env.stats.path_length, env.stats.collisions
        learning = self.episode[copies] < self.episodes
        final = flags[3] | flags[4]
        done = bool(final.all()) and not any(self._more(c) for c in copies.tolist()) and \
            (self.evaluating or self.eval_episodes == 0)
        self._last = Batch(copies, self.episode[copies].copy(), steps, x, y, theta, *flags, learning, path,
                           collisions.astype(np.int64), ranges, done)
        return self._last
