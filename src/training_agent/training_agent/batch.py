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

import numba
import numpy as np

from piano_contract.typed_lists import typed_list

from .params import TrainingParams
from .planner import share_plan
from .registry import make_training_agent
from .td import _ANGLES, _STEPS, Grid, _best_neighbours, _td_update

STEP_ROWS = np.array([dr for dr, _ in _STEPS], dtype=np.int64)
STEP_COLS = np.array([dc for _, dc in _STEPS], dtype=np.int64)
ANGLES = np.array(_ANGLES)


@numba.njit(cache=True, nogil=True)
def indicate_copy(padded, v, dr, dc, origin_x, origin_y, cell_size, rows, cols, alpha, gamma, goal_reward,
                  blocked_penalty, blocked_target_update, blocked_target_reward, c, first, x, y, reached,
                  collided, final, learning, prev_x, prev_y, agent_learning, has_target, target, rng, best):
    """Copy c's paper agent on one observation (`first`: its episode's step 0): begin or TD update (as
    TDTrainingAgent.update with its target inside the grid), then, unless its episode ended, the best
    neighbours, the tie drawn from the copy's own generator as TDTrainingAgent.direction draws it
    (numba's Generator.integers is numpy's stream), and the target; returns the direction (NaN when it
    ended)."""
    if first:
        agent_learning[c] = learning
        has_target[c] = False
    elif agent_learning[c]:
        _td_update(v, origin_x, origin_y, cell_size, prev_x[c], prev_y[c], x, y, reached, collided, alpha,
                   gamma, goal_reward, blocked_penalty, blocked_target_update, blocked_target_reward,
                   has_target[c], target[c, 0], target[c, 1])
    prev_x[c], prev_y[c] = x, y
    if final:
        return math.nan
    row, col, count = _best_neighbours(padded, dr, dc, origin_x, origin_y, cell_size, rows, cols, x, y, best)
    if count == 0:
        return math.nan
    j = best[0] if count == 1 else best[rng.integers(0, count)]
    target[c, 0], target[c, 1] = row + STEP_ROWS[j], col + STEP_COLS[j]
    has_target[c] = True
    return ANGLES[j]


@numba.njit(cache=True, nogil=True)
def td_steps(padded, v, dr, dc, origin_x, origin_y, cell_size, rows, cols, alpha, gamma, goal_reward,
             blocked_penalty, blocked_target_update, blocked_target_reward, copies, step, x, y, reached,
             collided, final, learning, prev_x, prev_y, agent_learning, has_target, target, rngs, best,
             out):
    """TrainingBatch.step of the paper's agent for every copy, in copy order (indicate_copy): the
    directions into out (N,); rngs holds each copy's generator (a numba typed List)."""
    for n in range(copies.shape[0]):
        c = copies[n]
        out[n] = indicate_copy(padded, v, dr, dc, origin_x, origin_y, cell_size, rows, cols, alpha, gamma,
                               goal_reward, blocked_penalty, blocked_target_update, blocked_target_reward, c,
                               step[n] == 0, x[n], y[n], reached[n], collided[n], final[n], learning[n],
                               prev_x, prev_y, agent_learning, has_target, target, rngs[c], best)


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
        if mode == "planner" and copies > 1:
            share_plan(self.agents)  # the learning copies' plans are one (shortest's shared plan)
        self._goal_known = [False] * copies  # planner: replan once another copy found the goal
        self.prev_x = np.zeros(copies)
        self.prev_y = np.zeros(copies)
        first = self.agents[0]
        # The paper's agent steps every copy in one compiled loop (td_steps); its grid of one cell, whose
        # indication points outside the grid, takes the agents' own methods.
        self.compiled = mode == "paper" and grid.rows * grid.cols > 1
        if self.compiled:
            self._learning = np.zeros(copies, dtype=np.bool_)
            self._has_target = np.zeros(copies, dtype=np.bool_)
            self._target = np.zeros((copies, 2), dtype=np.int64)
            p = first.params
            self._kernel_args = (first._padded, first.v, first._dr, first._dc, *first._frame, p.alpha,  # noqa: SLF001
                                 p.gamma, p.goal_reward, p.blocked_penalty, p.blocked_target_update,
                                 p.blocked_target_reward)
            # each copy's own generator (the agents'), drawn from in the kernel
            self._rngs = typed_list(agent.rng for agent in self.agents)
            self._best = np.empty(8, dtype=np.int64)

    @property
    def agent(self):
        """The agent whose tables every copy shares (copy 0's)."""
        return self.agents[0]

    def step(self, copy, step, x, y, reached, collided, moved, final, learning) -> np.ndarray:
        """One observation of the copies in `copy` (arrays in its order) -> directions (N,), rad."""
        if self.compiled:
            return self._step_compiled(copy, step, x, y, reached, collided, final, learning)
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

    def _step_compiled(self, copy, step, x, y, reached, collided, final, learning) -> np.ndarray:
        out = np.empty(len(copy))
        b = np.bool_
        td_steps(*self._kernel_args, np.asarray(copy, dtype=np.int64), np.asarray(step, dtype=np.int64),
                 np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64),
                 np.asarray(reached, dtype=b), np.asarray(collided, dtype=b), np.asarray(final, dtype=b),
                 np.asarray(learning, dtype=b), self.prev_x, self.prev_y, self._learning, self._has_target,
                 self._target, self._rngs, self._best, out)
        first = np.asarray(step) == 0
        if first.any():  # an episode began: the agents' own flag follows the kernel's
            for c in np.asarray(copy)[first].tolist():
                self.agents[c].learning = bool(self._learning[c])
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


def warm_up(mode: str, params: TrainingParams = TrainingParams(), copies: int = 1) -> None:
    """Compile (or load from numba's cache) the agent's kernels now: a node's first direction must not
    wait for them (the planner's take about a minute of CPU with a cold cache; in a composed graph one
    callback that long holds every node, the simulator's start service too). A throwaway batch on a
    6 x 6 grid, with its own generators, makes the calls a node makes over a short episode (moves, a
    blocked step, the goal, its end); two copies when the node has several (their shared plan)."""
    n = 1 if copies == 1 else 2
    batch = TrainingBatch(mode, Grid(0.0, 0.0, 60.0, 60.0, 10.0), params, 0, n)
    copy, no, yes = np.arange(n), np.zeros(n, dtype=np.bool_), np.ones(n, dtype=np.bool_)
    path = [(5.0, no, yes, no), (15.0, no, yes, no), (15.0, yes, no, no), (25.0, no, yes, no),
            (35.0, no, yes, yes)]
    for step, (x, collided, moved, end) in enumerate(path):
        batch.step(copy, np.full(n, step), np.full(n, x), np.full(n, 5.0), end, collided, moved, end, yes)
