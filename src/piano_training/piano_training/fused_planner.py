"""The planner training agent and the heading intermediate agent in the fused compiled loop: `piano train
--training-agent planner --intermediate-agent heading` without Python per step.

The same loop as piano_training.fused (read its docstring: the corners and the simulator are its code),
with the planner (training_agent.shortest: update, then the indicated direction with its seeded
tie-break) and the heading agent (intermediate_agent.heading_kernels: observe, set_pose, choose) in the
places of the paper's training and intermediate agents. A step of every copy in `active`, in BatchRun's
order (fused_steps):
  1. per copy: the corners' states and proposals;
  2. per copy, in copy order (they learn into shared tables): the planner learns from the step that led
     here (unless frozen without working memory), replans when another copy found the goal
     (TrainingBatch._notice_goal, with N copies) and indicates; the heading agent observes the outcome
     of its last joint action and takes the pose (its crossings are float sums: copy order);
  3. per copy: the heading agent's choice (a frozen copy reads the crossing headings from
     HeadingTables.targets, computed when its episode starts: the crossings do not change while frozen,
     and BatchRun evaluates when every copy has trained);
  4. the corners' updates, copy by copy; the simulator's step of each copy whose episode goes on.
With numba's threads asked for (piano_contract.parallel), fused_steps_pipelined gives the same results
on two threads: the planner, copy by copy, is most of a step, and the rest follows it copy by copy on the
other thread instead of waiting for the whole batch (its docstring).
The kernels work on the agents' own arrays (the planner's work and state buffers, working failures,
change logs and shared plan, the heading agent's state vectors, tried mask and tabu memory) and draw from
their own generators, so the agents are left as the step-by-step loops leave them, and the results are
the same (test_fused_planner.py). An episode's start (the agents' begin_episode) runs in Python.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numba
import numpy as np

from intermediate_agent import heading_kernels as hk
from intermediate_agent.heading import HeadingIntermediateAgent
from intermediate_agent.selector import _ROWS
from piano_contract.parallel import compare_swap, kernel_for, load_acquire, store_release
from piano_contract.typed_lists import set_item, typed_list
from piano_sim.vec_env import kernel_args
from training_agent import shortest as sp
from training_agent.planner import PlannerTrainingAgent

from .fused import CopyArrays, _learn, _mark_ended, _propose, _step
from .results import EpisodeResult


@numba.njit(cache=True, nogil=True)
def _serial_steps(world, motion, corners, planner, heading, active, state, stats, flags, ranges, learning,
                  prev_state, prev_action, armed, prev_x, prev_y, last_joint, poses, actions, ended, limit,
                  problem):
    """Steps of every copy in `active` (sorted) until an episode ends (ended[c] set) or `limit` steps, in
    BatchRun's order; returns the steps made. problem[0]: heading_kernels' status of the heading agent's
    observations (not OK: the steps stopped there). corners, planner, heading: FusedPlannerLoop's tuples."""
    tables, corner_actions, levels_count, scale, alpha, gamma, penalty = corners
    m = active.shape[0]
    states, pending, rows, directions, joints, best, scratch, masks, sort_keys, _ = _buffers(
        m, len(tables), corner_actions.shape[0], flags)
    for made in range(limit):
        for n in range(m):  # the corners' proposals
            _propose(tables, levels_count, scale, alpha, gamma, penalty, active[n], stats, flags,
                     ranges, prev_state, prev_action, armed, states[n], pending[n], rows[n])
        for n in range(m):  # the agents that learn into shared tables, copy by copy
            directions[n] = _indicate(planner, active[n], state, stats, flags, learning, prev_x, prev_y)
            problem[0] = _observe(heading, active[n], state, stats, flags, learning, last_joint)
            if problem[0] != hk.OK:
                return made
        for n in range(m):
            joints[n] = _choose(heading, active[n], state, flags, learning, directions[n], rows[n],
                                last_joint, scratch[n], masks[n], best[n], sort_keys[n])
        _learn(tables, corner_actions, alpha, gamma, penalty, active, states, pending, joints, flags,
               learning, prev_state, prev_action, armed)
        over = _mark_ended(active, flags, ended)
        for n in range(m):
            _step(world, motion, active[n], joints[n], state, stats, flags, ranges, poses, actions, ended)
        if over:
            return made + 1
    return limit


