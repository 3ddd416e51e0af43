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
def _levels_of(ranges32, n, i, scale, levels_count):
    """Copy row n, corner i: the index of its five levels (base levels_count, ray 0 least significant, the
    peers' bit not added) and its own bit (a level below the top)."""
    top = levels_count - 1
    index = 0
    place = 1
    lowest = top
    for k in range(ranges32.shape[2]):
        level = np.floor(np.float64(ranges32[n, i, k]) * scale)
        value = top if level > top else np.int64(level)  # floor(inf) = inf -> top level
        lowest = min(lowest, value)
        index += value * place
        place *= levels_count
    return index, 1 if lowest < top else 0


@numba.njit(cache=True, nogil=True)
def levels_and_bits(ranges32, scale, levels_count, index_out, bits_out):
    """Per copy and corner: _levels_of into index_out, bits_out (N, corners). ranges32 (N, corners, rays)."""
    for c in range(ranges32.shape[0]):
        for i in range(ranges32.shape[1]):
            index_out[c, i], bits_out[c, i] = _levels_of(ranges32, c, i, scale, levels_count)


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
def observe_corner(q, ranges32, corner, scale, levels_count, bit_digit, copies, step, collided, moved, armed,
                   prev_state, prev_action, alpha, gamma, penalty, levels_out, bits_out, pending_out,
                   prev_state_out, prev_action_out, clear_out, near_out):
    """One corner on an observation of every copy in `copies`: its levels and bit (_levels_of), and the
    rows of both candidate states with the copy's pending update applied (see the module); what the
    command needs is kept in the *_out arrays (the pending update's state, action and whether there is
    one)."""
    for n in range(copies.shape[0]):
        c = copies[n]
        index, bit = _levels_of(ranges32, n, corner, scale, levels_count)
        levels_out[n], bits_out[n] = index, bit
        pending = armed[c] and step[n] > 0
        s, a = prev_state[c], prev_action[c]
        pending_out[n], prev_state_out[n], prev_action_out[n] = pending, s, a
        for h in range(2):
            state = index + h * bit_digit
            out = clear_out if h == 0 else near_out
            for o in range(q.shape[1]):
                out[n, o] = q[state, o]
            if pending and s == state:
                out[n, a] = _tentative(q, s, a, state, collided[n], moved[n], alpha, gamma, penalty)


@numba.njit(cache=True, nogil=True)
def command_corner(q, bit_digit, corner, copies, levels, pending, prev_state_in, prev_action_in, collided,
                   moved, pushes, told, learning, final, alpha, gamma, penalty, prev_state, prev_action,
                   armed):
    """The command of the observed copies (pushes, told: (N, corners), every corner's push and bit): each
    copy's state (this corner's levels and the OR of its peers' bits), its pending update made in copy
    order into the one table, and this step remembered (learned from next time unless the episode ended
    or does not learn)."""
    for n in range(copies.shape[0]):
        heard = False
        for j in range(told.shape[1]):
            if j != corner and told[n, j]:
                heard = True
        state = levels[n] + (bit_digit if heard else 0)
        if pending[n]:
            _update(q, prev_state_in[n], prev_action_in[n], state, collided[n], moved[n], alpha, gamma,
                    penalty)
        c = copies[n]
        prev_state[c] = state
        prev_action[c] = pushes[n, corner]
        armed[c] = learning[n] and not final[n]


class CornerBatch:
    """Corner i's learning over copies 0..copies-1: its CornerLearner's table, and per copy the state
    and action of the previous step. Call `observe` on each observation, then `command` with its
    command; the corner node and the in-process trainer both do exactly that."""

    def __init__(self, learner: CornerLearner, copies: int, *, warm_up: bool = True):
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
        self._observed: tuple | None = None  # what observe() saw, for command()
        if warm_up:
            _warm_up()

    def observe(self, copy: np.ndarray, ranges: np.ndarray, sensor_range: float, step: np.ndarray,
                collided: np.ndarray, moved: np.ndarray, out: tuple | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """An observation's ranges (N, 4, 5) (this corner reads its own five) -> its bits (N,) uint8 and
        its proposal rows (q_clear, q_near), each (N, 4); into `out` (those three arrays) when given (the
        corner node: the fields of the Proposal it publishes)."""
        n = len(copy)
        p = self.learner.params
        levels = np.empty(n, dtype=np.int64)
        pending = np.empty(n, dtype=np.bool_)
        prev_state, prev_action = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
        bits, clear, near = out if out is not None else (np.empty(n, dtype=np.uint8), np.empty((n, 4)),
                                                         np.empty((n, 4)))
        copy = np.asarray(copy, dtype=np.int64)
        collided, moved = np.asarray(collided, dtype=np.bool_), np.asarray(moved, dtype=np.bool_)
        observe_corner(self.learner.q, np.asarray(ranges, dtype=np.float32), self.learner.corner,
                       (p.sensor_levels - 1) / sensor_range, p.sensor_levels, self.bit_digit, copy,
                       np.asarray(step, dtype=np.int64), collided, moved, self.armed, self.prev_state,
                       self.prev_action, *self._args, levels, bits, pending, prev_state, prev_action, clear,
                       near)
        self._observed = (copy, levels, pending, prev_state, prev_action, collided, moved)
        return bits, clear, near

    def command(self, pushes: np.ndarray, told: np.ndarray, learning: np.ndarray,
                final: np.ndarray) -> None:
        """The command of the last observation as it travels: every corner's push and the bit it told,
        each (N, 4) (this corner takes its own push and hears the OR of the other three bits); that
        observation's learning and final flags. Makes the pending updates and remembers this step."""
        if self._observed is None:
            raise RuntimeError("command() before observe()")
        copy, levels, pending, prev_state, prev_action, collided, moved = self._observed
        self._observed = None
        b = np.bool_
        command_corner(self.learner.q, self.bit_digit, self.learner.corner, copy, levels, pending, prev_state,
                       prev_action, collided, moved, np.asarray(pushes, dtype=np.int64),
                       np.asarray(told, dtype=b), np.asarray(learning, dtype=b), np.asarray(final, dtype=b),
                       *self._args, self.prev_state, self.prev_action, self.armed)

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


def _warm_up() -> None:
    """Compile (or load from numba's cache) the kernels now: a node's first answer must not wait for it.
    A throwaway corner of one copy makes the calls a corner makes."""
    batch = CornerBatch(CornerLearner(0), 1, warm_up=False)
    one, false = np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.bool_)
    batch.observe(one, np.zeros((1, 4, 5), dtype=np.float32), 1.0, one, false, false)
    batch.command(np.zeros((1, 4), dtype=np.int64), np.zeros((1, 4), dtype=np.bool_), false, false)
    levels_and_bits(np.zeros((1, 1, 1), dtype=np.float32), 1.0, 2, np.empty((1, 1), dtype=np.int64),
                    np.empty((1, 1), dtype=np.uint8))
