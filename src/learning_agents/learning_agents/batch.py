"""One corner's Q-learning over a batch of N copies of the world, all learning into its one table.

A step of the graph has three hops (docs/interfaces.md): the observation reaches the corners, their
proposals reach the intermediate agent, its command reaches the simulator. There is no round for the
corners' bits: a corner's state is its five levels and the OR of its peers' bits, and it does not
hear its peers before it proposes. So it proposes the Q-values of both states it can be in
(`q_clear`: peers' bit 0, `q_near`: 1) with its own bit; the intermediate agent, which hears all four
bits, takes the right row, and its command tells every corner the bits, from which the corner knows
its state and learns.

Learning stays the paper's update, in the paper's order: the update of the previous step needs
max_o Q(s', o), that is the state s' of this observation, so it is made when the command of this
observation arrives (`command`). What the corner proposes in between is exact all the same: for each
of the two states s' it can be in, `observe` applies the pending update of its copy's previous step as
if s' were the state (it changes one entry, Q(s, a) of the previous step, and only when s' = s), so
the row the intermediate agent takes is the one the paper's corner would propose after learning.
With N = 1 this is step for step the in-process trainer's order (update, then propose). With N > 1,
each copy's proposal sees its own pending update and the tables as they were after the previous
step's updates of every copy; the updates are then made in copy order.
"""

from __future__ import annotations

import numba
import numpy as np

from .qlearning import CornerLearner, _update


@numba.njit(cache=True, nogil=True)
def levels_and_bits(ranges32, scale, levels_count, index_out, bits_out):
    """Per copy and corner: the index of the five levels (base levels_count, ray 0 least significant,
    the peers' bit not added) and the corner's own bit. ranges32 (N, corners, rays) float32."""
    top = levels_count - 1
    n, corners, rays = ranges32.shape
    for c in range(n):
        for i in range(corners):
            index = 0
            place = 1
            lowest = top
            for k in range(rays):
                level = np.floor(np.float64(ranges32[c, i, k]) * scale)
                value = top if level > top else np.int64(level)  # floor(inf) = inf -> top level
                lowest = min(lowest, value)
                index += value * place
                place *= levels_count
            index_out[c, i] = index
            bits_out[c, i] = 1 if lowest < top else 0


@numba.njit(cache=True, nogil=True)
def _tentative(q, state, action, next_state, collided, moved, alpha, gamma, penalty):
    """The value _update would give Q(state, action), without writing it."""
    reward = penalty if collided else 0.0
    q_sa = q[state, action]
    if collided or not moved:
        bootstrap = q_sa
    else:
        bootstrap = q[next_state, 0]
        for o in range(1, q.shape[1]):
            if q[next_state, o] > bootstrap:
                bootstrap = q[next_state, o]
    return (1.0 - alpha) * q_sa + alpha * (reward + gamma * bootstrap)


@numba.njit(cache=True, nogil=True)
def propose_rows(q, levels_index, bit_digit, pending, prev_state, prev_action, collided, moved, alpha, gamma,
                 penalty, clear_out, near_out):
    """Rows of both candidate states of every copy, with its own pending update applied (see the module)."""
    for c in range(levels_index.shape[0]):
        for h in range(2):
            state = levels_index[c] + h * bit_digit
            out = clear_out if h == 0 else near_out
            for o in range(q.shape[1]):
                out[c, o] = q[state, o]
            if pending[c] and prev_state[c] == state:
                out[c, prev_action[c]] = _tentative(q, prev_state[c], prev_action[c], state, collided[c],
                                                    moved[c], alpha, gamma, penalty)


@numba.njit(cache=True, nogil=True)
def commit_updates(q, pending, prev_state, prev_action, states, collided, moved, alpha, gamma, penalty):
    """The pending updates of every copy, in copy order, into the one table."""
    for c in range(pending.shape[0]):
        if pending[c]:
            _update(q, prev_state[c], prev_action[c], states[c], collided[c], moved[c], alpha, gamma, penalty)