@numba.njit(cache=True, nogil=True)
def fused_steps(world, motion, corners, planner, heading, active, state, stats, flags, ranges, learning,
                prev_state, prev_action, armed, prev_x, prev_y, last_joint, poses, actions, ended, limit):
    """_serial_steps, raising the heading agent's problem."""
    problem = np.zeros(1, dtype=np.int64)
    made = _serial_steps(world, motion, corners, planner, heading, active, state, stats, flags, ranges,
                         learning, prev_state, prev_action, armed, prev_x, prev_y, last_joint, poses, actions,
                         ended, limit, problem)
    _raise(problem[0])
    return made


# Two tasks on two threads (fused_steps_pipelined). The control words: the last step whose end the
# world task decided (DECIDED, steps counted from 1), the step after which both stop (STOP), the heading
# agent's problem, the tasks that arrived, how they run (MODE), the steps made.
DECIDED, STOP, PROBLEM, ARRIVED, MODE, MADE = range(6)
TOGETHER, ALONE, IDLE = 1, 2, 3
PATIENCE = 1 << 22  # spins a task waits for the other to start (milliseconds); then it runs every step


@numba.njit(cache=True, nogil=True)
def fused_steps_pipelined(world, motion, corners, planner, heading, active, state, stats, flags, ranges,
                          learning, prev_state, prev_action, armed, prev_x, prev_y, last_joint, poses,
                          actions, ended, limit):
    """fused_steps on two threads, with its results. The planner is most of a step and runs copy by copy
    (shared tables), so instead of waiting for it, the rest of the step follows it copy by copy on the
    other thread: task 0 indicates for copy n as soon as copy n has stepped; task 1 learns the corners
    (one step late: nothing reads their tables between), proposes and observes for every copy, then
    chooses and steps copy n as soon as its direction is there. They hand over through per-copy step
    counts (atomic loads and stores, piano_contract.parallel). If the tasks do not run at once (numba's
    threads busy or fewer than two), the first runs every step alone."""
    tables, corner_actions, levels_count, scale, alpha, gamma, penalty = corners
    geometry, rule, tabu, store, hs, hf, tried, keys, h_masks, slots, rngs = heading
    m = active.shape[0]
    states, pending, rows, directions, joints, best, scratch, masks, sort_keys, seen = _buffers(
        m, len(tables), corner_actions.shape[0], flags)
    planned = np.zeros(m, dtype=np.int64)  # steps whose direction copy n has
    stepped = np.zeros(m, dtype=np.int64)  # steps copy n made
    control = np.zeros(6, dtype=np.int64)
    control[STOP] = -1
    _two_tasks(world, motion, tables, corner_actions, levels_count, scale, alpha, gamma, penalty, planner,
               geometry, rule, tabu, store, hs, hf, tried, keys, h_masks, slots, rngs, active, state, stats,
               flags, ranges, learning, prev_state, prev_action, armed, prev_x, prev_y, last_joint, poses,
               actions, ended, limit, states, pending, rows, directions, joints, best, scratch, masks,
               sort_keys, seen, planned, stepped, control)
    _raise(control[PROBLEM])
    return control[MADE]


@numba.njit(cache=True, nogil=True, parallel=True)
def _two_tasks(world, motion, tables, corner_actions, levels_count, scale, alpha, gamma, penalty, planner,
               geometry, rule, tabu, store, hs, hf, tried, keys, h_masks, slots, rngs, active, state, stats,
               flags, ranges, learning, prev_state, prev_action, armed, prev_x, prev_y, last_joint, poses,
               actions, ended, limit, states, pending, rows, directions, joints, best, scratch, masks,
               sort_keys, seen, planned, stepped, control):
    # (numba's parallel loops take no nested tuples: the parts of the corners' and heading agent's)
    for task in numba.prange(2):
        mode = _meet(control)
        if mode == ALONE:
            problem = np.zeros(1, dtype=np.int64)
            corners = (tables, corner_actions, levels_count, scale, alpha, gamma, penalty)
            heading = (geometry, rule, tabu, store, hs, hf, tried, keys, h_masks, slots, rngs)
            control[MADE] = _serial_steps(world, motion, corners, planner, heading, active, state, stats,
                                          flags, ranges, learning, prev_state, prev_action, armed, prev_x,
                                          prev_y, last_joint, poses, actions, ended, limit, problem)
            control[PROBLEM] = problem[0]
        elif mode == TOGETHER and task == 0:
            _planner_task(planner, active, state, stats, flags, learning, prev_x, prev_y, directions, planned,
                          stepped, control, limit)
        elif mode == TOGETHER:
            heading = (geometry, rule, tabu, store, hs, hf, tried, keys, h_masks, slots, rngs)
            _world_task(world, motion, tables, corner_actions, levels_count, scale, alpha, gamma, penalty,
                        heading, active, state, stats, flags, ranges, learning, prev_state, prev_action,
                        armed, last_joint, poses, actions, ended, limit, states, pending, rows, directions,
                        joints, best, scratch, masks, sort_keys, seen, planned, stepped, control)


