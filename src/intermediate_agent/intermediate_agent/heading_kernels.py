"""Compiled kernels of the heading intermediate agent (intermediate_agent.heading), on plain arrays, so
that the agent's methods and a compiled step loop (piano_training.fused_planner) run the same code.

Same results as the Python rules they replace, bit for bit: the same float operations in the same order
(the crossings' sums of cos 2h and sin 2h, the summed Q from corner 0 on, numpy's round as
rint(x * 10**d) / 10**d, numpy's float remainder, which is Python's), the same candidates and the same
lexicographic order of np.lexsort (stable: ties keep the candidates' increasing order), the seeded
tie-break drawn from the agent's own numpy Generator (numba draws numpy's stream).

The agent's state, per copy of the world:
  - `hs`, an int64 vector (the fields below) and `hf`, a float64 vector (the heading at the last pose);
  - `tried` (the deadlock rule's mask);
  - the tabu memory of the episode (the joint actions taken at each binned pose, while frozen): an
    open-addressing hash table, `keys` (capacity, 3) binned poses, `masks` (capacity, words) their
    joint actions as bits, `slots` (a power of two >= 2 x capacity) 1 + the key's index, 0 when empty.
What it learns (shared by every copy): per cell (col, row) of heading_cell units, from the cell
`origin` (col, row) on, and move k, `stats` (cols, rows, 8, 3) the crossings' count, sum of cos 2h and
sum of sin 2h, `hard` (cols, rows, 8) the steps toward k that did not move, and which entries exist
(`crossed`, `tried_hard`), for the tables the agent saves.
Kernels that would write outside the arrays return a status instead (the caller grows them and calls
again), having changed nothing.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .selector import _choose_kernel

# hs fields: steps without motion, the last candidate level, the cell of the last pose (if any), the
# move of the last indicated direction, the binned pose of the last pose (if any), tabu entries.
STILL, LEVEL, HAS_CELL, COL, ROW, MOVE, HAS_KEY, KEY_X, KEY_Y, KEY_H, DONE = range(11)
HS_SIZE = 12
OK, OUTSIDE, FULL = 0, 1, 2  # statuses

# _MOVE_OF[dc + 1, dr + 1]: the move k of a cell-to-cell step (heading.MOVES), -1 for none.
_MOVE_OF = np.full((3, 3), -1, dtype=np.int64)
for _k, (_dc, _dr) in enumerate(((1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))):
    _MOVE_OF[_dc + 1, _dr + 1] = _k
_HALF_PI = math.pi / 2


@numba.njit(cache=True, nogil=True)
def move_of(direction):
    """heading.move_of: the nearest of the 8 moves (Python's round is numpy's rint, half to even)."""
    return np.int64(np.rint(direction / (math.pi / 4))) % 8


@numba.njit(cache=True, nogil=True)
def _inside(origin, stats, col, row):
    i, j = col - origin[0], row - origin[1]
    return 0 <= i < stats.shape[0] and 0 <= j < stats.shape[1]


@numba.njit(cache=True, nogil=True)
def set_pose(x, y, theta, learning, hs, hf, pose_bin, heading_bin, size, origin, stats, crossed):
    """HeadingIntermediateAgent.set_pose: the binned pose (tabu), and while learning the heading the
    object crossed from its last cell into a neighbour with. OUTSIDE (nothing changed) when the cell is
    outside the arrays."""
    col, row = np.int64(math.floor(x / size)), np.int64(math.floor(y / size))
    if not _inside(origin, stats, col, row):
        return OUTSIDE
    hs[KEY_X], hs[KEY_Y], hs[KEY_H] = np.int64(x // pose_bin), np.int64(y // pose_bin), \
        np.int64(theta // heading_bin)
    hs[HAS_KEY] = 1
    if learning and hs[HAS_CELL] != 0 and (col != hs[COL] or row != hs[ROW]):
        dc, dr = col - hs[COL], row - hs[ROW]
        if -1 <= dc <= 1 and -1 <= dr <= 1:  # the heading it crossed with, doubled: h and h + pi alike
            k = _MOVE_OF[dc + 1, dr + 1]
            i, j = hs[COL] - origin[0], hs[ROW] - origin[1]
            stats[i, j, k, 0] += 1.0
            stats[i, j, k, 1] += math.cos(2.0 * hf[0])
            stats[i, j, k, 2] += math.sin(2.0 * hf[0])
            crossed[i, j, k] = True
    hs[HAS_CELL], hs[COL], hs[ROW] = 1, col, row
    hf[0] = theta
    return OK


@numba.njit(cache=True, nogil=True)
def _slot(keys, slots, kx, ky, kh):
    """The slot of a binned pose in the tabu memory: where it is, or the empty slot it would take."""
    mask = slots.shape[0] - 1
    h = (kx * 73856093) ^ (ky * 19349663) ^ (kh * 83492791)
    s = h & mask
    while True:
        index = slots[s] - 1
        if index < 0 or (keys[index, 0] == kx and keys[index, 1] == ky and keys[index, 2] == kh):
            return s
        s = (s + 1) & mask


@numba.njit(cache=True, nogil=True)
def lookup(keys, slots, hs):
    """The index of the last pose's entry in the tabu memory, -1 if none."""
    return slots[_slot(keys, slots, hs[KEY_X], hs[KEY_Y], hs[KEY_H])] - 1


