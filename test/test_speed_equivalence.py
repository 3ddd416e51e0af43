"""The compiled fast paths of the training step against the plain formulas they replace, on random
inputs and on exact boundary cases: bit for bit the same states, Q-values, choices, directions,
V tables and generator states.

- corner states kernel          vs quantise + obstacle_bits + peer_bits + state_index
- update_corners, CornerLearner.update  vs the numpy Q-learning formula
- IntermediateAgent.choose       vs candidates + summed_q + numpy mask and argmax + seeded tie-break
  (random proposals with ties, headings, directions, deadlock levels, exact sector boundaries)
- TDTrainingAgent.direction / update, cell_of  vs Grid.cell, the numpy argmax and the TD formula
"""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from intermediate_agent.params import IntermediateParams
from intermediate_agent.selector import IntermediateAgent
from learning_agents.params import LearnerParams
from learning_agents.qlearning import CornerLearner, corner_states, state_index, update_corners
from piano_contract.encoding import obstacle_bits, peer_bits, quantise
from piano_sim.physics import joint_action_table
from piano_sim.world import ObjectSpec
from piano_training.trainer import InProcessRun, RunConfig
from training_agent.params import TrainingParams
from training_agent.td import NEIGHBOUR_ANGLES, NEIGHBOURS, Grid, TDTrainingAgent, cell_of

TABLE = joint_action_table(ObjectSpec(), 4.0)


# -- corner states --------------------------------------------------------------------------

def reference_states(ranges, max_range, levels_count):
    levels = quantise(ranges, max_range, levels_count)
    heard = peer_bits(obstacle_bits(levels, levels_count))
    return state_index(levels, heard, levels_count).tolist()


def random_ranges(rng, max_range):
    bins = 5
    edges = np.arange(bins + 1) * (max_range / bins)  # exact bin edges, and their float32 neighbours
    special = np.concatenate([edges, np.nextafter(edges.astype(np.float32), np.float32(0)),
                              np.nextafter(edges.astype(np.float32), np.float32(np.inf)),
                              [0.0, np.inf, max_range * 3, 1e-30]])
    ranges = rng.uniform(0, max_range * 1.3, (4, 5))
    pick = rng.random((4, 5)) < 0.4
    ranges[pick] = rng.choice(special, pick.sum())
    if rng.random() < 0.2:  # all clear: no bit anywhere
        ranges[...] = np.inf
    elif rng.random() < 0.2:  # only one corner senses something
        ranges[...] = np.inf
        ranges[rng.integers(4), rng.integers(5)] = rng.uniform(0, max_range)
    return ranges.astype(np.float32)


@pytest.mark.parametrize("max_range, levels_count", [(30.0, 6), (25.0, 6), (30.0, 4), (7.5, 2)])
def test_corner_states_kernel_is_quantise_bits_and_index(max_range, levels_count):
    rng = np.random.default_rng(11)
    out = np.empty(4, dtype=np.int64)
    for _ in range(3000):
        ranges = random_ranges(rng, max_range)
        corner_states(ranges, (levels_count - 1) / max_range, levels_count, out)
        assert out.tolist() == reference_states(ranges, max_range, levels_count)


def test_trainer_corner_states_is_the_reference():
    run = SimpleNamespace(config=RunConfig())
    p = run.config.learner
    rng = np.random.default_rng(5)
    for _ in range(500):
        ranges = random_ranges(rng, p.sensor_range)
        got = InProcessRun.corner_states(run, ranges)
        assert got == reference_states(ranges, p.sensor_range, p.sensor_levels)
        assert all(type(s) is int for s in got)


# -- Q updates ------------------------------------------------------------------------------

def reference_update(q, p, state, action, next_state, collided, moved):
    reward = p.penalty if collided else 0.0
    q_sa = q[state, action]
    bootstrap = q_sa if (collided or not moved) else q[next_state].max()
    new = (1.0 - p.alpha) * q_sa + p.alpha * (reward + p.gamma * bootstrap)
    q[state, action] = new
    return float(new)


