"""The planner's change log (training_agent.shortest): the kernels list every cell whose inputs they change,
and a repair that reads its changes off the log gives what the full comparison of every cell gives (the
same field, the same buffers) and what a full plan gives (the kernels' check mode), through random walks
of learning and frozen episodes, on one agent and on copies sharing their tables."""

from __future__ import annotations

import numpy as np
import pytest

from training_agent import shortest as sp
from training_agent.batch import share_tables
from training_agent.planner import PlannerParams, PlannerTrainingAgent
from training_agent.td import NEIGHBOURS, Grid

SCALARS = [i for i in range(sp.HEAP) if i not in (sp.TRACKED, sp.LOG_READ, sp.LOGGED_REPAIRS)]


def make_agent(seed: int, size: int | None = None) -> PlannerTrainingAgent:
    rng = np.random.default_rng(seed)
    width, height = (size, size) if size else rng.integers(30, 260, size=2)
    params = PlannerParams(explore_block=int(rng.integers(1, 4)), replan_after=int(rng.integers(1, 4)),
                           stall_steps=int(rng.integers(1, 5)))
    agent = PlannerTrainingAgent(Grid(-5.0, 3.0, float(width), float(height), 10.0), seed=seed,
                                 planner=params)
    agent._state[sp.CHECK] = 1
    return agent


class Walk:
    """A random walk of an agent through the kernels (direction, update) as a run drives them: mostly the
    indicated move, sometimes a collision, a stall, a move elsewhere; the goal reached on its cells."""

    def __init__(self, agent: PlannerTrainingAgent, seed: int):
        self.agent, self.rng = agent, np.random.default_rng(seed)
        rows, cols = agent.visited.shape
        r, c, h, w = (int(self.rng.integers(rows)), int(self.rng.integers(cols)), *self.rng.integers(2, 5, 2))
        self.goal = {(i, j) for i in range(r, min(rows, r + h)) for j in range(c, min(cols, c + w))}
        self.cell = (int(self.rng.integers(rows)), int(self.rng.integers(cols)))

    def position(self, cell) -> tuple[float, float]:
        x, y = self.agent.grid.centre(*cell)
        return x + self.rng.uniform(-3, 3), y + self.rng.uniform(-3, 3)

    def start(self, learning: bool) -> None:
        """An episode from where the last one ended, or from another cell (its first direction: first)."""
        self.agent.learning = learning
        self.agent.begin_episode()
        if self.rng.random() < 0.5:
            rows, cols = self.agent.visited.shape
            self.cell = (int(self.rng.integers(rows)), int(self.rng.integers(cols)))
        self.x, self.y = self.position(self.cell)

    def first(self) -> float:
        return self.agent.direction(self.x, self.y)

    def begin(self, learning: bool) -> float:
        self.start(learning)
        return self.first()

    def step(self) -> float:
        agent, rng = self.agent, self.rng
        rows, cols = agent.visited.shape
        u = rng.random()
        k = agent._target[2] if agent._target is not None and u < 0.7 else int(rng.integers(8))
        r, c = self.cell[0] + int(NEIGHBOURS[k][1]), self.cell[1] + int(NEIGHBOURS[k][0])
        collided = u > 0.85 or not (0 <= r < rows and 0 <= c < cols)
        stay = collided or rng.random() < 0.1
        cell = self.cell if stay else (r, c)
        nx, ny = self.position(cell)
        reached = cell in self.goal and not stay
        agent.update(self.x, self.y, nx, ny, reached=reached, collided=collided, moved=not collided)
        self.cell, self.x, self.y = cell, nx, ny
        return agent.direction(nx, ny)


def inputs(agent: PlannerTrainingAgent) -> tuple[np.ndarray, ...]:
    return (agent.visited.copy(), agent.goal.copy(), agent.block_visited.copy(), agent._failures.copy())


