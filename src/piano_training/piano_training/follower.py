"""Per-episode results and the per-step trace of a run, from its observations and commands (no rclpy).

Fed by the graph's bringup (from /piano/observation and /piano/command) and by the in-process
trainer (from its own loop), so that both produce the same metrics and trace from the same steps.
An observation of copy c (episode e, step k > 0) holds the pose after step k; the joint action of
step k is the command of the observation of (c, e, k - 1). Commands and observations may arrive in
either order: a row waits until its command is known.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numba
import numpy as np

from .options import RunConfig
from .results import EpisodeResult


class FollowError(RuntimeError):
    """The observations do not follow the run's schedule (lost or repeated messages); one line."""


@dataclass
class _Episode:
    copy: int
    episode: int
    learning: bool
    started: float
    poses: list[tuple[float, float, float]]
    keep: bool
    last_stamp: int = -1
    last_step: int = 0
    actions: dict[int, int] = field(default_factory=dict)  # step -> joint action (for kept paths)


class RunFollower:
    """Checks the schedule copy by copy with numpy (every copy's step follows its last one), and spends
    Python on a copy only where an episode starts or ends, or where its path or trace is kept."""

    def __init__(self, config: RunConfig, copies: int = 1, *, trace: bool = False,
                 on_episode: Callable[[EpisodeResult, int, int], None] | None = None,
                 clock: Callable[[], float] = time.perf_counter):
        self.config = config
        self.copies = copies
        self.trace = trace
        self.on_episode = on_episode
        self.clock = clock
        self.results: list[EpisodeResult] = []
        self.total_steps = 0
        self.successes = 0
        self.done = False
        self.records = 0  # observations seen
        self.last_record_time = clock()
        self._commands: dict[tuple[int, int], int] = {}  # (stamp, copy) -> joint action, not yet used
        self._waiting: dict[tuple[int, int], tuple[_Episode | None, tuple]] = {}  # (stamp, copy) -> row
        self._rows: dict[tuple[int, int, int], list] = {}
        self._current: dict[int, _Episode] = {}
        self._episode = np.full(copies, -1, dtype=np.int64)  # each copy's current episode (-1: between)
        self._last_step = np.zeros(copies, dtype=np.int64)
        self._last_stamp = np.full(copies, -1, dtype=np.int64)
        self._finished = np.zeros(copies, dtype=np.int64)  # episodes each copy has finished
        self._kept: list[tuple[EpisodeResult, _Episode]] = []
        self._expected = copies * config.episodes + config.eval_episodes

    def _followed(self, c: int) -> bool:
        """Copy c's steps are kept row by row (its trace, or its episode's path)."""
        ep = self._current.get(c)
        return self.trace or (ep is not None and ep.keep)

    # commands
    def on_command(self, stamp: int, copy, joints) -> None:
        copy = np.asarray(copy)
        if self.trace:
            rows = range(len(copy))
        else:  # copy 0 alone: the first row when the batch holds it (copies ascend)
            rows = (0,) if len(copy) and copy[0] == 0 else ()
        for n in rows:
            c, joint = int(copy[n]), int(joints[n])
            waiting = self._waiting.pop((stamp, c), None)
            if waiting is not None:
                self._fill(*waiting, joint)
            elif not self._needless(stamp, c):
                # its observation is followed, or has not come yet (the two topics are not ordered)
                self._commands[(stamp, c)] = joint

    def _needless(self, stamp: int, c: int) -> bool:
        """No row will ask for copy c's command of this stamp: its observation came before copy c's last
        one, or is the last one and is not followed."""
        last = int(self._last_stamp[c])
        return stamp < last or (stamp == last and not self._followed(c))

    def _forget_needless_commands(self) -> None:
        for key in [key for key in self._commands if self._needless(*key)]:
            del self._commands[key]

    def _fill(self, episode: _Episode | None, key: tuple, joint: int) -> None:
        if self.trace:
            self._rows[key][6] = joint
        if episode is not None:
            episode.actions[key[2]] = joint

    # observations
    def on_observation(self, obs, stamp: int) -> None:
        """obs: a batch with copy, episode, step, x, y, theta, reached, terminated, truncated, learning,
        path_length, collisions arrays and done (codec.ObservationBatch or piano_sim's vec_env.Batch)."""
        now = self.clock()
        self.last_record_time = now
        self.records += 1
        copy = np.asarray(obs.copy, dtype=np.int64)
        if len(copy) and copy[-1] >= self.copies:
            raise FollowError(f"observation of copy {int(copy[-1])}, but the run has {self.copies} copies")
        step = np.asarray(obs.step, dtype=np.int64)
        wrong, starts, going, fresh, ended, before = _schedule(
            copy, np.asarray(obs.episode, dtype=np.int64), step, np.asarray(obs.final, dtype=np.bool_), stamp,
            self._episode, self._last_step, self._last_stamp)
        if wrong >= 0:
            n = wrong
            raise FollowError(f"copy {int(copy[n])}, episode {int(obs.episode[n])}: step {int(step[n])} "
                              f"after step {int(before[n])} (observations lost?)")
        for n in starts.tolist():
            self._start(obs, n, int(copy[n]), now)
        if self.trace:
            rows = going.tolist()
        else:  # copy 0 alone: the first row when the batch holds it (copies ascend)
            rows = [0] if len(going) and going[0] == 0 and copy[0] == 0 and self._followed(0) else []
        for n in rows:
            self._row(obs, n, int(copy[n]))
        _advance_schedule(copy, step, stamp, fresh, self._last_step, self._last_stamp)
        for n in ended.tolist():
            self._end_episode(self._current[int(copy[n])], obs, n, now)
        if self._commands:
            self._forget_needless_commands()
        if obs.done:
            if len(self.results) != self._expected:
                raise FollowError(f"the simulator ended the run after {len(self.results)} of "
                                  f"{self._expected} episodes")
            self.done = True

    def _start(self, obs, n: int, c: int, now: float) -> None:
        episode, step = int(obs.episode[n]), int(obs.step[n])
        ep = self._current.get(c)
        if ep is not None:
            raise FollowError(f"copy {c}: observation of episode {episode} before episode {ep.episode} ended")
        if step != 0:
            raise FollowError(f"copy {c}: episode {episode} began with step {step}, not 0 "
                              "(observations lost?)")
        if episode != self._finished[c]:
            raise FollowError(f"copy {c}: observation of episode {episode}, expected episode "
                              f"{int(self._finished[c])} (observations lost?)")
        cfg = self.config
        keep = c == 0 and (episode >= cfg.episodes or episode % max(1, cfg.path_every) == 0
                           or episode == cfg.episodes - 1)
        pose = (float(obs.x[n]), float(obs.y[n]), float(obs.theta[n]))
        self._current[c] = _Episode(c, episode, bool(obs.learning[n]), now, [pose], keep)
        self._episode[c] = episode

    def _row(self, obs, n: int, c: int) -> None:
        """Copy c's step: its trace row and kept pose, and the joint action that led to it."""
        ep = self._current[c]
        step = int(obs.step[n])
        x, y, theta = float(obs.x[n]), float(obs.y[n]), float(obs.theta[n])
        key = (c, ep.episode, step)
        if self.trace:
            self._rows[key] = [c, ep.episode, step, x, y, theta, None]
        last_stamp = int(self._last_stamp[c])
        joint = self._commands.pop((last_stamp, c), None)
        owner = ep if ep.keep else None
        if joint is None:
            self._waiting[(last_stamp, c)] = (owner, key)
        else:
            self._fill(owner, key, joint)
        if ep.keep:
            ep.poses.append((x, y, theta))

    def _end_episode(self, ep: _Episode, obs, n: int, now: float) -> None:
        del self._current[ep.copy]
        self._episode[ep.copy] = -1
        self._finished[ep.copy] += 1
        reached = bool(obs.reached[n])
        result = EpisodeResult("train" if ep.learning else "eval", ep.episode, int(obs.step[n]),
                               int(obs.collisions[n]), reached, float(obs.path_length[n]), now - ep.started,
                               copy=ep.copy)
        if ep.keep:
            result.path = np.array(ep.poses)
            self._kept.append((result, ep))  # actions filled in as commands arrive; see finish()
        self.results.append(result)
        self.total_steps += result.steps
        self.successes += bool(reached and ep.learning)
        if self.on_episode is not None:
            self.on_episode(result, self.successes, self.total_steps)

    # whole episodes (the fused loop, piano_training.fused)
    def record_episode(self, c: int, episode: int, learning: bool, stats: np.ndarray, reached: bool,
                       poses: np.ndarray, actions: np.ndarray, wall_time: float) -> None:
        """An episode of copy c run in one go: stats (steps, collisions, path length), poses[k] the pose
        after step k (k = 0..steps), actions[k] the joint action of step k (k = 1..steps)."""
        if episode != self._finished[c]:
            raise FollowError(f"copy {c}: episode {episode} ended, expected episode {int(self._finished[c])}")
        cfg = self.config
        steps = int(stats[0])
        result = EpisodeResult("train" if learning else "eval", episode, steps, int(stats[1]), reached,
                               float(stats[2]), wall_time, copy=c)
        if c == 0 and (episode >= cfg.episodes or episode % max(1, cfg.path_every) == 0
                       or episode == cfg.episodes - 1):
            result.path = poses[:steps + 1].copy()
            result.actions = actions[1:steps + 1].copy()
        if self.trace:
            for k, (pose, joint) in enumerate(zip(poses[1:steps + 1].tolist(), actions[1:steps + 1].tolist(),
                                                  strict=True), start=1):
                self._rows[(c, episode, k)] = [c, episode, k, *pose, joint]
        self._finished[c] += 1
        self.results.append(result)
        self.total_steps += steps
        self.successes += bool(reached and learning)
        if self.on_episode is not None:
            self.on_episode(result, self.successes, self.total_steps)

    def finish_episodes(self) -> None:
        """The run given by record_episode is over."""
        if len(self.results) != self._expected:
            raise FollowError(f"the run ended after {len(self.results)} of {self._expected} episodes")
        self.done = True

    @property
    def complete(self) -> bool:
        return not self._waiting

    def missing_commands(self) -> str:
        stamps = sorted({stamp for stamp, _ in self._waiting})[:3]
        return f"{len(self._waiting)} command(s) never seen (for observations stamped {stamps} ns ...)"

    def finish(self) -> list[tuple] | None:
        """After done (and once complete): fix the kept paths' actions; the trace rows, when traced."""
        if self._waiting:
            raise FollowError(self.missing_commands())
        for result, ep in self._kept:
            result.actions = np.array([ep.actions[k] for k in range(1, result.steps + 1)], dtype=np.int64)
        self._kept.clear()
        if not self.trace:
            return None
        return [tuple(row) for _, row in sorted(self._rows.items())]


