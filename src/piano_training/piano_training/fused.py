"""The paper's agents and the simulator in one compiled loop: `piano train` without Python per step.

A step of the loop is a step of the node graph (docs/interfaces.md) for every copy of the world in the
batch, with BatchRun's results:
  1. two tasks at once, one per thread (they share nothing): the training agent's TD update and
     indication (training_agent.batch.indicate_copy), copy by copy, each learning into V before the next
     reads it; and the corners' pending updates of the step before, corner by corner in copy order
     (learning_agents.batch.command_corner), then per copy each corner's levels and bit, the OR of its
     peers' bits, and its proposal in that state with the copy's pending Q update applied
     (learning_agents.batch), and the intermediate agent's observation (intermediate_agent.batch);
  2. per copy, in parallel over the copies when the batch is large (the copies share nothing there): the
     intermediate agent's choice, and the simulator's step (piano_sim.vec_env.step_copy) unless its
     episode has ended. Ties are drawn from each copy's own generators, as numpy draws them.
The corners learn from a step one step late, where BatchRun learns before the simulator steps: nothing
between reads their tables, and the loop learns before it returns, so the tables are the same.
The loop returns to Python when an episode of some copy ends, so the schedule (resets, evaluation) and
the results stay in Python, once per episode. The kernels are the ones the nodes and the reference loops
run, so a fused run gives the same trace as InProcessRun's and BatchRun's step-by-step loops
(test_fused.py).

Fused: training agent `paper` (a grid of more than one cell) with intermediate agent `paper`, and four
corners of equal parameters. Anything else takes the step-by-step loops.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from intermediate_agent.selector import _ROWS, IntermediateAgent, _choose_kernel
from learning_agents.batch import _tentative
from learning_agents.qlearning import _update, corner_states
from piano_contract.parallel import compiled_twice, kernel_for
from piano_contract.typed_lists import typed_list
from piano_sim.vec_env import step_copy
from training_agent.batch import ANGLES, STEP_COLS, STEP_ROWS
from training_agent.td import TDTrainingAgent, _best_neighbours, _td_update


def _fused_steps(world, motion, tables, corner_actions, levels_count, scale, alpha, gamma, penalty,
                 td, angles, step_rows, step_cols, geometry, rule, active, state, stats, flags, ranges,
                 learning, prev_state, prev_action, armed, prev_x, prev_y, t_learning, has_target, target,
                 t_rngs, still, tried, last_joint, i_levels, i_rngs, poses, actions, ended, limit):
    """Steps of every copy in `active` (sorted) until an episode ends (ended[c] set) or `limit` steps;
    returns the steps made. Per copy c: state (x, y, theta), stats (steps, collisions, path length),
    flags (collided, moved, reached, terminated, truncated) and ranges (4, 5) are its observation;
    poses[c, k] and actions[c, k] record step k of its episode.
    What copies share in order (the training agent's V; the corners' tables, with their proposals, which
    read them) runs copy by copy, the two beside each other; what a copy does alone (its intermediate
    agent's choice, its simulator step) runs in parallel over the copies (numba.prange, a plain range
    when compiled without parallel)."""
    m = active.shape[0]
    corners = len(tables)
    states = np.empty((m, corners), dtype=np.int64)
    pending = np.empty((m, corners), dtype=np.bool_)
    rows = np.empty((m, corners, 4))
    directions = np.empty(m)
    joints = np.zeros(m, dtype=np.int64)
    best = np.empty((m, corner_actions.shape[0]), dtype=np.int64)
    seen = np.empty_like(flags)  # each copy's outcome flags as its corners learn from them (_learn)
    for made in range(limit):
        # Two tasks that share nothing, one per thread: the training agent, copy by copy (each learns
        # into V before the next reads it); the corners' updates of the step before (corner by corner in
        # copy order), then each copy's corners' proposals and its intermediate agent's observation.
        for task in numba.prange(2):
            if task == 0:
                for n in range(m):
                    directions[n] = _indicate(td, angles, step_rows, step_cols, active[n], state, stats,
                                              flags, learning, prev_x, prev_y, t_learning, has_target, target,
                                              t_rngs, best[n])
            else:
                if made > 0:
                    _learn(tables, corner_actions, alpha, gamma, penalty, active, states, pending, joints,
                           seen, learning, prev_state, prev_action, armed)
                for n in range(m):
                    _propose(tables, levels_count, scale, alpha, gamma, penalty, active[n], stats, flags,
                             ranges, prev_state, prev_action, armed, states[n], pending[n], rows[n])
                    _observe(active[n], stats, flags, still, tried, last_joint, rule[4])
        over = _mark_ended(active, flags, ended)
        for n in numba.prange(m):  # per copy: the intermediate agent's choice, the simulator's step
            c = active[n]
            joints[n] = _choose(geometry, rule, c, state, flags, directions[n], rows[n], still, tried,
                                last_joint, i_levels, i_rngs, best[n])
            seen[c] = flags[c]
            _step(world, motion, c, joints[n], state, stats, flags, ranges, poses, actions, ended)
        if over or made + 1 == limit:  # the corners learn from this step before the loop returns
            _learn(tables, corner_actions, alpha, gamma, penalty, active, states, pending, joints, seen,
                   learning, prev_state, prev_action, armed)
            return made + 1
    return limit


@numba.njit(cache=True, nogil=True)
def _learn(tables, corner_actions, alpha, gamma, penalty, active, states, pending, joints, flags, learning,
           prev_state, prev_action, armed):
    """The corners learn, corner by corner in copy order (as CornerBatch.command), and remember this step."""
    for i in range(len(tables)):
        for n in range(active.shape[0]):
            c = active[n]
            if pending[n, i]:
                _update(tables[i], prev_state[i][c], prev_action[i][c], states[n, i], flags[c, 0],
                        flags[c, 1], alpha, gamma, penalty)
            prev_state[i][c] = states[n, i]
            prev_action[i][c] = corner_actions[joints[n], i]
            armed[i][c] = learning[c] and not (flags[c, 3] or flags[c, 4])


@numba.njit(cache=True, nogil=True)
def _step(world, motion, c, joint, state, stats, flags, ranges, poses, actions, ended):
    """The simulator steps copy c unless its episode ended; its pose and action recorded."""
    if not ended[c]:
        step_copy(*world, *motion, c, joint, state, stats, flags[c], ranges[c])
        k = np.int64(stats[c, 0])
        poses[c, k, 0], poses[c, k, 1], poses[c, k, 2] = state[c, 0], state[c, 1], state[c, 2]
        actions[c, k] = joint


@numba.njit(cache=True, nogil=True)
def _mark_ended(active, flags, ended):
    """ended[c] for the copies whose episode ended at this observation; True if any did."""
    over = False
    for n in range(active.shape[0]):
        c = active[n]
        if flags[c, 3] or flags[c, 4]:
            ended[c] = True
            over = True
    return over


@numba.njit(cache=True, nogil=True)
def _propose(tables, levels_count, scale, alpha, gamma, penalty, c, stats, flags, ranges,
             prev_state, prev_action, armed, states, pending, rows):
    """Copy c's corners: their states (levels of the float32 ranges the observation carries, and the OR
    of the peers' bits: qlearning.corner_states), and each one's proposal in its state with the copy's
    pending update applied (CornerBatch)."""
    corner_states(ranges[c], scale, levels_count, states)
    for i in range(len(tables)):
        s = states[i]
        q = tables[i]
        pending[i] = armed[i][c] and stats[c, 0] > 0
        for o in range(q.shape[1]):
            rows[i, o] = q[s, o]
        if pending[i] and prev_state[i][c] == s:
            rows[i, prev_action[i][c]] = _tentative(q, s, prev_action[i][c], s, flags[c, 0], flags[c, 1],
                                                    alpha, gamma, penalty)


@numba.njit(cache=True, nogil=True)
def _observe(c, stats, flags, still, tried, last_joint, deadlock):
    """Copy c's intermediate agent: a new episode, or the outcome of its last joint action."""
    if stats[c, 0] == 0 or flags[c, 1]:
        still[c] = 0
        tried[c, :] = False
    else:
        still[c] += 1
        if deadlock:
            tried[c, last_joint[c]] = True


