"""N copies of the world stepped together, and the schedule of a run's episodes over them.

Every copy is a PianoEnv of the same scenario. A run trains `episodes` episodes on every copy, each
copy counting its own, then evaluates `eval_episodes` episodes on copy 0 alone (learning off). A
copy whose episode ended (terminated or truncated) is, at the next step, reset into its next
episode (its push of that step is ignored), or leaves the batch when it has none left; the last
observation of the run has `done`. The simulator node publishes these observations and the
in-process trainer reads them: both step the same code.
Episode e of copy c is reset with seed = seed + c * (episodes + eval_episodes) + e, distinct per copy
and, for copy 0, the seed of a run with one copy (the reset itself is deterministic).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from piano_contract.parallel import compiled_twice, kernel_for

from . import collision
from .env import PianoEnv
from .params import SimParams
from .world import Scenario


@dataclass
class Batch:
    """The observation of the copies in the batch (arrays in the order of `copy`)."""

    copy: np.ndarray  # (N,) int64
    episode: np.ndarray
    step: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    collided: np.ndarray  # (N,) bool
    moved: np.ndarray
    reached: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    learning: np.ndarray
    path_length: np.ndarray
    collisions: np.ndarray
    ranges: np.ndarray  # (N, 4, 5) float32
    done: bool

    @property
    def final(self) -> np.ndarray:
        return self.terminated | self.truncated

    def __len__(self) -> int:
        return len(self.copy)


@numba.njit(cache=True, nogil=True)
def _gather(copies, state, stats, flags, episode, episodes, floats, ints, bools):
    """The observation of `copies` into floats (x, y, theta, path length), ints (episode, steps,
    collisions) and bools (collided, moved, reached, terminated, truncated, learning), one row per field;
    True when every copy's episode ended."""
    all_final = True
    for n in range(copies.shape[0]):
        c = copies[n]
        floats[0, n], floats[1, n], floats[2, n] = state[c, 0], state[c, 1], state[c, 2]
        floats[3, n] = stats[c, 2]
        ints[0, n], ints[1, n], ints[2, n] = episode[c], np.int64(stats[c, 0]), np.int64(stats[c, 1])
        for i in range(5):
            bools[i, n] = flags[n, i]
        bools[5, n] = episode[c] < episodes
        all_final = all_final and (flags[n, 3] or flags[n, 4])
    return all_final


@numba.njit(cache=True, nogil=True)
def step_copy(occupied, clearance, resolution, origin_x, origin_y, boundary, reach, spacing, corners,
              ray_angles, sensor_range, chunks, tx, ty, rotation, moves, goal, max_steps, c, j, state, stats,
              flags, ranges):
    """PianoEnv.step of copy c with joint action j: the same arithmetic in the same order (test_vec_env).
    state (copies, 3) x, y, theta and stats (copies, 3) steps, collisions, path length, updated in place;
    flags (5,) out: collided, moved, reached, terminated, truncated; ranges (4, 5) out: the observation's
    ranges (float64, as PianoEnv computes them)."""
    x, y, theta = state[c, 0], state[c, 1], state[c, 2]
    co, si = math.cos(theta), math.sin(theta)
    dx = co * tx[j] - si * ty[j]
    dy = si * tx[j] + co * ty[j]
    collided = moves[j] and collision.sweep_blocked(occupied, clearance, resolution, origin_x, origin_y,
                                                    boundary, chunks, reach, x, y, theta, dx, dy, rotation[j],
                                                    spacing)
    moved = moves[j] and not collided
    distance = 0.0
    if moved:
        x += dx
        y += dy
        theta = (theta + rotation[j] + math.pi) % (2.0 * math.pi) - math.pi
        distance = math.hypot(dx, dy)
        state[c, 0], state[c, 1], state[c, 2] = x, y, theta
    stats[c, 0] += 1
    stats[c, 1] += 1 if collided else 0
    stats[c, 2] += distance
    reached = abs(x - goal[0]) <= goal[2] and abs(y - goal[1]) <= goal[2]
    flags[0], flags[1], flags[2] = collided, moved, reached
    flags[3] = reached
    flags[4] = (not reached) and stats[c, 0] >= max_steps
    collision.cast_rays(occupied, clearance, resolution, origin_x, origin_y, corners, ray_angles, x, y, theta,
                        sensor_range, ranges)