def changed_cells(agent: PlannerTrainingAgent, before: tuple[np.ndarray, ...]) -> set[int]:
    """The cells whose visit, goal flag, block visit or failure counts differ from before (flat)."""
    visited, goal, blocks, failures = before
    b = agent.planner.explore_block
    rows, cols = agent.visited.shape
    block_of = (np.arange(rows)[:, None] // b, np.arange(cols)[None, :] // b)
    block_changed = (agent.block_visited != blocks)[block_of]
    changed = ((agent.visited != visited) | (agent.goal != goal) | block_changed
               | (agent._failures != failures).any(axis=2))
    return set(np.flatnonzero(changed).tolist())


def logged_since(log: np.ndarray, start: int) -> list[int]:
    ring = log.shape[0] - 1
    assert log[0] - start <= ring
    return [int(log[1 + j % ring]) for j in range(start, int(log[0]))]


@pytest.mark.parametrize("seed", range(6))
def test_the_log_lists_every_cell_the_kernels_change(seed):
    """Between any two steps, every cell whose inputs changed is in the log (blocks: one of their cells)."""
    agent = make_agent(seed)
    walk = Walk(agent, seed)
    b = agent.planner.explore_block
    cols = agent.visited.shape[1]
    for episode in range(6):
        for step in range(150):
            if step == 0:  # (an episode's start takes the tables, or a working copy of the failures)
                walk.start(learning=episode % 3 != 2)
            before, start = inputs(agent), int(agent._log[0])
            walk.step() if step else walk.first()
            logged = set(logged_since(agent._log, start))
            for i in changed_cells(agent, before):
                block = ((i // cols) // b, (i % cols) // b)
                assert i in logged or any(((j // cols) // b, (j % cols) // b) == block for j in logged), i
    assert agent._state[sp.MISMATCHES] == 0
    assert agent.goal.sum() >= 2  # (goal cells found after the first: a repair's changes)


def drive_twins(tracked: list[PlannerTrainingAgent], compared: list[PlannerTrainingAgent], seed: int,
                episodes: int, steps: int) -> None:
    """The same walks of `tracked` (repairs off the log) and `compared` (TRACKED off: every repair compares
    every cell), copy by copy: the same directions, buffers and scalars after every step."""
    for agent in compared:
        agent._state[sp.TRACKED] = 0
    walks = [[Walk(a, seed + 10 * c) for c, a in enumerate(group)] for group in (tracked, compared)]
    for episode in range(episodes):
        learning = episode % 3 != 2
        for step in range(steps):
            for c in range(len(tracked)):
                got = [w[c].begin(learning) if step == 0 else w[c].step() for w in walks]
                assert got[0] == got[1] or (np.isnan(got[0]) and np.isnan(got[1]))
                a, b = tracked[c], compared[c]
                np.testing.assert_array_equal(a._work, b._work)
                np.testing.assert_array_equal(a._state[SCALARS], b._state[SCALARS])
                np.testing.assert_array_equal(a._failures, b._failures)
    for a, b in zip(tracked, compared, strict=True):
        assert a._state[sp.MISMATCHES] == 0 and b._state[sp.MISMATCHES] == 0
        assert a._state[sp.REPAIRS] == b._state[sp.REPAIRS]
        assert b._state[sp.LOGGED_REPAIRS] == 0
        assert a._state[sp.LOGGED_REPAIRS] > 0.5 * a._state[sp.REPAIRS] > 0  # most repairs read the log
        np.testing.assert_array_equal(a.distance, a.reference_distance())


@pytest.mark.parametrize("seed", range(8))
def test_repairs_off_the_log_equal_the_full_comparison_and_full_plans(seed):
    drive_twins([make_agent(seed, 80 if seed == 0 else None)], [make_agent(seed, 80 if seed == 0 else None)],
                seed, episodes=6, steps=250)


@pytest.mark.parametrize("seed", range(3))
def test_copies_sharing_tables_share_the_log(seed):
    """Copies learn into one set of tables: each copy's repairs see the others' changes too."""
    groups = [[make_agent(seed) for _ in range(3)] for _ in range(2)]
    for group in groups:
        for c, agent in enumerate(group[1:], start=1):
            agent.rng = np.random.default_rng([seed, 1, c])
        share_tables(group)
        assert all(agent._log is group[0]._log and agent._state[sp.TRACKED] for agent in group)
    drive_twins(groups[0], groups[1], seed, episodes=3, steps=200)


def kernel_replan(agent: PlannerTrainingAgent) -> tuple[int, int]:
    """A replan as the kernels make it (PlannerTrainingAgent.replan would log that anything changed):
    (repairs, repairs off the log) it made."""
    s = agent._state
    before = int(s[sp.REPAIRS]), int(s[sp.LOGGED_REPAIRS])
    sp.replan(agent.learning, agent.visited, agent.block_visited, agent.goal, agent._failures, agent._work,
              s, agent._params, bool(agent.goal.any()), agent._log, *agent._shared)
    return int(s[sp.REPAIRS]) - before[0], int(s[sp.LOGGED_REPAIRS]) - before[1]


def walked(seed: int, steps: int = 40) -> PlannerTrainingAgent:
    agent = make_agent(seed)
    walk = Walk(agent, seed)
    walk.begin(learning=True)
    for _ in range(steps):
        walk.step()
    agent.goal[min(walk.goal)] = True  # (a target field no block's visit changes)
    kernel_replan(agent)  # a full plan: a goal is known
    return agent


def test_tables_of_another_set_or_written_outside_the_kernels_are_compared_cell_by_cell():
    a, b = make_agent(1), make_agent(1)
    b.failures = a.failures  # only one table of a's: no log has every change of b's tables
    assert not b._state[sp.TRACKED] and b._log is not a._log
    b.visited, b.block_visited, b.goal, b.known = a.visited, a.block_visited, a.goal, a.known
    assert b._state[sp.TRACKED] and b._log is a._log
    agent = walked(1)
    assert kernel_replan(agent) == (1, 1)  # nothing changed: off the (empty) log
    agent.failures[3, 3, 2] += 5.0  # written outside the kernels
    agent.tables_changed()
    assert kernel_replan(agent) == (1, 0)
    assert agent._state[sp.MISMATCHES] == 0
    agent.load_tables({name: table.copy() for name, table in agent.tables().items()})
    assert int(agent._log[1 + (agent._log[0] - 1) % (agent._log.shape[0] - 1)]) == sp.EVERYTHING


def test_an_overrun_log_falls_back_on_the_full_comparison():
    agent = walked(2)
    for _ in range(agent._log.shape[0]):  # more entries than the ring holds, since the plan
        sp.log_change(agent._log, 0)
    agent.failures[3, 3, 2] += 5.0  # (not logged: only the full comparison finds it)
    assert kernel_replan(agent) == (1, 0)
    assert agent._state[sp.MISMATCHES] == 0
    agent.failures[3, 3, 2] += 5.0
    sp.log_change(agent._log, 3 * agent.grid.cols + 3)
    assert kernel_replan(agent) == (1, 1)
    assert agent._state[sp.MISMATCHES] == 0