@numba.njit(cache=True, nogil=True)
def _indicate(td, angles, step_rows, step_cols, c, state, stats, flags, learning, prev_x, prev_y, t_learning,
              has_target, target, t_rngs, best):
    """Copy c's training agent (training_agent.batch.indicate_copy, written out here: calling that shared
    function from this loop measured 10% slower, 215-221k against 240-243k steps/s on mouse; test_fused
    checks the two against each other): the direction, NaN when the episode has ended."""
    x, y = state[c, 0], state[c, 1]
    if stats[c, 0] == 0:
        t_learning[c] = learning[c]
        has_target[c] = False
    elif t_learning[c]:
        _td_update(td[1], td[4], td[5], td[6], prev_x[c], prev_y[c], x, y, flags[c, 2], flags[c, 0], td[9],
                   td[10], td[11], td[12], td[13], td[14], has_target[c], target[c, 0], target[c, 1])
    prev_x[c], prev_y[c] = x, y
    if flags[c, 3] or flags[c, 4]:
        return math.nan
    row, col, count = _best_neighbours(td[0], td[2], td[3], td[4], td[5], td[6], td[7], td[8], x, y, best)
    j = best[0] if count == 1 else best[t_rngs[c].integers(0, count)]
    target[c, 0], target[c, 1] = row + step_rows[j], col + step_cols[j]
    has_target[c] = True
    return angles[j]