def _step_copies(occupied, clearance, resolution, origin_x, origin_y, boundary, reach, spacing, corners,
                 ray_angles, sensor_range, chunks, tx, ty, rotation, moves, goal, max_steps, copies, joints,
                 state, stats, flags, ranges):
    """step_copy of every copy in `copies` with its joint action; flags (n, 5), ranges (n, 4, 5) out. The
    copies share nothing: on numba's threads in the parallel twin."""
    for n in numba.prange(copies.shape[0]):
        step_copy(occupied, clearance, resolution, origin_x, origin_y, boundary, reach, spacing, corners,
                  ray_angles, sensor_range, chunks, tx, ty, rotation, moves, goal, max_steps, copies[n],
                  joints[n], state, stats, flags[n], ranges[n])




step_copies, step_copies_parallel = compiled_twice(_step_copies, "_step_copies")


def kernel_args(env: PianoEnv) -> tuple[tuple, tuple]:
    """step_copy's arguments for env's world: (world: grid, object, sensors, the boundary's chunks; motion:
    the joint actions' moves, the goal, max_steps)."""
    table, goal, params = env.table, env.scenario.goal, env.params
    world = (*env._grid, env._boundary, env._reach, collision.SAMPLE_SPACING,  # noqa: SLF001
             env.corners, env.ray_angles, float(params.sensor_range), env._chunks)  # noqa: SLF001
    motion = (np.ascontiguousarray(table.translation[:, 0], dtype=np.float64),
              np.ascontiguousarray(table.translation[:, 1], dtype=np.float64),
              np.ascontiguousarray(table.rotation, dtype=np.float64),
              np.ascontiguousarray(table.moves, dtype=np.bool_),
              np.array([goal.x, goal.y, goal.half_size], dtype=np.float64), int(params.max_steps))
    return world, motion