@numba.njit(cache=True, nogil=True)
def _meet(control):
    """TOGETHER when both tasks run at once; else ALONE for the first (after PATIENCE spins) and IDLE
    for the one that starts after it."""
    while True:
        arrived = load_acquire(control, ARRIVED)
        if compare_swap(control, ARRIVED, arrived, arrived + 1):
            break
    spins = 0
    while load_acquire(control, ARRIVED) < 2 and spins < PATIENCE:
        spins += 1
    if load_acquire(control, ARRIVED) >= 2:
        compare_swap(control, MODE, 0, TOGETHER)
    elif compare_swap(control, MODE, 0, ALONE):
        return ALONE
    return TOGETHER if load_acquire(control, MODE) == TOGETHER else IDLE


@numba.njit(cache=True, nogil=True)
def _planner_task(planner, active, state, stats, flags, learning, prev_x, prev_y, directions, planned,
                  stepped, control, limit):
    """Task 0: each copy's planner, in copy order, once the copy has made the step before."""
    for made in range(limit):
        for n in range(active.shape[0]):
            while load_acquire(stepped, n) < made:
                if load_acquire(control, PROBLEM) != hk.OK:
                    return
            directions[n] = _indicate(planner, active[n], state, stats, flags, learning, prev_x, prev_y)
            store_release(planned, n, made + 1)
        while load_acquire(control, DECIDED) < made + 1:
            if load_acquire(control, PROBLEM) != hk.OK:
                return
        if load_acquire(control, STOP) == made + 1:
            return


@numba.njit(cache=True, nogil=True)
def _world_task(world, motion, tables, corner_actions, levels_count, scale, alpha, gamma, penalty, heading,
                active, state, stats, flags, ranges, learning, prev_state, prev_action, armed, last_joint,
                poses, actions, ended, limit, states, pending, rows, directions, joints, best, scratch, masks,
                sort_keys, seen, planned, stepped, control):
    """Task 1: the corners' updates of the step before, every copy's proposals and heading observation,
    whether this step is the last; then each copy's choice and step once its direction is there."""
    m = active.shape[0]
    for made in range(limit):
        if made > 0:
            _learn(tables, corner_actions, alpha, gamma, penalty, active, states, pending, joints, seen,
                   learning, prev_state, prev_action, armed)
        for n in range(m):
            _propose(tables, levels_count, scale, alpha, gamma, penalty, active[n], stats, flags, ranges,
                     prev_state, prev_action, armed, states[n], pending[n], rows[n])
            problem = _observe(heading, active[n], state, stats, flags, learning, last_joint)
            if problem != hk.OK:
                control[MADE] = made
                store_release(control, PROBLEM, problem)
                return
        last = _mark_ended(active, flags, ended) or made + 1 == limit
        if last:
            control[STOP] = made + 1
        store_release(control, DECIDED, made + 1)
        for n in range(m):
            while load_acquire(planned, n) < made + 1:
                pass
            c = active[n]
            joints[n] = _choose(heading, c, state, flags, learning, directions[n], rows[n], last_joint,
                                scratch[n], masks[n], best[n], sort_keys[n])
            seen[c] = flags[c]
            _step(world, motion, c, joints[n], state, stats, flags, ranges, poses, actions, ended)
            store_release(stepped, n, made + 1)
        if last:
            _learn(tables, corner_actions, alpha, gamma, penalty, active, states, pending, joints, seen,
                   learning, prev_state, prev_action, armed)
            control[MADE] = made + 1
            return


@numba.njit(cache=True, nogil=True)
def _buffers(m, n_corners, n_actions, flags):
    """A step's working arrays for m copies: the corners' states, pending updates and proposal rows, the
    directions, joint actions and the choice's scratch, and the flags the corners learn from."""
    return (np.empty((m, n_corners), dtype=np.int64), np.empty((m, n_corners), dtype=np.bool_),
            np.empty((m, n_corners, 4)), np.empty(m), np.zeros(m, dtype=np.int64),
            np.empty((m, n_actions), dtype=np.int64), np.empty((m, n_actions), dtype=np.bool_),
            np.empty((m, n_actions), dtype=np.bool_), np.empty((m, n_actions, 3)), np.empty_like(flags))