@pytest.mark.parametrize("params", [LearnerParams(), LearnerParams(alpha=0.37, gamma=0.61, penalty=-0.3)])
def test_q_updates_match_the_numpy_formula(params):
    rng = np.random.default_rng(3)
    learners = [CornerLearner(i, params) for i in range(4)]
    for learner in learners:
        shape = learner.q.shape
        learner.q[:] = rng.choice([2.0, 1.5, -0.1, 0.3], shape) + rng.normal(0, 1e-3, shape)
    reference = [learner.q.copy() for learner in learners]
    tables = tuple(learner.q for learner in learners)
    n = params.n_states
    for step in range(5000):
        states = rng.integers(0, n, 4)
        if rng.random() < 0.3:
            states[:] = states[0]  # the same state in several corners
        next_states = rng.integers(0, n, 4)
        actions = rng.integers(0, 4, 4)
        collided, moved = bool(rng.random() < 0.3), bool(rng.random() < 0.8)
        for i in range(4):
            reference_update(reference[i], params, states[i], actions[i], next_states[i], collided, moved)
        if step % 2:
            update_corners(tables, states, actions, next_states, collided, moved, params.alpha, params.gamma,
                           params.penalty)
        else:
            for i, learner in enumerate(learners):
                got = learner.update(int(states[i]), int(actions[i]), int(next_states[i]),
                                     collided=collided, moved=moved)
                assert got == reference[i][states[i], actions[i]]
    for learner, ref in zip(learners, reference, strict=True):
        assert learner.q.tobytes() == ref.tobytes()


# -- intermediate agent ----------------------------------------------------------------------

def reference_choose(agent, proposals, direction, theta):
    """IntermediateAgent.choose before the kernel: numpy mask, sum, argmax, seeded tie-break."""
    proposals = np.asarray(proposals, dtype=np.float64)
    mask, agent.last_level = agent.candidates(direction, theta)
    values = np.where(mask, agent.summed_q(proposals), -np.inf)
    best = np.flatnonzero(values == values.max())
    return int(best[0] if len(best) == 1 else best[int(agent.rng.integers(len(best)))])


def boundary_directions(agent, rng, theta):
    """Directions exactly on a sector edge of some joint action's translation (and 1 ulp beside)."""
    angles = agent.translation_angle[agent.translates]
    angle = float(rng.choice(angles))
    width = rng.choice([agent.params.sector, agent.params.wide_sector])
    d = theta + angle + rng.choice([-1.0, 1.0]) * width
    return [d, np.nextafter(d, np.inf), np.nextafter(d, -np.inf), theta + angle]


@pytest.mark.parametrize("params", [IntermediateParams(), IntermediateParams(deadlock_rule=False),
                                    IntermediateParams(sector=math.pi / 8, wide_sector=math.pi / 3,
                                                       widen_after=1, any_after=2)])
def test_choose_matches_the_numpy_reference(params):
    fast, slow = (IntermediateAgent.for_table(TABLE, params, seed=7) for _ in range(2))
    rng = np.random.default_rng(21)
    for step in range(4000):
        kind = rng.integers(3)
        if kind == 0:  # many ties: few distinct values
            proposals = rng.choice([2.0, 1.9999, 0.5], (4, 4))
        elif kind == 1:  # all equal: every candidate ties
            proposals = np.full((4, 4), 2.0)
        else:
            proposals = rng.normal(size=(4, 4))
        theta = float(rng.uniform(-math.pi, math.pi))
        if rng.random() < 0.5:
            directions = boundary_directions(slow, rng, theta)
        else:
            directions = [float(NEIGHBOUR_ANGLES[rng.integers(8)]), float(rng.uniform(-4, 4))]
        for direction in directions:
            joint = fast.choose(proposals, direction, theta)
            assert joint == reference_choose(slow, proposals, direction, theta), step
            assert fast.last_level == slow.last_level
            moved = bool(rng.random() < 0.4)
            fast.observe(joint, moved)
            slow.observe(joint, moved)
            assert np.array_equal(fast.tried, slow.tried) and fast.still_steps == slow.still_steps
        if rng.random() < 0.02:
            fast.begin_episode()
            slow.begin_episode()
    assert fast.rng.bit_generator.state == slow.rng.bit_generator.state


def test_choose_from_tables_reads_the_corners_rows():
    fast, slow = (IntermediateAgent.for_table(TABLE, IntermediateParams(), seed=3) for _ in range(2))
    rng = np.random.default_rng(8)
    tables = tuple(rng.choice([2.0, 1.0, 0.25], (50, 4)) for _ in range(4))
    for _ in range(2000):
        rows = rng.integers(0, 50, 4)
        proposals = np.stack([tables[i][rows[i]] for i in range(4)])
        direction, theta = float(rng.uniform(-4, 4)), float(rng.uniform(-4, 4))
        assert fast.choose_from_tables(tables, rows, direction, theta) == reference_choose(
            slow, proposals, direction, theta)
    assert fast.rng.bit_generator.state == slow.rng.bit_generator.state


# -- training agent ------------------------------------------------------------------------