@numba.njit(cache=True, nogil=True)
def rehash(keys, slots, count):
    """Fill an empty slot table with the first `count` keys."""
    for index in range(count):
        slots[_slot(keys, slots, keys[index, 0], keys[index, 1], keys[index, 2])] = index + 1


@numba.njit(cache=True, nogil=True)
def observe(joint, moved, learning, while_learning, deadlock, hs, tried, origin, hard, tried_hard, keys,
            masks, slots):
    """HeadingIntermediateAgent.observe: a hard move (learning), the joint action taken at this pose
    (tabu, when it remembers), the deadlock rule's memory. FULL (nothing changed) when the tabu memory
    needs room."""
    remember = hs[HAS_KEY] != 0 and (while_learning or not learning)
    s = -1
    if remember:
        s = _slot(keys, slots, hs[KEY_X], hs[KEY_Y], hs[KEY_H])
        if slots[s] == 0 and hs[DONE] == keys.shape[0]:
            return FULL
    if learning and not moved and hs[HAS_CELL] != 0:
        i, j = hs[COL] - origin[0], hs[ROW] - origin[1]
        hard[i, j, hs[MOVE]] += 1
        tried_hard[i, j, hs[MOVE]] = True
    if remember:
        if slots[s] == 0:
            index = hs[DONE]
            hs[DONE] += 1
            keys[index, 0], keys[index, 1], keys[index, 2] = hs[KEY_X], hs[KEY_Y], hs[KEY_H]
            masks[index, :] = 0
            slots[s] = index + 1
        index = slots[s] - 1
        masks[index, joint >> 6] |= np.uint64(1) << np.uint64(joint & 63)
    if moved:
        hs[STILL] = 0
        tried[:] = False
    else:
        hs[STILL] += 1
        if deadlock:
            tried[joint] = True
    return OK


@numba.njit(cache=True, nogil=True)
def _candidates(ux, uy, translates, moves, tried, cos_rel, sin_rel, cos_narrow, cos_wide, start, deadlock,
                out):
    """IntermediateAgent.candidates into out (bool); returns the level. tried is cleared when every
    moving action has failed."""
    n = moves.shape[0]
    level = start
    while True:
        found = False
        for j in range(n):
            if level == 2:
                m = moves[j]
            else:
                m = translates[j] and ux[j] * cos_rel + uy[j] * sin_rel >= (cos_narrow if level == 0
                                                                            else cos_wide)
            if deadlock and tried[j]:
                m = False
            out[j] = m
            found = found or m
        if found or not deadlock:
            return level
        if level == 2:
            tried[:] = False
            for j in range(n):
                out[j] = moves[j]
            return level
        level += 1


@numba.njit(cache=True, nogil=True)
def _round9(x):
    return np.rint(x * 1e9) / 1e9  # np.round(x, 9)