@numba.njit(cache=True, nogil=True)
def _raise(problem):
    if problem == hk.FULL:
        raise RuntimeError("heading intermediate agent: the tabu memory is full")
    if problem == hk.OUTSIDE:
        raise RuntimeError("heading intermediate agent: a pose outside the world's cells")


@numba.njit(cache=True, nogil=True)
def _indicate(planner, c, state, stats, flags, learning, prev_x, prev_y):
    """Copy c's planner (TrainingBatch.step): learn from the last step, then the direction; NaN when the
    episode has ended."""
    visited, block_visited, goal, failures, known, params, eval_memory, notice, goal_known, work, pstate, \
        working, rngs, logs, shared_work, shared_state = planner
    x, y = state[c, 0], state[c, 1]
    if stats[c, 0] > 0 and (learning[c] or eval_memory):
        sp.update(prev_x[c], prev_y[c], x, y, flags[c, 2], flags[c, 0], flags[c, 1], learning[c], visited,
                  block_visited, goal, failures, working[c], known, pstate[c], params, logs[c])
    prev_x[c], prev_y[c] = x, y
    if flags[c, 3] or flags[c, 4]:
        return math.nan
    if notice and not goal_known[c] and sp.any_true(goal):  # another copy found the goal: replan
        goal_known[c] = True
        pstate[c][sp.STALE] = 1
    return sp.indicate(x, y, learning[c], visited, block_visited, goal, working[c], work[c], pstate[c],
                       params, rngs[c], logs[c], shared_work[c], shared_state[c])


@numba.njit(cache=True, nogil=True)
def _observe(heading, c, state, stats, flags, learning, last_joint):
    """Copy c's heading agent (IntermediateBatch.observe): the outcome of its last joint action, the pose.
    Returns heading_kernels' OK or the problem (FULL, OUTSIDE): numba's parallel loops drop an exception
    raised in them."""
    geometry, rule, tabu, store, hs, hf, tried, keys, masks, slots, rngs = heading
    pose_bin, heading_bin, size, while_learning, _ = tabu
    origin, stats_table, crossed, hard, tried_hard, _ = store
    if stats[c, 0] > 0:
        if hk.observe(last_joint[c], flags[c, 1], learning[c], while_learning, rule[4], hs[c], tried[c],
                      origin, hard, tried_hard, keys[c], masks[c], slots[c]) != hk.OK:
            return hk.FULL
    if not (flags[c, 3] or flags[c, 4]):
        if hk.set_pose(state[c, 0], state[c, 1], state[c, 2], learning[c], hs[c], hf[c], pose_bin,
                       heading_bin, size, origin, stats_table, crossed) != hk.OK:
            return hk.OUTSIDE
    return hk.OK


@numba.njit(cache=True, nogil=True)
def _choose(heading, c, state, flags, learning, direction, rows, last_joint, scratch, mask, best, sort_keys):
    """Copy c's heading agent's joint action; 0 when the episode has ended."""
    if flags[c, 3] or flags[c, 4]:
        return 0
    geometry, rule, tabu, store, hs, hf, tried, keys, masks, slots, rngs = heading
    while_learning = tabu[3]
    origin, targets = store[0], store[5]
    h = hs[c]
    target = math.nan
    if not learning[c]:
        target = targets[h[hk.COL] - origin[0], h[hk.ROW] - origin[1], hk.move_of(direction)]
    joint = hk.choose((rows, rows, rows, rows), _ROWS, direction, state[c, 2], target, learning[c],
                      while_learning, h, tried[c], scratch, mask, keys[c], masks[c], slots[c], geometry, rule,
                      best, sort_keys, rngs[c])
    last_joint[c] = joint
    return joint


def can_fuse(learners, training, intermediate) -> bool:
    """The agents this loop runs: the planner with the heading agent, and four corners of equal parameters
    with float64 tables."""
    first = learners[0].params
    return (type(training) is PlannerTrainingAgent and type(intermediate) is HeadingIntermediateAgent
            and len(learners) == 4 and all(learner.params == first for learner in learners)
            and all(learner.q.dtype == np.float64 and learner.q.flags.c_contiguous for learner in learners))


