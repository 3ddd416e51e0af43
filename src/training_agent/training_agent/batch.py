"""The training agent over a batch of N copies of the world: N pianos teaching one agent.

Each copy has its own episode (its position, its last indication, its tie-breaking generator), and all
copies learn into the same tables: the paper agent's V, or the planner's model of its moves. Copy 0
is exactly the single agent of a run with one copy (same generator seed), so N = 1 is that run.
`TrainingBatch.step` is what the training node does with each observation and what the in-process
trainer does each step, in the same order: copy by copy, start or learn from the step that led here,
then indicate a direction (NaN where the episode has just ended).
"""

from __future__ import annotations

import math

import numpy as np

from .params import TrainingParams
from .registry import make_training_agent
from .td import Grid


def share_tables(agents: list) -> None:
    """Make agents[1:] learn into agents[0]'s tables (the same arrays, not copies)."""
    first = agents[0]
    for agent in agents[1:]:
        if first.name == "paper":
            agent._padded = first._padded  # noqa: SLF001 - the same V, border included
            agent.v = first.v
        elif first.name == "planner":
            for name in ("visited", "block_visited", "goal", "failures", "known"):
                setattr(agent, name, getattr(first, name))
            agent._failures = agent.failures  # noqa: SLF001
        else:
            raise ValueError(f"training agent {first.name!r} cannot be shared between copies")


class TrainingBatch:
    """The agents of copies 0..copies-1 (sharing tables) and each copy's last position."""

    def __init__(self, mode: str, grid: Grid, params: TrainingParams = TrainingParams(), seed: int = 0,
                 copies: int = 1):
        if copies < 1:
            raise ValueError(f"copies must be at least 1, got {copies}")
        self.agents = [make_training_agent(mode, grid, params, seed) for _ in range(copies)]
        for c, agent in enumerate(self.agents[1:], start=1):
            agent.rng = np.random.default_rng([seed, 1, c])  # copy 0 keeps the single agent's stream
        share_tables(self.agents)
        self._goal_known = [False] * copies  # planner: replan once another copy found the goal
        self.prev_x = np.zeros(copies)
        self.prev_y = np.zeros(copies)

    @property
    def agent(self):
        """The agent whose tables every copy shares (copy 0's)."""
        return self.agents[0]

    def step(self, copy, step, x, y, reached, collided, moved, final, learning) -> np.ndarray:
        """One observation of the copies in `copy` (arrays in its order) -> directions (N,), rad."""
        out = np.full(len(copy), math.nan)
        for n, c in enumerate(np.asarray(copy).tolist()):
            agent = self.agents[c]
            xc, yc = float(x[n]), float(y[n])
            if step[n] == 0:
                agent.learning = bool(learning[n])
                agent.begin_episode()
            else:
                agent.update(self.prev_x[c], self.prev_y[c], xc, yc, reached=bool(reached[n]),
                             collided=bool(collided[n]), moved=bool(moved[n]))
            if final[n]:
                agent.end_episode(bool(reached[n]))
            else:
                self._notice_goal(c, agent)
                out[n] = agent.direction(xc, yc)
            self.prev_x[c], self.prev_y[c] = xc, yc
        return out

    def _notice_goal(self, c: int, agent) -> None:
        """A planner copy replans when the shared model learned of a goal since its last indication
        (the copy that found it replans by itself)."""
        if agent.name != "planner" or self._goal_known[c]:
            return
        if agent.goal.any():
            self._goal_known[c] = True
            agent._stale = True  # noqa: SLF001 - the copy's own plan is of the exploration

    def tables(self) -> dict[str, np.ndarray]:
        return self.agent.tables()

    def load_tables(self, tables: dict[str, np.ndarray]) -> None:
        self.agent.load_tables(tables)
        for agent in self.agents[1:]:
            if agent.name == "planner":
                agent.block_visited[...] = self.agent.block_visited
                agent._stale = True  # noqa: SLF001