class CornerBatch:
    """Corner i's learning over copies 0..copies-1: its CornerLearner's table, and per copy the state
    and action of the previous step. Call `observe` on each observation, then `command` with its
    command; the corner node and the in-process trainer both do exactly that."""

    def __init__(self, learner: CornerLearner, copies: int):
        if copies < 1:
            raise ValueError(f"copies must be at least 1, got {copies}")
        self.learner = learner
        self.copies = copies
        p = learner.params
        self.bit_digit = p.sensor_levels ** p.rays
        self._args = (p.alpha, p.gamma, p.penalty)
        self.prev_state = np.zeros(copies, dtype=np.int64)
        self.prev_action = np.zeros(copies, dtype=np.int64)
        self.armed = np.zeros(copies, dtype=bool)  # the previous step of the copy is to be learned from
        self._observed: tuple | None = None  # (copy, levels index, pending, collided, moved)
        _warm_up()

    def observe(self, copy: np.ndarray, levels_index: np.ndarray, step: np.ndarray, collided: np.ndarray,
                moved: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """This observation's proposal rows (q_clear, q_near), each (N, 4)."""
        n = len(copy)
        pending = self.armed[copy] & (np.asarray(step) > 0)
        levels_index = np.ascontiguousarray(levels_index, dtype=np.int64)
        collided = np.ascontiguousarray(collided, dtype=np.bool_)
        moved = np.ascontiguousarray(moved, dtype=np.bool_)
        prev_state, prev_action = self.prev_state[copy], self.prev_action[copy]
        clear, near = np.empty((n, 4)), np.empty((n, 4))
        propose_rows(self.learner.q, levels_index, self.bit_digit, pending, prev_state, prev_action, collided,
                     moved, *self._args, clear, near)
        self._observed = (np.asarray(copy), levels_index, pending, prev_state, prev_action, collided, moved)
        return clear, near

    def command(self, push: np.ndarray, peer_bit: np.ndarray, learning: np.ndarray,
                final: np.ndarray) -> None:
        """The command of the last observation: this corner's pushes and peers' bits (N,), that
        observation's learning and final flags. Makes the pending updates and remembers this step."""
        if self._observed is None:
            raise RuntimeError("command() before observe()")
        copy, levels_index, pending, prev_state, prev_action, collided, moved = self._observed
        self._observed = None
        states = levels_index + np.asarray(peer_bit, dtype=np.int64) * self.bit_digit
        commit_updates(self.learner.q, pending, prev_state, prev_action, states, collided, moved, *self._args)
        self.prev_state[copy] = states
        self.prev_action[copy] = push
        self.armed[copy] = np.asarray(learning, dtype=bool) & ~np.asarray(final, dtype=bool)

    def forget(self) -> None:
        """No learning across a gap (a lost command): the next observation of every copy starts afresh."""
        self.armed[:] = False
        self._observed = None


def corner_inputs(ranges: np.ndarray, sensor_range: float, levels_count: int) -> tuple[np.ndarray,
                                                                                       np.ndarray]:
    """(N, 4, 5) ranges -> (levels index (N, 4) int64, own bits (N, 4) uint8), as each corner computes
    its own."""
    ranges32 = np.ascontiguousarray(ranges, dtype=np.float32)
    n, corners = ranges32.shape[:2]
    index, bits = np.empty((n, corners), dtype=np.int64), np.empty((n, corners), dtype=np.uint8)
    levels_and_bits(ranges32, (levels_count - 1) / sensor_range, levels_count, index, bits)
    return index, bits


def peer_bits(own_bits: np.ndarray) -> np.ndarray:
    """(N, 4) own bits -> (N, 4): what each corner hears, the OR of the other three's bits."""
    own = np.asarray(own_bits, dtype=np.int64)
    return ((own.sum(axis=1, keepdims=True) - own) > 0).astype(np.uint8)


def _warm_up() -> None:
    """Compile (or load from numba's cache) the kernels now: a node's first answer must not wait for it."""
    q = np.zeros((2, 4))
    one, false = np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.bool_)
    propose_rows(q, one, 1, false, one, one, false, false, 0.1, 0.9, 0.0, np.empty((1, 4)), np.empty((1, 4)))
    commit_updates(q, false, one, one, one, false, false, 0.1, 0.9, 0.0)
    levels_and_bits(np.zeros((1, 1, 1), dtype=np.float32), 1.0, 2, np.empty((1, 1), dtype=np.int64),
                    np.empty((1, 1), dtype=np.uint8))