@numba.njit(cache=True, nogil=True)
def _schedule(copy, episode, step, final, stamp, current, last_step, last_stamp):
    """One observation against each copy's schedule: (the first row whose step does not follow its
    copy's last, -1 if none; the rows that start an episode, those that go on from the last step, both
    in row order, those whose episode ends here; each row's copy's last step before). A row repeating its
    copy's last step and stamp (the same observation again) is none of them."""
    n = copy.shape[0]
    starts, going, fresh = np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.int64)
    ended, before = np.empty(n, np.int64), np.empty(n, np.int64)
    s = g = f = e = 0
    for k in range(n):
        c = copy[k]
        before[k] = last_step[c]
        if episode[k] != current[c]:
            starts[s] = k
            s += 1
        elif step[k] == last_step[c] and stamp == last_stamp[c]:
            continue
        elif step[k] != last_step[c] + 1:
            return k, starts[:0], going[:0], fresh[:0], ended[:0], before
        else:
            going[g] = k
            g += 1
        fresh[f] = k
        f += 1
        if final[k]:
            ended[e] = k
            e += 1
    return -1, starts[:s], going[:g], fresh[:f], ended[:e], before


@numba.njit(cache=True, nogil=True)
def _advance_schedule(copy, step, stamp, fresh, last_step, last_stamp):
    """The rows that started an episode or went on become their copies' last step."""
    for k in fresh:
        c = copy[k]
        last_step[c] = step[k]
        last_stamp[c] = stamp