class VecPianoEnv:
    """The copies and the run's schedule. `start()` gives observation 0, `step(joints)` the next.

    One PianoEnv holds the world and the object; the copies' poses and episode counters are arrays,
    stepped together by `step_copies` (PianoEnv.step's arithmetic, compiled over the batch)."""

    def __init__(self, scenario: Scenario, params: SimParams, copies: int, episodes: int, eval_episodes: int,
                 seed: int = 0):
        if copies < 1:
            raise ValueError(f"copies must be at least 1, got {copies}")
        if episodes < 0 or eval_episodes < 0 or episodes + eval_episodes < 1:
            raise ValueError("the run needs at least one episode")
        self.env = env = PianoEnv(scenario, params)
        self.params = params
        self.copies, self.episodes, self.eval_episodes, self.seed = copies, episodes, eval_episodes, seed
        self._world, self._motion = kernel_args(env)
        start = scenario.start
        self._start = (float(start.x), float(start.y), float(start.theta))
        self.state = np.zeros((copies, 3))  # x, y, theta of each copy
        self.stats = np.zeros((copies, 3))  # steps, collisions, path length of each copy's episode
        self.episode = np.full(copies, -1, dtype=np.int64)  # each copy's current episode
        self.active: list[int] = []
        self.evaluating = False
        self._last: Batch | None = None
        self._reset_ranges: dict[int, np.ndarray] = {}  # each copy's ranges at its last reset

    @property
    def table(self):
        return self.env.table

    def episode_seed(self, copy: int, episode: int) -> int:
        return self.seed + copy * (self.episodes + self.eval_episodes) + episode

    def start(self) -> Batch:
        if self.episodes > 0:
            self.active = list(range(self.copies))
        else:
            self.active, self.evaluating = [0], True
        for c in self.active:
            self._reset(c)
        n = len(self.active)
        return self._observe(np.array(self.active, dtype=np.int64), np.zeros((n, 5), dtype=np.bool_))

    def step(self, joints) -> Batch:
        """joints: one joint action per copy of the last observation (ignored for final copies)."""
        last = self._last
        if last is None or last.done:
            raise RuntimeError("step() before start() or after the run's last observation")
        joints = np.asarray(joints, dtype=np.int64)
        if len(joints) != len(last):
            raise ValueError(f"{len(joints)} joint actions for a batch of {len(last)} copies")
        if ((joints < 0) | (joints >= len(self._motion[3]))).any():
            raise ValueError(f"joint actions outside 0..{len(self._motion[3]) - 1}")
        final = last.final
        if not final.any():  # the common step: every copy goes on, in the same order
            return self._step_all(last.copy, np.ascontiguousarray(joints))
        going = last.copy[~final]
        resets = [c for c in last.copy[final].tolist() if self._more(c)]
        for c in resets:
            self._reset(c)
        if len(going) == 0 and not resets and not self.evaluating and self.eval_episodes > 0:
            self.evaluating = True  # every copy has trained: evaluate on copy 0
            self._reset(0)
            resets = [0]
        copies = np.array(sorted([*going.tolist(), *resets]), dtype=np.int64)
        flags = np.zeros((len(copies), 5), dtype=np.bool_)
        stepped = np.isin(copies, going)
        ranges = np.empty((len(copies), 4, 5))
        if stepped.any():
            moving = copies[stepped]
            out_flags = np.zeros((len(moving), 5), dtype=np.bool_)
            out_ranges = np.empty((len(moving), 4, 5))
            step = kernel_for(len(moving), step_copies, step_copies_parallel)
            step(*self._world, *self._motion, moving, self._joints_of(last, joints, moving), self.state,
                 self.stats, out_flags, out_ranges)
            flags[stepped] = out_flags
            ranges[stepped] = out_ranges
        for k in np.flatnonzero(~stepped):
            ranges[k] = self._reset_ranges[int(copies[k])]
        self.active = copies.tolist()
        return self._observe(copies, flags, ranges)

    def _step_all(self, copies: np.ndarray, joints: np.ndarray) -> Batch:
        flags = np.zeros((len(copies), 5), dtype=np.bool_)
        ranges = np.empty((len(copies), 4, 5))
        step = kernel_for(len(copies), step_copies, step_copies_parallel)
        step(*self._world, *self._motion, copies, joints, self.state, self.stats, flags, ranges)
        return self._observe(copies, flags, ranges)

    @staticmethod
    def _joints_of(last: Batch, joints: np.ndarray, moving: np.ndarray) -> np.ndarray:
        """The joint actions of the copies in `moving`, from the last observation's order."""
        return np.ascontiguousarray(joints[np.searchsorted(last.copy, moving)])

    def _more(self, c: int) -> bool:
        if self.evaluating:
            return self.episode[c] + 1 < self.episodes + self.eval_episodes
        return self.episode[c] + 1 < self.episodes

    def _reset(self, c: int) -> None:
        self.episode[c] += 1
        obs, _ = self.env.reset(seed=self.episode_seed(c, int(self.episode[c])))
        self.state[c] = self._start
        self.stats[c] = 0.0
        self._reset_ranges[c] = obs.ranges.astype(np.float64)

    def _observe(self, copies: np.ndarray, flags: np.ndarray, ranges: np.ndarray | None = None) -> Batch:
        if ranges is None:
            ranges = np.stack([self._reset_ranges[c] for c in copies.tolist()])
        # Gathered field-major by one kernel: each field one contiguous row of three new arrays.
        n = len(copies)
        floats, ints = np.empty((4, n)), np.empty((3, n), dtype=np.int64)
        bools = np.empty((6, n), dtype=np.bool_)
        all_final = _gather(copies, self.state, self.stats, flags, self.episode, self.episodes, floats, ints,
                            bools)
        done = all_final and not any(self._more(c) for c in copies.tolist()) and \
            (self.evaluating or self.eval_episodes == 0)
        x, y, theta, path_length = floats
        episode, steps, collisions = ints
        collided, moved, reached, terminated, truncated, learning = bools
        self._last = Batch(copies, episode, steps, x, y, theta, collided, moved, reached, terminated,
                           truncated, learning, path_length, collisions, ranges.astype(np.float32), done)
        return self._last