@numba.njit(cache=True, nogil=True)
def _best_of(tables, rows, actions, ux, uy, translates, rotation, mask, cos_rel, sin_rel, theta, target,
             turn_bin, best, keys):
    """HeadingIntermediateAgent._best_of over the candidates in mask: the best into best (increasing),
    returns their count. Keys, last first as np.lexsort reads them: the heading after the step nearest
    the target (when one, in turn_bin bins), the rounded alignment, the summed Q."""
    count = 0
    for j in range(mask.shape[0]):
        if not mask[j]:
            continue
        keys[count, 0] = (tables[0][rows[0], actions[j, 0]] + tables[1][rows[1], actions[j, 1]]
                          + tables[2][rows[2], actions[j, 2]] + tables[3][rows[3], actions[j, 3]])
        keys[count, 1] = _round9(ux[j] * cos_rel + uy[j] * sin_rel) if translates[j] else _round9(-1.0)
        if not math.isnan(target):
            offset = abs((theta + rotation[j] - target + _HALF_PI) % math.pi - _HALF_PI)
            keys[count, 2] = -np.rint(offset / turn_bin)
        else:
            keys[count, 2] = 0.0
        best[count] = j
        count += 1
    if count == 0:
        raise ValueError("heading intermediate agent: no candidate joint action")
    top = 0
    for c in range(1, count):  # the lexicographic maximum, (offset, alignment, summed Q)
        for key in (2, 1, 0):
            if keys[c, key] != keys[top, key]:
                if keys[c, key] > keys[top, key]:
                    top = c
                break
    ties = 0
    for c in range(count):
        if keys[c, 0] == keys[top, 0] and keys[c, 1] == keys[top, 1] and keys[c, 2] == keys[top, 2]:
            best[ties] = best[c]
            ties += 1
    return ties


@numba.njit(cache=True, nogil=True)
def choose(tables, rows, direction, theta, target, learning, while_learning, hs, tried, scratch, mask, keys,
           masks, slots, geometry, rule, best, sort_keys, rng):
    """HeadingIntermediateAgent.choose_from_tables: the joint action, its ties drawn from rng.

    target: the crossing heading to turn to (crossing_heading), NaN for none; read when frozen only.
    geometry (actions, ux, uy, translates, moves, rotation); rule (cos_narrow, cos_wide, widen_after,
    any_after, deadlock, turn_bin); scratch and mask (bool), best (int64), sort_keys (n, 3) float64:
    room for every joint action."""
    actions, ux, uy, translates, moves, rotation = geometry
    cos_narrow, cos_wide, widen_after, any_after, deadlock, turn_bin = rule
    hs[MOVE] = move_of(direction)
    still = hs[STILL]
    start = (0 if still < widen_after else (1 if still < any_after else 2)) if deadlock else 0
    relative = direction - theta  # the indicated direction in the body frame
    cos_rel, sin_rel = math.cos(relative), math.sin(relative)
    use = tried
    if not (learning and not while_learning) and deadlock and hs[HAS_KEY] != 0:
        index = lookup(keys, slots, hs)
        if index >= 0:  # the joint actions taken at this pose count as tried, in a copy of the mask
            for j in range(tried.shape[0]):
                scratch[j] = tried[j] or (masks[index, j >> 6] >> np.uint64(j & 63)) & np.uint64(1) != 0
            use = scratch
    if learning:
        count, level = _choose_kernel(tables, rows, actions, ux, uy, translates, moves, use, cos_rel, sin_rel,
                                      cos_narrow, cos_wide, start, deadlock, best)
    else:
        level = _candidates(ux, uy, translates, moves, use, cos_rel, sin_rel, cos_narrow, cos_wide, start,
                            deadlock, mask)
        count = _best_of(tables, rows, actions, ux, uy, translates, rotation, mask, cos_rel, sin_rel, theta,
                         target, turn_bin, best, sort_keys)
    hs[LEVEL] = level
    return best[0] if count == 1 else best[rng.integers(0, count)]
