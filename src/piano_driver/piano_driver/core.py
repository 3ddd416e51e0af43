"""The driver's step machine in wall time (no rclpy): when to push, when to observe, episodes, resets.

The node calls `tick(now, readings)` once per control period and publishes what it returns: the four
corners' forces (always, zero when the robots must stand still) and, when one is due, the next
observation. One step of the contract, after observation k:

1. the command answering k arrives (`on_command`); at the next tick with fresh sensors the pushes are
   applied and the pose then is remembered (`before`);
2. they act for `push_periods` control periods with fresh sensors (zero while the sensors are stale);
3. then the forces are zero for `settle_periods` periods: the robots' latency, and the object coming to
   rest (the paper's steps are quasi-static);
4. at the next tick with fresh sensors and a pose received since the pushes ended (since they were
   applied, without settle periods), observation k + 1 is due: its outcome from `before` and that pose
   (outcome.decide).

Between a step's observation and its command the forces are zero: a graph that goes silent leaves the
robots stopped, and `silent_for` says for how long (the node reports it past `command_timeout`).
Stale sensors (older than `sensor_timeout`) hold everything: no push, no observation, and `Tick.held`
says why. A final observation's command starts the reset: the object is put back at the start by the
operator (`operator_reset`, refused unless the object is there) or by a stand-in (`reset_replied`
after the node's call to it); the next episode's step 0 follows at the next tick with fresh sensors.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from piano_sim.world import Goal, Pose2D

from .outcome import MotionModel, Outcome, Pose, decide, wrap
from .pushes import ZERO, corner_forces


class Phase(enum.Enum):
    IDLE = "waiting for /piano/start"
    BEGIN = "about to publish an episode's step 0"
    AWAIT_COMMAND = "waiting for the command of the last observation"
    APPLY = "about to apply the pushes"
    PUSHING = "pushing"
    OBSERVE = "about to publish the step's observation"
    RESET = "waiting for the object to be put back at the start"
    RESET_CHECK = "waiting for the reset object's pose"
    FINISHED = "the run is over"


@dataclass(frozen=True)
class Settings:
    episodes: int
    eval_episodes: int
    max_steps: int
    push_force: float
    push_periods: int
    settle_periods: int  # periods of zero force after the pushes, before the observation
    sensor_timeout: float  # s
    command_timeout: float  # s: silence past it is reported
    move_threshold: float  # world units
    turn_threshold: float  # rad
    start_tolerance: float  # world units; 0: any place
    start_turn_tolerance: float  # rad
    pose_label: str = "pose"  # how messages name the sources (the node: its topics)
    scan_labels: tuple[str, ...] = ("scan 0", "scan 1", "scan 2", "scan 3")


@dataclass
class Readings:
    """The latest of every sensor, with the time each came (the node's steady clock, s)."""

    pose: Pose | None = None
    pose_time: float = -math.inf
    ranges: np.ndarray = field(default_factory=lambda: np.full((4, 5), np.inf, np.float32))
    scan_time: np.ndarray = field(default_factory=lambda: np.full(4, -math.inf))
    scan_error: list[str | None] = field(default_factory=lambda: [None] * 4)  # a layout refused


@dataclass(frozen=True)
class StepRecord:
    """What observation k + 1 says (N = 1)."""

    episode: int
    step: int
    pose: Pose
    collided: bool
    moved: bool
    reached: bool
    terminated: bool
    truncated: bool
    learning: bool
    path_length: float
    collisions: int
    ranges: np.ndarray  # (4, 5) float32
    done: bool

    @property
    def final(self) -> bool:
        return self.terminated or self.truncated


@dataclass(frozen=True)
class Tick:
    forces: np.ndarray  # (4, 2) N, body-frame axes at each corner
    observation: StepRecord | None = None
    held: str | None = None  # why nothing moved on (stale sensors), for diagnostics
    request_reset: bool = False  # the node should ask the stand-in to reset (auto_reset)


class DriverCore:
    def __init__(self, settings: Settings, goal: Goal, start: Pose2D, motion: MotionModel) -> None:
        self.s = settings
        self.goal, self.start_pose, self.motion = goal, start, motion
        self.phase = Phase.IDLE
        self.k = -1  # index of the last observation published
        self.episode = -1
        self.step = 0
        self.path_length = 0.0
        self.collisions = 0
        self.last: StepRecord | None = None
        self.forces = ZERO
        self.expects_motion = False
        self.before: Pose | None = None
        self.ended_at = -math.inf  # when the pushes ended (applied, without settle periods)
        self.push_ticks = 0
        self.since = 0.0  # when the current phase began (silence, reset waits)
        self.reset_at = -math.inf
        self.warnings: list[str] = []  # one-line news for the node's log, taken by the node

    # -- inputs ---------------------------------------------------------------------------------
    def start(self, now: float) -> bool:
        if self.phase is not Phase.IDLE:
            return False
        self._enter(Phase.BEGIN, now)
        return True

    def on_command(self, push, force: float, now: float) -> str | None:
        """The command answering the last observation; a reason when it is not expected now."""
        if self.phase is not Phase.AWAIT_COMMAND:
            return f"no command expected now ({self.phase.value})"
        last = self.last
        if last.done:
            self._enter(Phase.FINISHED, now)
        elif last.final:
            self._enter(Phase.RESET, now)  # its pushes are ignored (the contract)
        else:
            self.forces = corner_forces(push, self.s.push_force, force)
            self.expects_motion = self.motion.expects_motion(push)
            self._enter(Phase.APPLY, now)
        return None

    def operator_reset(self, now: float, r: Readings) -> tuple[bool, str]:
        """The operator put the object back (the node's ~/reset_episode)."""
        if self.phase not in (Phase.RESET, Phase.RESET_CHECK):
            return False, f"no episode to reset: {self.phase.value}"
        held = self.stale(now, r)
        if held:
            return False, held
        far = self.away_from_start(r.pose)
        if far:
            return False, far
        self._enter(Phase.BEGIN, now)
        return True, f"episode {self.episode + 1} starts at the next control period"

    def reset_replied(self, now: float, ok: bool) -> None:
        """The stand-in's reset service answered: its pose from now on should be the start's."""
        if ok and self.phase is Phase.RESET:
            self.reset_at = now
            self._enter(Phase.RESET_CHECK, now)

    # -- the control period ---------------------------------------------------------------------
    def tick(self, now: float, r: Readings) -> Tick:
        phase = self.phase
        if phase in (Phase.IDLE, Phase.FINISHED, Phase.AWAIT_COMMAND):
            return Tick(ZERO)
        held = self.stale(now, r)
        if phase is Phase.RESET:
            return Tick(ZERO, request_reset=True)
        if phase is Phase.RESET_CHECK:
            return self._check_reset(now, r, held)
        if held:
            return Tick(ZERO, held=held)
        if phase is Phase.BEGIN:
            return Tick(ZERO, observation=self._begin(now, r))
        if phase is Phase.APPLY:
            self.before, self.ended_at, self.push_ticks = r.pose, now, 0
            self._enter(Phase.PUSHING, now)
        if self.phase is Phase.PUSHING:
            pushing, settling = self.s.push_periods, self.s.push_periods + self.s.settle_periods
            if self.push_ticks < settling:
                if self.push_ticks == pushing:
                    self.ended_at = now  # the first period without the pushes
                self.push_ticks += 1
                return Tick(self.forces if self.push_ticks <= pushing else ZERO)
            self._enter(Phase.OBSERVE, now)
        if r.pose_time <= self.ended_at:
            since = "ended" if self.s.settle_periods else "were applied"
            return Tick(ZERO, held=f"no {self.s.pose_label} since the pushes {since}")
        return Tick(ZERO, observation=self._observe(now, r))

    def silent_for(self, now: float) -> float:
        """Seconds the driver has waited for a command (0 when it is not waiting for one)."""
        return now - self.since if self.phase is Phase.AWAIT_COMMAND else 0.0

    # -- checks ---------------------------------------------------------------------------------
    def stale(self, now: float, r: Readings) -> str | None:
        """Why the sensors cannot be used now, or None."""
        limit = self.s.sensor_timeout
        if r.pose is None:
            return f"no {self.s.pose_label} yet"
        if now - r.pose_time > limit:
            return f"{self.s.pose_label} is {now - r.pose_time:.2f} s old (sensor_timeout {limit:g} s)"
        for i, label in enumerate(self.s.scan_labels):
            if r.scan_error[i]:
                return r.scan_error[i]
            age = now - r.scan_time[i]
            if not math.isfinite(age):
                return f"no scan on {label} yet"
            if age > limit:
                return f"scan on {label} is {age:.2f} s old (sensor_timeout {limit:g} s)"
        return None

    def away_from_start(self, pose: Pose) -> str | None:
        """Why the pose is not the scenario's start (start_tolerance 0: anywhere will do), or None."""
        if self.s.start_tolerance <= 0:
            return None
        start = self.start_pose
        distance = math.hypot(pose.x - start.x, pose.y - start.y)
        turn = abs(wrap(pose.theta - start.theta))
        if distance <= self.s.start_tolerance and turn <= self.s.start_turn_tolerance:
            return None
        return (f"the object is at ({pose.x:.3f}, {pose.y:.3f}, {pose.theta:+.3f} rad), {distance:.3f} and "
                f"{turn:.3f} rad from the start ({start.x:g}, {start.y:g}, {start.theta:+g} rad); tolerance "
                f"{self.s.start_tolerance:g} and {self.s.start_turn_tolerance:g} rad")

    # -- steps ----------------------------------------------------------------------------------
    def _enter(self, phase: Phase, now: float) -> None:
        self.phase, self.since = phase, now

    def _check_reset(self, now: float, r: Readings, held: str | None) -> Tick:
        if held:
            return Tick(ZERO, held=held)
        if r.pose_time <= self.reset_at:
            return Tick(ZERO, held=f"no {self.s.pose_label} since the reset")
        far = self.away_from_start(r.pose)
        if far:
            return Tick(ZERO, held=f"after the reset, {far}")
        return Tick(ZERO, observation=self._begin(now, r))

    def _begin(self, now: float, r: Readings) -> StepRecord:
        self.episode += 1
        self.step, self.path_length, self.collisions = 0, 0.0, 0
        if self.episode == 0:
            far = self.away_from_start(r.pose)
            if far:
                self.warnings.append(f"episode 0 starts where the object is: {far}")
        return self._publish(now, r, Outcome(False, False, False, 0.0), first=True)

    def _observe(self, now: float, r: Readings) -> StepRecord:
        out = decide(self.before, r.pose, self.expects_motion, self.goal, self.s.move_threshold,
                     self.s.turn_threshold)
        self.step += 1
        self.path_length += out.distance if out.moved else 0.0
        self.collisions += int(out.collided)
        return self._publish(now, r, out, first=False)

    def _publish(self, now: float, r: Readings, out: Outcome, first: bool) -> StepRecord:
        s = self.s
        reached = out.reached and not first
        truncated = not reached and self.step >= s.max_steps
        learning = self.episode < s.episodes
        done = (reached or truncated) and self.episode == s.episodes + s.eval_episodes - 1
        pose = Pose(r.pose.x, r.pose.y, wrap(r.pose.theta))
        self.last = StepRecord(self.episode, self.step, pose, out.collided and not first,
                               out.moved and not first, reached, reached, truncated, learning,
                               self.path_length, self.collisions, r.ranges.astype(np.float32).copy(), done)
        self.k += 1
        self._enter(Phase.AWAIT_COMMAND, now)
        return self.last