class FusedPlannerLoop(CopyArrays):
    """piano_training.fused.FusedLoop for the planner and the heading agent: the copies' state in arrays,
    the agents' own (shared tables, per-copy buffers, generators) in typed lists.

    trainings: one PlannerTrainingAgent per copy sharing its tables (TrainingBatch.agents); intermediates:
    one HeadingIntermediateAgent per copy sharing its HeadingTables; notice: TrainingBatch's rule that a
    copy replans once another copy found the goal (N copies; InProcessRun's one agent has no such rule)."""

    def __init__(self, vec_world: tuple, vec_motion: tuple, learners, trainings, intermediates, copies: int,
                 max_steps: int, *, notice: bool = True,
                 extent: tuple[float, float, float, float] | None = None):
        super().__init__(copies, vec_world[9].shape[1], len(learners), max_steps)
        p = learners[0].params
        self.trainings, self.intermediates = list(trainings), list(intermediates)
        first, agent = self.trainings[0], self.intermediates[0]
        n = copies
        self._world, self._motion = vec_world, vec_motion
        self._corners = (tuple(learner.q for learner in learners),
                         np.ascontiguousarray(agent.corner_actions, dtype=np.int64), int(p.sensor_levels),
                         (p.sensor_levels - 1) / p.sensor_range, p.alpha,
                         p.gamma, p.penalty)
        self.goal_known = np.zeros(n, dtype=np.bool_)
        self._p_work = typed_list(t._work for t in self.trainings)  # noqa: SLF001
        self._p_state = typed_list(t._state for t in self.trainings)  # noqa: SLF001
        self._p_working = typed_list(t._failures for t in self.trainings)  # noqa: SLF001
        self._p_rngs = typed_list(t.rng for t in self.trainings)
        self._p_logs = typed_list(t._log for t in self.trainings)  # noqa: SLF001 - the tables' change logs
        self._p_shared = (typed_list(t._shared[0] for t in self.trainings),  # noqa: SLF001 - the shared plan
                          typed_list(t._shared[1] for t in self.trainings))  # noqa: SLF001
        self._notice = notice
        # The world's cells for the heading agent's tables (its poses stay inside the map).
        ox, oy, width, height = extent if extent is not None else _map_extent(first)
        size = agent.params.heading_cell
        agent.store.cover(math.floor(ox / size) - 1, math.floor(oy / size) - 1,
                          math.floor((ox + width) / size) + 1, math.floor((oy + height) / size) + 1)
        for a in self.intermediates:
            if len(a._keys) < max_steps + 1:  # noqa: SLF001 - at most one new binned pose a step
                a._reserve(max_steps + 1)  # noqa: SLF001
        self._i_hs = typed_list(a._hs for a in self.intermediates)  # noqa: SLF001
        self._i_hf = typed_list(a._hf for a in self.intermediates)  # noqa: SLF001
        self._i_tried = typed_list(a.tried for a in self.intermediates)
        self._i_keys = typed_list(a._keys for a in self.intermediates)  # noqa: SLF001
        self._i_masks = typed_list(a._masks for a in self.intermediates)  # noqa: SLF001
        self._i_slots = typed_list(a._slots for a in self.intermediates)  # noqa: SLF001
        self._i_rngs = typed_list(a.rng for a in self.intermediates)

    def reset(self, c: int, start: tuple[float, float, float], ranges: np.ndarray, learning: bool) -> None:
        """Copy c at step 0 of an episode: the start pose and its ranges; its agents begin the episode."""
        super().reset(c, start, ranges, learning)
        training, intermediate = self.trainings[c], self.intermediates[c]
        training.learning = intermediate.learning = learning
        training.begin_episode()
        intermediate.begin_episode()
        set_item(self._p_working, c, training._failures)  # noqa: SLF001 - this episode's (a copy when frozen)
        if not learning:
            intermediate.store.refresh_targets(intermediate.params.min_concentration)

    def _planner(self) -> tuple:
        t = self.trainings[0]
        return (t.visited, t.block_visited, t.goal, t.failures, t.known, t._params,  # noqa: SLF001
                bool(t.planner.eval_memory), self._notice, self.goal_known, self._p_work, self._p_state,
                self._p_working, self._p_rngs, self._p_logs, *self._p_shared)

    def _heading(self) -> tuple:
        a = self.intermediates[0]
        s = a.store
        if getattr(self, "_geometry", None) is None:
            # numba's parallel loops take no read-only arrays inside tuples: writable copies
            self._geometry = tuple(np.array(x) if isinstance(x, np.ndarray) else x
                                   for x in a._geometry)  # noqa: SLF001
        bins = (float(a.pose_bin), float(a.heading_bin), float(a.params.heading_cell), bool(a.while_learning),
                float(a.params.min_concentration))
        return (self._geometry, a._rule, bins,  # noqa: SLF001
                (s.origin, s.stats, s.crossed, s.hard, s.tried_hard, s.targets), self._i_hs, self._i_hf,
                self._i_tried, self._i_keys, self._i_masks, self._i_slots, self._i_rngs)

    def advance(self, active: np.ndarray, limit: int = 1 << 62) -> np.ndarray:
        """Steps of the copies in `active` (sorted) until some episode ends; the copies whose episode
        ended."""
        active = np.ascontiguousarray(active, dtype=np.int64)
        frozen = ~self.learning[active]
        if frozen.any() and not frozen.all():  # a frozen copy reads crossings that learning copies change
            raise NotImplementedError("the fused loop runs frozen copies only when no copy learns")
        kernel = kernel_for(len(active), fused_steps, fused_steps_pipelined)
        kernel(self._world, self._motion, self._corners, self._planner(), self._heading(), active,
               self.state, self.stats, self.flags, self.ranges, self.learning, self.prev_state,
               self.prev_action, self.armed, self.prev_x, self.prev_y, self.last_joint, self.poses,
               self.actions, self.ended, limit)
        return active[self.ended[active]]


