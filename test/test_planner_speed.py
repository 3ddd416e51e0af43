"""The planner's compiled kernels (training_agent.shortest) against the reference they replaced: scipy's
dijkstra on the reversed move graph, numpy edge costs, and the Python rule that read the next move off
the distance field. Equal means bit for bit: distances with ==, moves and ties as sets."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from piano_sim.world import load
from piano_training.trainer import InProcessRun, RunConfig
from training_agent import shortest as sp
from training_agent.planner import STEP_LENGTHS, PlannerParams, PlannerTrainingAgent
from training_agent.td import NEIGHBOURS, Grid


def scipy_field(costs: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """Distance to the nearest source along the moves of costs (rows, cols, 8), by scipy."""
    rows, cols, _ = costs.shape
    data, frm, to = [], [], []
    for r in range(rows):
        for c in range(cols):
            for k, (dc, dr) in enumerate(NEIGHBOURS.tolist()):
                if 0 <= r + dr < rows and 0 <= c + dc < cols:
                    frm.append((r + dr) * cols + c + dc)  # reversed: from the move's target to its source
                    to.append(r * cols + c)
                    data.append(costs[r, c, k])
    n = rows * cols
    graph = csr_matrix((data, (frm, to)), shape=(n, n))
    return dijkstra(graph, directed=True, indices=np.flatnonzero(sources), min_only=True)


@pytest.mark.parametrize("seed", range(8))
def test_grid_dijkstra_gives_scipys_distances_exactly(seed):
    rng = np.random.default_rng(seed)
    rows, cols = rng.integers(1, 30, size=2)
    # Costs as the planner forms them (length x (1 + failures / 2)): many equal-cost ways, many ties.
    failures = rng.choice([0.0, 0.0, 0.0, 0.5, 1.0, 0.25, 3.0], size=(rows, cols, 8))
    costs = STEP_LENGTHS * 10.0 * (1.0 + failures / 2.0)
    if seed % 2:
        costs *= rng.choice([1.0, 100.0], size=costs.shape)
    sources = rng.random(rows * cols) < (0.02 if seed % 3 else 0.3)
    sources[rng.integers(rows * cols)] = True
    n = rows * cols
    dist, heap, pos = np.empty(n), np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    sp.grid_dijkstra(costs, sources, dist, heap, pos)
    np.testing.assert_array_equal(dist, scipy_field(costs, sources))


def reference_best_moves(agent: PlannerTrainingAgent, distance: np.ndarray, row: int, col: int, local: bool
                         ) -> tuple[float, list[int]]:
    """The Python rule the kernel replaced (PlannerTrainingAgent._best_moves before the kernels)."""
    best_value, ties = math.inf, []
    for k, (dc, dr) in enumerate(NEIGHBOURS):
        r, c = row + int(dr), col + int(dc)
        if not agent.grid.inside(r, c):
            continue
        b = agent.planner.explore_block
        if local and not (not agent.block_visited[r // b, c // b]
                          and agent._failures[row, col, k] < agent.planner.failure_scale):
            continue
        length = STEP_LENGTHS[k] * agent.grid.cell_size
        failures = (max(agent._failures[row, col, k], agent._plan_failures[row, col, k])
                    + agent._entry_penalty[r, c])
        cost = length * (1.0 + failures / agent.planner.failure_scale) * agent._unknown_factor[row, col, k]
        value = cost if local else cost + distance[r, c]
        if value < best_value - 1e-9:
            best_value, ties = value, [k]
        elif abs(value - best_value) <= 1e-9:
            ties.append(k)
    return best_value, ties


def random_agent(seed: int) -> PlannerTrainingAgent:
    rng = np.random.default_rng(seed)
    width, height = rng.integers(20, 260, size=2)
    agent = PlannerTrainingAgent(Grid(-5.0, 3.0, float(width), float(height), 10.0),
                                 planner=PlannerParams(explore_block=int(rng.integers(1, 4))))
    shape = agent.failures.shape
    agent.failures[...] = rng.choice([0.0, 0.0, 0.0, 1.0, 2.0, 0.5, 1.5, 5.0], size=shape)
    agent.visited[...] = rng.random(shape[:2]) < 0.4
    agent.known[...] = rng.random(shape) < 0.5
    for r, c in zip(*np.nonzero(agent.visited), strict=True):
        agent.block_visited[r // agent.planner.explore_block, c // agent.planner.explore_block] = True
    if seed % 3 == 0:
        agent.goal[rng.integers(shape[0]), rng.integers(shape[1])] = True
    agent.learning = seed % 2 == 0
    agent.begin_episode()
    return agent


@pytest.mark.parametrize("seed", range(12))
def test_replan_gives_the_reference_field_and_the_same_next_moves(seed):
    agent = random_agent(seed)
    agent.replan()
    expected = agent.reference_distance()
    np.testing.assert_array_equal(agent.distance, expected)
    refused = agent.refused().reshape(agent.visited.shape)
    np.testing.assert_array_equal(agent._entry_penalty, np.where(agent.visited, 0.0, refused))
    rng = np.random.default_rng(seed)
    agent._failures[...] += rng.random(agent.failures.shape) < 0.1  # failures since the plan count at once
    for row in range(agent.grid.rows):
        for col in range(agent.grid.cols):
            for local in (False, True):
                best_value, ties = reference_best_moves(agent, expected, row, col, local)
                k, value, mask = sp.best_moves(agent.block_visited, agent._failures, agent._work,
                                               agent._state, agent._params, row, col, local)
                assert [j for j in range(8) if mask >> j & 1] == ties
                assert value == best_value and (k == ties[0] if ties else k == -1)


# Hashes of every step (episode, step, pose, joint) and the learned failures, recorded with the scipy
# planner (commit bf1f0a4, before the kernels): planner + heading, seed 3, training then one frozen episode.
REFERENCE = {("open", 6, 2000): "da78ffaf2c4f71e2057045b9ed2eb32e537fb1596ab05221ba5daaec5ff30b39",
             ("room", 2, 3000): "a748f0c2655f3baec78d6b77f3af9e06c8befb5b5add7a62047e2dd91fcf3b78"}


@pytest.mark.parametrize("world, episodes, max_steps", list(REFERENCE))
def test_planner_runs_step_for_step_as_with_scipy(world, episodes, max_steps):
    run = InProcessRun(load(world), RunConfig(episodes=episodes, eval_episodes=1, max_steps=max_steps, seed=3,
                                              training_agent="planner", intermediate_agent="heading"))
    h = hashlib.sha256()

    def on_step(e, k, pose, joint):
        h.update(repr((e, k, *pose, joint)).encode())

    for e in range(episodes):
        run.run_episode(e, learning=True, on_step=on_step)
    run.run_episode(episodes, learning=False, on_step=on_step)
    h.update(run.agents.training.failures.tobytes())
    assert h.hexdigest() == REFERENCE[(world, episodes, max_steps)]


@pytest.mark.parametrize("seed", range(6))
def test_repaired_fields_equal_full_plans_through_random_changes(seed):
    """Failures added and forgiven, cells and blocks visited, a goal found: every replan that repairs the
    last field gives what a full plan gives (the kernels' check mode), and scipy's field at the end."""
    agent = random_agent(seed)
    agent._state[sp.CHECK] = 1
    rng = np.random.default_rng(seed + 100)
    rows, cols = agent.visited.shape
    b = agent.planner.explore_block
    for step in range(60):
        for _ in range(int(rng.integers(1, 4))):
            r, c, k = rng.integers(rows), rng.integers(cols), rng.integers(8)
            if rng.random() < 0.6:
                agent._failures[r, c, k] += 1.0
            else:
                agent._failures[r, c, k] *= 0.5
            if rng.random() < 0.3:
                agent.visited[r, c] = agent.block_visited[r // b, c // b] = True
        if step == 40 and not agent.goal.any():
            agent.goal[rng.integers(rows), rng.integers(cols)] = True
        agent.replan()
    assert agent._state[sp.MISMATCHES] == 0
    assert agent.replans[1] >= 40  # most were repairs
    np.testing.assert_array_equal(agent.distance, agent.reference_distance())
