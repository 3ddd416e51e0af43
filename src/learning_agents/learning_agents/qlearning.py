"""A corner learning agent: Q-learning of obstacle avoidance (paper section 3.2).

State = the corner's five sensor levels and the one bit heard from its peers (15,552 states);
actions = the four push directions. It knows nothing of the goal: its only reward is the
collision penalty. After a collision, or a step in which the object did not move, the
bootstrap max_o Q(s', o) is replaced by Q(s, o) (the paper's rule).

Speed: `corner_states` (quantise, bits, peer bits and index of all four corners) and
`update_corners` (the four corners' updates of one step) are compiled kernels for the in-process
trainer; they compute exactly what the per-corner methods compute (test_speed_equivalence).
"""

from __future__ import annotations

import numba
import numpy as np

from piano_contract.encoding import obstacle_bit, quantise

from .params import LearnerParams

N_ACTIONS = 4


def state_index(levels: np.ndarray, peer_bit, levels_count: int) -> np.ndarray:
    """Index of (levels, bit): levels as base-6 digits, ray 0 least significant, the bit on top.

    levels (..., rays) and peer_bit (...) broadcast, so all four corners go in one call.
    """
    levels = np.asarray(levels, dtype=np.int64)
    rays = levels.shape[-1]
    digits = levels_count ** np.arange(rays, dtype=np.int64)
    return levels @ digits + (np.asarray(peer_bit, dtype=np.int64) != 0) * levels_count ** rays


@numba.njit(cache=True, nogil=True)
def corner_states(ranges32, scale, levels_count, out):
    """quantise + obstacle_bits + peer_bits + state_index of every corner, into out (corners,).

    ranges32 (corners, rays): float32, or float64 taken at float32 precision (what an observation
    carries); scale = (levels_count - 1) / max_range, as quantise computes it.
    """
    top = levels_count - 1
    corners, rays = ranges32.shape
    digit = 1
    for _ in range(rays):
        digit *= levels_count
    total = 0
    own_bits = 0
    for i in range(corners):
        index = 0
        place = 1
        lowest = top
        for k in range(rays):
            level = np.floor(np.float64(np.float32(ranges32[i, k])) * scale)
            value = top if level > top else np.int64(level)  # floor(inf) = inf -> top level
            lowest = min(lowest, value)
            index += value * place
            place *= levels_count
        out[i] = index
        if lowest < top:  # the corner's own bit
            own_bits |= 1 << i
            total += 1
    for i in range(corners):
        if total - ((own_bits >> i) & 1) > 0:  # a peer's bit is 1
            out[i] += digit


@numba.njit(cache=True, nogil=True)
def _update(q, state, action, next_state, collided, moved, alpha, gamma, penalty):
    reward = penalty if collided else 0.0
    q_sa = q[state, action]
    if collided or not moved:
        bootstrap = q_sa
    else:
        row = q[next_state]
        bootstrap = row[0]
        for o in range(1, row.shape[0]):
            if row[o] > bootstrap:
                bootstrap = row[o]
    new = (1.0 - alpha) * q_sa + alpha * (reward + gamma * bootstrap)
    q[state, action] = new
    return new


@numba.njit(cache=True, nogil=True)
def update_corners(tables, states, actions, next_states, collided, moved, alpha, gamma, penalty):
    """CornerLearner.update of every corner i: tables[i] (a tuple of Q tables), states[i], actions[i]..."""
    for i in range(len(tables)):
        _update(tables[i], states[i], actions[i], next_states[i], collided, moved, alpha, gamma, penalty)


class CornerLearner:
    def __init__(self, corner: int, params: LearnerParams = LearnerParams()):
        if corner not in range(4):
            raise ValueError(f"corner must be 0, 1, 2 or 3, got {corner}")
        params.validate()
        self.corner = corner
        self.params = params
        self.q = np.full((params.n_states, N_ACTIONS), params.initial_q, dtype=np.float64)

    # -- sensing --------------------------------------------------------------------------
    def levels(self, ranges: np.ndarray) -> np.ndarray:
        return quantise(ranges, self.params.sensor_range, self.params.sensor_levels)

    def own_bit(self, levels: np.ndarray) -> int:
        """What this corner tells its peers."""
        return obstacle_bit(levels, self.params.sensor_levels)

    def state(self, levels: np.ndarray, peer_bit: int) -> int:
        return int(state_index(levels, peer_bit, self.params.sensor_levels))

    # -- acting and learning --------------------------------------------------------------
    def action_values(self, state: int) -> np.ndarray:
        """The proposal: Q-values of the four actions in this state (a copy)."""
        return self.q[state].copy()

    def update(self, state: int, action: int, next_state: int, *, collided: bool, moved: bool) -> float:
        """One Q-learning update; returns the new Q(s, a)."""
        p = self.params
        reward = p.penalty if collided else 0.0
        q = self.q
        q_sa = q.item(state, action)
        bootstrap = q_sa if (collided or not moved) else max(q[next_state].tolist())
        new = (1.0 - p.alpha) * q_sa + p.alpha * (reward + p.gamma * bootstrap)
        q[state, action] = new
        return new

    def load_table(self, table: np.ndarray) -> None:
        if table.shape != self.q.shape:
            raise ValueError(f"corner {self.corner}: Q table of shape {table.shape}, expected {self.q.shape}")
        self.q[...] = table