@numba.njit(cache=True, nogil=True)
def _choose(geometry, rule, c, state, flags, direction, rows, still, tried, last_joint, i_levels, i_rngs,
            best):
    """Copy c's intermediate agent's joint action (intermediate_agent.batch.choose_copy, written out here
    for the same reason as _indicate); 0 when the episode has ended."""
    if flags[c, 3] or flags[c, 4]:
        return 0
    cos_narrow, cos_wide, widen_after, any_after, deadlock = rule
    start = 0
    if deadlock:
        start = 0 if still[c] < widen_after else (1 if still[c] < any_after else 2)
    relative = direction - state[c, 2]
    count, i_levels[c] = _choose_kernel((rows, rows, rows, rows), geometry[0], geometry[1], geometry[2],
                                        geometry[3], geometry[4], geometry[5], tried[c], math.cos(relative),
                                        math.sin(relative), cos_narrow, cos_wide, start, deadlock, best)
    joint = best[0] if count == 1 else best[i_rngs[c].integers(0, count)]
    last_joint[c] = joint
    return joint


fused_steps, fused_steps_parallel = compiled_twice(_fused_steps, "_fused_steps")


def can_fuse(learners, training, intermediate) -> bool:
    """The agents the fused loop runs: the paper's training agent (on a grid of more than one cell), the
    paper's intermediate agent, and four corners of equal parameters with float64 tables."""
    first = learners[0].params
    return (type(training) is TDTrainingAgent and training.v.size > 1
            and type(intermediate) is IntermediateAgent and len(learners) == 4
            and all(learner.params == first for learner in learners)
            and all(learner.q.dtype == np.float64 and learner.q.flags.c_contiguous for learner in learners))


