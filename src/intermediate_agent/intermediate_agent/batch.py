"""The intermediate agent over a batch of N copies of the world.

Each copy has its own episode state (steps without motion, the joint actions tried, the tabu memory,
its tie-breaking generator); what an agent learns across episodes (mode `heading`: the crossings and
the hard moves) is shared by every copy. Copy 0 is exactly the single agent of a run with one copy.
The intermediate node and the in-process trainer call, for each observation, `observe` and then
`choose`, copy by copy in the same order.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from piano_contract.typed_lists import typed_list

from .params import IntermediateParams
from .registry import make_intermediate_agent
from .selector import _ROWS, _choose_kernel


@numba.njit(cache=True, nogil=True)
def observe_copies(copies, step, moved, learning, deadlock, still, tried, last_joint, agent_learning):
    """IntermediateAgent.begin_episode / observe of every copy (the paper's agent)."""
    for n in range(copies.shape[0]):
        c = copies[n]
        if step[n] == 0:
            agent_learning[c] = learning[n]
            still[c] = 0
            tried[c, :] = False
        elif moved[n]:
            still[c] = 0
            tried[c, :] = False
        else:
            still[c] += 1
            if deadlock:
                tried[c, last_joint[c]] = True


@numba.njit(cache=True, nogil=True)
def choose_copy(rows, actions, ux, uy, translates, moves, c, proposals, direction, theta, still, tried,
                cos_narrow, cos_wide, widen_after, any_after, deadlock, levels, last_joint, rng, best):
    """IntermediateAgent.choose of copy c, whose episode goes on (proposals (4 corners, 4 actions)): the
    joint action, a tie drawn from the copy's own generator as choose() draws it (numba's
    Generator.integers is numpy's stream), remembered as the copy's last; 0 when none is allowed."""
    start = 0
    if deadlock:
        start = 0 if still[c] < widen_after else (1 if still[c] < any_after else 2)
    relative = direction - theta
    count, levels[c] = _choose_kernel((proposals, proposals, proposals, proposals), rows, actions, ux, uy,
                                      translates, moves, tried[c], math.cos(relative), math.sin(relative),
                                      cos_narrow, cos_wide, start, deadlock, best)
    if count == 0:
        return 0
    joint = best[0] if count == 1 else best[rng.integers(0, count)]
    last_joint[c] = joint
    return joint


@numba.njit(cache=True, nogil=True)
def choose_copies(proposals, rows, actions, ux, uy, translates, moves, copies, direction, theta, final,
                  still, tried, cos_narrow, cos_wide, widen_after, any_after, deadlock, levels, last_joint,
                  rngs, best, joints):
    """choose_copy of every copy whose episode goes on, into joints (N,); 0 for the others."""
    for n in range(copies.shape[0]):
        joints[n] = 0 if final[n] else choose_copy(rows, actions, ux, uy, translates, moves, copies[n],
                                                   proposals[n], direction[n], theta[n], still, tried,
                                                   cos_narrow, cos_wide, widen_after, any_after, deadlock,
                                                   levels, last_joint, rngs[copies[n]], best)


@numba.njit(cache=True, nogil=True)
def _gather(present, bits, clears, nears, near_out, rows_out):
    """The corners' proposals of N copies -> near_out (N, 4) the bits told and rows_out (N, 4, 4) each
    corner's Q-values in its state, picked by the OR of its peers' bits (a silent corner: bit 0, zeros)."""
    for k in range(near_out.shape[0]):
        told = 0
        for i in range(4):
            near_out[k, i] = present[i] and bits[i][k]
            told += near_out[k, i]
        for i in range(4):
            if not present[i]:
                rows_out[k, i, :] = 0.0
                continue
            row = nears[i][k] if told - near_out[k, i] > 0 else clears[i][k]
            for a in range(4):
                rows_out[k, i, a] = row[a]


@numba.njit(cache=True, nogil=True)
def decide_copies(copies, step, moved, learning, theta, final, direction, present, bits, clears, nears,
                  rows, actions, ux, uy, translates, moves, cos_narrow, cos_wide, widen_after, any_after,
                  deadlock, still, tried, levels, last_joint, agent_learning, rngs, best, corner_actions,
                  near_out, rows_out, joints, pushes):
    """The paper's agent on one observation of N copies, as IntermediateBatch.observe, proposal_rows,
    choose and pushes do it one after the other: the outcome of the last joint action, the corners' rows,
    the joint actions and each corner's push (0 where the episode ended)."""
    observe_copies(copies, step, moved, learning, deadlock, still, tried, last_joint, agent_learning)
    _gather(present, bits, clears, nears, near_out, rows_out)
    choose_copies(rows_out, rows, actions, ux, uy, translates, moves, copies, direction, theta, final, still,
                  tried, cos_narrow, cos_wide, widen_after, any_after, deadlock, levels, last_joint, rngs,
                  best, joints)
    for n in range(copies.shape[0]):
        for i in range(4):
            pushes[n, i] = 0 if final[n] else corner_actions[joints[n], i]


def _proposal_args(n: int, proposals) -> tuple:
    """(present, bits, clears, nears) as _gather takes them: tuples of one type each, zeros for a silent
    corner. The Q-values as the corners give them (float64 (N, 4), C order: the decoder's and CornerBatch's)
    are passed as they are: converting each costs more than the step's kernel at small batches."""
    present = tuple(p is not None for p in proposals)
    if not all(present):
        dummy = (np.zeros(n, dtype=np.bool_), np.zeros((n, 4)), np.zeros((n, 4)))
        proposals = [dummy if p is None else (np.asarray(p[0], dtype=np.bool_), p[1], p[2])
                     for p in proposals]
    bits, clears, nears = zip(*proposals, strict=True)
    if not bits[0].dtype == bits[1].dtype == bits[2].dtype == bits[3].dtype:
        bits = tuple(np.asarray(b, dtype=np.bool_) for b in bits)
    if not all(type(q) is np.ndarray and q.dtype == np.float64 and q.flags.c_contiguous
               for q in (*clears, *nears)):
        clears = tuple(np.ascontiguousarray(c, dtype=np.float64) for c in clears)
        nears = tuple(np.ascontiguousarray(q, dtype=np.float64) for q in nears)
    return present, bits, clears, nears


def proposal_rows(n: int, proposals) -> tuple[np.ndarray, np.ndarray]:
    """Per corner (its bits (N,), Q-values with the peers' bit 0 and 1, each (N, 4)), None for a silent
    one -> (the bits told (N, 4) bool, each corner's row (N, 4, 4)): what the intermediate agent chooses
    from (a corner's state is its levels and the OR of its peers' bits)."""
    near, rows = np.empty((n, 4), dtype=np.bool_), np.empty((n, 4, 4))
    _gather(*_proposal_args(n, proposals), near, rows)
    return near, rows


class IntermediateBatch:
    def __init__(self, mode: str, table, params: IntermediateParams = IntermediateParams(), seed: int = 0,
                 copies: int = 1, *, warm_up: bool = True):
        """table: piano_sim's JointActionTable. warm_up: compile the agent's kernels now (_warm_up)."""
        if copies < 1:
            raise ValueError(f"copies must be at least 1, got {copies}")
        self.agents = [make_intermediate_agent(mode, table, params, seed) for _ in range(copies)]
        first = self.agents[0]
        for c, agent in enumerate(self.agents[1:], start=1):
            agent.rng = np.random.default_rng([seed, 2, c])  # copy 0 keeps the single agent's stream
            if mode == "heading":  # what it learns is the batch's
                agent.crossings, agent.hard = first.crossings, first.hard
        self.corner_actions = np.asarray(table.corner_actions, dtype=np.int64)
        self.last_joint = np.zeros(copies, dtype=np.int64)
        # The paper's agent (no memory beyond the deadlock rule) chooses for every copy in one compiled
        # loop; the others, which keep more per copy, take their own methods.
        self.compiled = mode == "paper"
        if self.compiled:
            p = first.params
            self.still = np.zeros(copies, dtype=np.int64)
            self.tried = np.zeros((copies, len(first.moves)), dtype=np.bool_)
            self.levels = np.zeros(copies, dtype=np.int64)
            self._learning = np.zeros(copies, dtype=np.bool_)
            self._geometry = (_ROWS, first._actions, first._ux, first._uy, first.translates, first.moves)  # noqa: SLF001
            self._rule = (math.cos(p.sector) - 1e-9, math.cos(p.wide_sector) - 1e-9, p.widen_after,
                          p.any_after,
                          p.deadlock_rule)
            # each copy's own generator (the agents'), drawn from in the kernel
            self._rngs = typed_list(agent.rng for agent in self.agents)
            self._best = np.empty(len(self.corner_actions), dtype=np.int64)
        if warm_up and mode in WARMED:
            _warm_up(mode, table, params)

    @property
    def agent(self):
        return self.agents[0]

    def observe(self, copy, step, moved, x, y, theta, final, learning) -> None:
        """An observation: start the copies' episodes at step 0, else learn the outcome of the last
        joint action; then, unless the episode ended, the pose of this step."""
        if self.compiled:
            b = np.bool_
            observe_copies(np.asarray(copy, dtype=np.int64), np.asarray(step, dtype=np.int64),
                           np.asarray(moved, dtype=b), np.asarray(learning,
                                                                  dtype=b), self._rule[4], self.still,
                           self.tried, self.last_joint, self._learning)
            return
        for n, c in enumerate(np.asarray(copy).tolist()):
            agent = self.agents[c]
            if step[n] == 0:
                agent.learning = bool(learning[n])
                agent.begin_episode()
            else:
                agent.observe(int(self.last_joint[c]), bool(moved[n]))
            if not final[n]:
                agent.set_pose(float(x[n]), float(y[n]), float(theta[n]))

    def choose(self, copy, proposals: np.ndarray, direction, theta, final) -> np.ndarray:
        """proposals (N, 4 corners, 4 actions) -> joint actions (N,); 0 for a copy whose episode ended."""
        if self.compiled:
            return self._choose_compiled(copy, proposals, direction, theta, final)
        joints = np.zeros(len(copy), dtype=np.int64)
        for n, c in enumerate(np.asarray(copy).tolist()):
            if final[n]:
                continue
            joints[n] = self.agents[c].choose(proposals[n], float(direction[n]), float(theta[n]))
            self.last_joint[c] = joints[n]
        return joints

    def _choose_compiled(self, copy, proposals, direction, theta, final) -> np.ndarray:
        joints = np.empty(len(copy), dtype=np.int64)
        choose_copies(np.ascontiguousarray(proposals, dtype=np.float64), *self._geometry,
                      np.asarray(copy, dtype=np.int64), np.asarray(direction, dtype=np.float64),
                      np.asarray(theta, dtype=np.float64), np.asarray(final, dtype=np.bool_), self.still,
                      self.tried, *self._rule, self.levels, self.last_joint, self._rngs, self._best, joints)
        return joints

    def decide(self, copy, step, moved, x, y, theta, final, learning, proposals, direction
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One observation from start to end: `observe`, the rows of the corners' proposals (as
        proposal_rows takes them), `choose`, and the pushes, 0 for a copy whose episode ended. Returns
        (the bits told (N, 4) bool, the joint actions (N,), the pushes (N, 4)); the paper's agent in one
        kernel."""
        n = len(copy)
        if not self.compiled:
            self.observe(copy, step, moved, x, y, theta, final, learning)
            near, rows = proposal_rows(n, proposals)
            joints = self.choose(copy, rows, direction, theta, final)
            pushes = self.pushes(joints)
            pushes[np.asarray(final, dtype=np.bool_)] = 0
            return near, joints, pushes
        b = np.bool_
        near, rows = np.empty((n, 4), dtype=b), np.empty((n, 4, 4))
        joints, pushes = np.empty(n, dtype=np.int64), np.empty((n, 4), dtype=np.int64)
        decide_copies(np.asarray(copy, dtype=np.int64), np.asarray(step, dtype=np.int64),
                      np.asarray(moved, dtype=b), np.asarray(learning, dtype=b),
                      np.asarray(theta, dtype=np.float64), np.asarray(final, dtype=b),
                      np.asarray(direction, dtype=np.float64), *_proposal_args(n, proposals), *self._geometry,
                      *self._rule, self.still, self.tried, self.levels, self.last_joint, self._learning,
                      self._rngs, self._best, self.corner_actions, near, rows, joints, pushes)
        return near, joints, pushes

    def pushes(self, joints: np.ndarray) -> np.ndarray:
        """(N,) joint actions -> (N, 4) each corner's push."""
        return self.corner_actions[joints]

    def tables(self) -> dict[str, np.ndarray]:
        return self.agent.tables()

    def load_tables(self, tables: dict[str, np.ndarray]) -> None:
        self.agent.load_tables(tables)
        for agent in self.agents[1:]:
            if hasattr(agent, "crossings"):
                agent.crossings, agent.hard = self.agent.crossings, self.agent.hard


WARMED = ("paper", "heading")  # the modes whose kernels compile (tabu is plain Python)


def _warm_up(mode: str, table, params: IntermediateParams) -> None:
    """Compile (or load from numba's cache) the agent's kernels now: a node's first command must not wait
    for them (the heading agent's take about 9 s of CPU with a cold cache; in a composed graph, one
    callback that long holds every node). A throwaway batch of one copy, with its own generator, makes
    the calls a node makes over a short episode (a move, a blocked step, its end); the batch being built
    is left untouched."""
    batch = IntermediateBatch(mode, table, params, 0, 1, warm_up=False)
    one, no, yes = np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.bool_), np.ones(1, dtype=np.bool_)
    proposal = (no, np.zeros((1, 4)), np.zeros((1, 4)))
    for step, (x, moved, final) in enumerate([(10.0, no, no), (14.0, yes, no), (14.0, no, no),
                                              (18.0, yes, yes)]):
        batch.decide(one, np.full(1, step), moved, np.full(1, x), np.full(1, 10.0), np.zeros(1), final, yes,
                     [proposal] * 4, np.full(1, 0.5))