def _map_extent(training: PlannerTrainingAgent) -> tuple[float, float, float, float]:
    """The world's extent as the planner's grid covers it (origin x, y, width, height)."""
    g = training.grid
    return g.origin_x, g.origin_y, g.cols * g.cell_size, g.rows * g.cell_size


def run_episode(run, episode: int, learning: bool, keep_path: bool,
                on_step: Callable[[int, int, tuple[float, float, float], int], None] | None):
    """InProcessRun.run_episode in the fused loop: one copy, the agents' own tables and generators."""
    env, training = run.env, run.agents.training
    started = time.perf_counter()
    obs, _ = env.reset(seed=run.config.seed + episode)
    loop = _loop_of(run)
    loop.reset(0, (obs.x, obs.y, obs.theta), obs.ranges, learning)
    loop.advance(np.zeros(1, dtype=np.int64))
    steps, collisions, path_length = int(loop.stats[0, 0]), int(loop.stats[0, 1]), float(loop.stats[0, 2])
    poses, actions = loop.poses[0, :steps + 1], loop.actions[0, 1:steps + 1]
    # The objects are left as the step-by-step loop leaves them.
    env.x, env.y, env.theta = (float(v) for v in loop.state[0])
    reached = bool(loop.flags[0, 2])
    env.stats.steps, env.stats.collisions, env.stats.path_length = steps, collisions, path_length
    env.stats.reached = reached
    training.end_episode(reached)
    if on_step is not None:
        for k, (pose, joint) in enumerate(zip(poses[1:].tolist(), actions.tolist(), strict=True), start=1):
            on_step(episode, k, tuple(pose), joint)
    run.total_steps += steps
    return EpisodeResult("train" if learning else "eval", episode, steps, collisions, reached, path_length,
                         time.perf_counter() - started, poses.copy() if keep_path else None,
                         actions.copy() if keep_path else None)


def _loop_of(run) -> FusedPlannerLoop:
    """The run's one-copy loop over its agents as they are now (rebuilt when one was replaced), kept where
    InProcessRun keeps its fused loop (left out of its copies and pickles)."""
    agents = run.agents
    training, intermediate = agents.training, agents.intermediate

    def key() -> tuple:
        return ("planner", *(id(learner.q) for learner in agents.learners), id(training), id(intermediate),
                id(training.rng), id(intermediate.rng),
                *(id(getattr(training, name)) for name in ("visited", "block_visited", "goal", "failures",
                                                           "known", "_work", "_state", "_log",
                                                           "_shared")),
                *(id(getattr(intermediate, name)) for name in ("store", "_hs", "_hf", "tried", "_keys",
                                                               "_masks", "_slots")))

    if run._fused is None or run._fused[0] != key():  # noqa: SLF001
        loop = FusedPlannerLoop(*kernel_args(run.env), agents.learners, [training], [intermediate], 1,
                                run.config.max_steps, notice=False)
        run._fused = (key(), loop)  # noqa: SLF001 - after the loop made room in the agent's memory
    return run._fused[1]  # noqa: SLF001