def grid_points(rng, grid, count):
    xs = rng.uniform(grid.origin_x - 30, grid.origin_x + grid.cols * grid.cell_size + 30, count)
    ys = rng.uniform(grid.origin_y - 30, grid.origin_y + grid.rows * grid.cell_size + 30, count)
    edges_x = grid.origin_x + rng.integers(-2, grid.cols + 3, count) * grid.cell_size
    edges_y = grid.origin_y + rng.integers(-2, grid.rows + 3, count) * grid.cell_size
    pick = rng.random(count) < 0.3
    xs[pick] = edges_x[pick]
    ys[pick] = edges_y[pick]
    pick = rng.random(count) < 0.1
    xs[pick] = np.nextafter(xs[pick], -np.inf)
    return list(zip(xs.tolist(), ys.tolist(), strict=True))


GRIDS = [Grid(0.0, 0.0, 100.0, 100.0, 10.0), Grid(-12.5, 3.3, 77.7, 41.0, 3.7),
         Grid(0.0, 0.0, 5.0, 5.0, 10.0)]  # one cell: its neighbours lie outside the grid


@pytest.mark.parametrize("grid", GRIDS)
def test_cell_of_is_grid_cell(grid):
    rng = np.random.default_rng(2)
    for x, y in grid_points(rng, grid, 5000):
        got = cell_of(grid.origin_x, grid.origin_y, grid.cell_size, grid.rows, grid.cols, x, y)
        assert got == grid.cell(x, y)


def reference_direction(agent, x, y):
    row, col = agent.grid.cell(x, y)
    values = agent._padded[row + NEIGHBOURS[:, 1] + 1, col + NEIGHBOURS[:, 0] + 1]
    best = np.flatnonzero(values == values.max())
    k = int(best[0] if len(best) == 1 else best[int(agent.rng.integers(len(best)))])
    agent._target = (row + int(NEIGHBOURS[k][1]), col + int(NEIGHBOURS[k][0]))
    return float(NEIGHBOUR_ANGLES[k])


def reference_td_update(agent, x, y, next_x, next_y, *, reached, collided, moved):
    if not agent.learning:
        return
    p = agent.params
    s = agent.grid.cell(x, y)
    if reached:
        agent.v[s] += p.alpha * (p.goal_reward - agent.v[s])
        return
    if collided:
        agent.v[s] += p.alpha * (p.blocked_penalty + p.gamma * agent.v[s] - agent.v[s])
        if p.blocked_target_update and agent._target is not None and agent._target != s:
            t = agent._target
            agent.v[t] += p.alpha * (p.blocked_target_reward + p.gamma * agent.v[s] - agent.v[t])
        return
    s2 = agent.grid.cell(next_x, next_y)
    agent.v[s] += p.alpha * (p.gamma * agent.v[s2] - agent.v[s])


def outcome_of(update, *args, **kw):
    """None, or the exception's type (a target outside a one-cell grid: numpy's IndexError)."""
    try:
        update(*args, **kw)
    except IndexError as exc:
        return type(exc)
    return None


@pytest.mark.parametrize("grid", GRIDS)
@pytest.mark.parametrize("params", [TrainingParams(), TrainingParams(blocked_target_update=False),
                                    TrainingParams(alpha=0.6, gamma=0.3, blocked_target_reward=0.2)])
def test_td_agent_matches_the_numpy_reference(grid, params):
    fast, slow = TDTrainingAgent(grid, params, seed=4), TDTrainingAgent(grid, params, seed=4)
    rng = np.random.default_rng(6)
    points = grid_points(rng, grid, 6000)
    for step, (x, y) in enumerate(points[:-1]):
        if step % 500 == 0:  # a table with many equal values: ties in the 8 neighbours
            values = rng.choice([2.0, 1.0, 0.5], fast.v.shape)
            fast.v[...] = values
            slow.v[...] = values
        if rng.random() < 0.5:
            assert fast.direction(x, y) == reference_direction(slow, x, y)
            assert fast._target == slow._target
        elif rng.random() < 0.1:
            fast.begin_episode()
            slow.begin_episode()
        nx, ny = points[step + 1] if rng.random() < 0.3 else (x + rng.normal(0, 5), y + rng.normal(0, 5))
        outcome = dict(reached=bool(rng.random() < 0.05), collided=bool(rng.random() < 0.3), moved=True)
        assert outcome_of(fast.update, x, y, nx, ny, **outcome) == outcome_of(
            reference_td_update, slow, x, y, nx, ny, **outcome)
        assert fast.v.tobytes() == slow.v.tobytes(), step
    assert fast.rng.bit_generator.state == slow.rng.bit_generator.state
