"""The planner training agent's rules on constructed cases (training_agent.planner): exploration by
blocks, refused cells, stalls, consistent directions, and the frozen policy's working memory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from training_agent.planner import PlannerParams, PlannerTrainingAgent
from training_agent.td import NEIGHBOURS, Grid


def _agent(**planner) -> PlannerTrainingAgent:
    return PlannerTrainingAgent(Grid(0.0, 0.0, 100.0, 100.0, 10.0), planner=PlannerParams(**planner))


def _centre(agent: PlannerTrainingAgent, row: int, col: int) -> tuple[float, float]:
    return agent.grid.centre(row, col)


def _k(dcol: int, drow: int) -> int:
    return [tuple(n) for n in NEIGHBOURS.tolist()].index((dcol, drow))


def test_a_visit_marks_the_cells_block_and_refused_cells_are_no_targets():
    agent = _agent(explore_block=2, refuse_limit=3.0)
    agent.direction(*_centre(agent, 4, 4))
    assert agent.visited[4, 4] and agent.block_visited[2, 2] and agent.block_visited.sum() == 1
    targets = set(agent.exploration_targets(agent.refused()).tolist())
    cols = agent.grid.cols
    assert not {4 * cols + 4, 4 * cols + 5, 5 * cols + 4, 5 * cols + 5} & targets  # the whole block
    assert 4 * cols + 6 in targets
    agent.failures[4, 5, _k(1, 0)] = 2.0  # (4, 6) refused from the west twice and from the south once
    agent.failures[3, 6, _k(0, 1)] = 1.0
    assert 4 * cols + 6 not in agent.exploration_targets(agent.refused())


@pytest.mark.parametrize("goal_known, expected", [(False, 1.0), (True, 0.0)])
def test_stalling_in_a_cell_counts_as_a_failure_only_while_exploring(goal_known, expected):
    agent = _agent(stall_steps=4)
    agent.goal[0, 0] = goal_known
    x, y = _centre(agent, 5, 5)
    agent.direction(x, y)
    row, col, k = agent._target
    for _ in range(4):  # moved, no collision, still in the cell
        agent.update(x, y, x + 0.1, y, reached=False, collided=False, moved=True)
    assert agent.failures[row, col, k] == expected


def test_the_indicated_move_is_always_a_shortest_path_step():
    """After failures that make the planned way dearer, the agent plans again rather than follow a
    stale distance field: the chosen move's cost + distance equals the cell's distance (a step of a
    shortest path), so two cells can never point at each other."""
    agent = _agent(replan_after=1000)  # only the consistency rule can trigger the replan
    agent.goal[5, 9] = True
    agent.visited[:] = True
    agent.block_visited[:] = True
    x, y = _centre(agent, 5, 5)
    agent.direction(x, y)
    planned = agent.distance[5, 5]
    for _ in range(6):  # the planned move fails; the stale field would keep pointing at it
        agent.update(x, y, x, y, reached=False, collided=True, moved=False)
        agent.direction(x, y)
        row, col, k = agent._target
        dcol, drow = NEIGHBOURS[k]
        length = math.hypot(dcol, drow) * agent.grid.cell_size
        cost = length * (1 + agent.failures[row, col, k] / agent.planner.failure_scale)
        assert cost + agent.distance[row + drow, col + dcol] == pytest.approx(agent.distance[row, col])
    assert agent.failures[5, 5].sum() == 6
    assert agent.distance[5, 5] > planned  # it did plan again


def test_a_frozen_policy_has_a_working_memory_and_keeps_to_moves_it_knows():
    agent = _agent()
    agent.goal[5, 9] = True
    agent.visited[:] = True
    agent.block_visited[:] = True
    agent.known[5, :, _k(1, 0)] = True  # the straight way east has worked before,
    agent.known[5, 5, :] = agent.known[4, 5:, :] = True  # and so has a way round through the row below
    agent.learning = False
    agent.begin_episode()
    x, y = _centre(agent, 6, 6)
    agent.direction(x, y)
    assert agent._target == (6, 6, _k(0, -1))  # east along row 6 is as short, but never done
    x, y = _centre(agent, 5, 5)
    agent.direction(x, y)
    assert agent._target == (5, 5, _k(1, 0))
    learned = agent.failures.copy()
    indicated = []
    for _ in range(2):  # the known way east fails twice
        agent.update(x, y, x, y, reached=False, collided=True, moved=False)
        agent.direction(x, y)
        indicated.append(agent._target[2])
    assert indicated[-1] == _k(1, -1)  # it turned to the way round within the episode
    np.testing.assert_array_equal(agent.failures, learned)  # ...and learned nothing
    agent.begin_episode()
    agent.direction(x, y)
    assert agent._target == (5, 5, _k(1, 0))  # the next episode starts from the learned tables


def test_a_frozen_policy_without_working_memory_keeps_pointing():
    agent = _agent(eval_memory=False)
    agent.goal[5, 9] = True
    agent.visited[:] = True
    agent.block_visited[:] = True
    agent.known[5, :, _k(1, 0)] = True
    agent.learning = False
    agent.begin_episode()
    x, y = _centre(agent, 5, 5)
    for _ in range(8):
        agent.direction(x, y)
        agent.update(x, y, x, y, reached=False, collided=True, moved=False)
    assert agent._target == (5, 5, _k(1, 0))


@pytest.mark.parametrize("field, value", [("failure_scale", 0.0), ("explore_block", 0), ("stall_steps", 0),
                                          ("refuse_limit", -1.0), ("eval_unknown_cost", 0.5)])
def test_bad_planner_parameters_are_refused(field, value):
    with pytest.raises(ValueError, match=field):
        _agent(**{field: value})