class CopyArrays:
    """What both fused loops keep of each copy in arrays: the world's state and last ranges, the corners'
    last states and actions, the episode's poses and joint pushes; `reset` starts one copy's episode."""

    def __init__(self, copies: int, rays: int, corners: int, max_steps: int):
        n = self.copies = copies
        self.state = np.zeros((n, 3))
        self.stats = np.zeros((n, 3))
        self.flags = np.zeros((n, 5), dtype=np.bool_)
        self.ranges = np.zeros((n, 4, rays))
        self.learning = np.zeros(n, dtype=np.bool_)
        self.prev_state = tuple(np.zeros(n, dtype=np.int64) for _ in range(corners))
        self.prev_action = tuple(np.zeros(n, dtype=np.int64) for _ in range(corners))
        self.armed = tuple(np.zeros(n, dtype=np.bool_) for _ in range(corners))
        self.prev_x, self.prev_y = np.zeros(n), np.zeros(n)
        self.last_joint = np.zeros(n, dtype=np.int64)
        self.poses = np.zeros((n, max_steps + 1, 3))
        self.actions = np.zeros((n, max_steps + 1), dtype=np.int64)
        self.ended = np.zeros(n, dtype=np.bool_)

    def reset(self, c: int, start: tuple[float, float, float], ranges: np.ndarray, learning: bool) -> None:
        """Copy c at step 0 of an episode: the start pose and its ranges."""
        self.state[c] = start
        self.stats[c] = 0.0
        self.flags[c] = False
        self.ranges[c] = ranges
        self.learning[c] = learning
        self.poses[c, 0] = start
        self.ended[c] = False


class FusedLoop(CopyArrays):
    """The state of `copies` copies of the world and of the agents' per-copy memory, in arrays, and the
    fused kernel over them. The tables are the agents' own arrays (shared, learned in place); each copy's
    tie-breaking generators are its agents' own (their state advances here).

    training: one TDTrainingAgent per copy sharing its tables (TrainingBatch.agents); intermediate: one
    IntermediateAgent per copy; learners: the four CornerLearners."""

    def __init__(self, vec_world: tuple, vec_motion: tuple, learners, trainings, intermediates, copies: int,
                 max_steps: int):
        super().__init__(copies, vec_world[9].shape[1], len(learners), max_steps)
        p = learners[0].params
        first, agent = trainings[0], intermediates[0]
        tp, ip = first.params, agent.params
        self._static = (vec_world, vec_motion, tuple(learner.q for learner in learners),
                        np.ascontiguousarray(agent.corner_actions, dtype=np.int64), int(p.sensor_levels),
                        (p.sensor_levels - 1) / p.sensor_range, p.alpha,
                        p.gamma, p.penalty,
                        (first._padded, first.v, first._dr, first._dc, *first._frame, tp.alpha, tp.gamma,  # noqa: SLF001
                         tp.goal_reward, tp.blocked_penalty, tp.blocked_target_update,
                         tp.blocked_target_reward),
                        ANGLES, STEP_ROWS, STEP_COLS,
                        (_ROWS, agent._actions, agent._ux, agent._uy, agent.translates, agent.moves),  # noqa: SLF001
                        (math.cos(ip.sector) - 1e-9, math.cos(ip.wide_sector) - 1e-9, int(ip.widen_after),
                         int(ip.any_after), bool(ip.deadlock_rule)))
        n = copies
        self.t_learning = np.zeros(n, dtype=np.bool_)
        self.has_target = np.zeros(n, dtype=np.bool_)
        self.target = np.zeros((n, 2), dtype=np.int64)
        self.still = np.zeros(n, dtype=np.int64)
        self.tried = np.zeros((n, len(agent.moves)), dtype=np.bool_)
        self.levels = np.zeros(n, dtype=np.int64)
        if len(trainings) != len(intermediates):
            raise ValueError(f"{len(trainings)} training agents for {len(intermediates)} intermediate agents")
        self.t_rngs = typed_list(training.rng for training in trainings)
        self.i_rngs = typed_list(intermediate.rng for intermediate in intermediates)

    def advance(self, active: np.ndarray, limit: int = 1 << 62) -> np.ndarray:
        """Steps of the copies in `active` (sorted) until some episode ends; the copies whose episode
        ended."""
        active = np.ascontiguousarray(active, dtype=np.int64)
        kernel = kernel_for(len(active), fused_steps, fused_steps_parallel)
        kernel(*self._static, active, self.state, self.stats, self.flags,
               self.ranges, self.learning, self.prev_state, self.prev_action, self.armed, self.prev_x,
               self.prev_y, self.t_learning, self.has_target, self.target, self.t_rngs, self.still,
               self.tried, self.last_joint, self.levels, self.i_rngs, self.poses, self.actions, self.ended,
               limit)
        return active[self.ended[active]]
