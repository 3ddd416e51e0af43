"""The simulator core: one episode of the piano mover, in the Gymnasium style.

`reset(seed=...)` puts the object at the scenario's start; `step(joint_action)` applies the
quasi-static motion of physics.py unless the swept rectangle would touch an obstacle or leave
the map, in which case the object stays and the step counts as a collision. It returns
(observation, reward, terminated, truncated, info): reward 1 on reaching the goal square,
terminated when the centre is inside it, truncated after max_steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from piano_contract.encoding import RAY_OFFSETS

from . import collision
from .params import SimParams
from .physics import PUSH_ANGLES, JointActionTable, corner_positions, joint_action_table
from .world import Scenario


@dataclass
class Observation:
    """What the simulator publishes each step."""

    x: float
    y: float
    theta: float
    ranges: np.ndarray  # (4, 5) float32 metres-equivalent world units, inf = nothing in range
    step: int


@dataclass
class StepInfo:
    collided: bool  # the motion was blocked; the object did not move
    moved: bool  # the pose changed
    reached: bool
    distance: float  # centre translation of this step


@dataclass
class EpisodeStats:
    steps: int = 0
    collisions: int = 0
    path_length: float = 0.0
    reached: bool = False


class PianoEnv:
    """The world, the object and its sensors. Deterministic: the seed only names the episode."""

    def __init__(self, scenario: Scenario, params: SimParams = SimParams()):
        params.validate()
        self.scenario = scenario
        self.params = params
        self.table: JointActionTable = joint_action_table(scenario.object, params.step_length)
        world = scenario.map
        self._grid = (world.occupied, collision.clearance_map(world), world.resolution, world.origin_x,
                      world.origin_y)
        self._boundary = collision.boundary_samples(scenario.object, world.resolution)
        self._chunks = collision.boundary_chunks(self._boundary)
        self._reach = float(np.hypot(self._boundary[:, 0], self._boundary[:, 1]).max())
        self.corners = np.ascontiguousarray(corner_positions(scenario.object), dtype=np.float64)
        self.ray_angles = np.ascontiguousarray(PUSH_ANGLES[:, None] + RAY_OFFSETS[None, :])
        self._ranges = np.empty((4, len(RAY_OFFSETS)), dtype=np.float64)
        # Python floats of the table: indexing numpy scalars costs more than the physics itself.
        self._motions = [(float(tx), float(ty), float(r), bool(m)) for (tx, ty), r, m
                         in zip(self.table.translation, self.table.rotation, self.table.moves, strict=True)]
        self.x = self.y = self.theta = 0.0
        self.stats = EpisodeStats()

    # -- Gymnasium-style API -----------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Observation, dict]:
        start = self.scenario.start
        self.x, self.y, self.theta = float(start.x), float(start.y), float(start.theta)
        self.stats = EpisodeStats()
        return self.observe(), {"seed": seed}

    def step(self, joint_action: int) -> tuple[Observation, float, bool, bool, StepInfo]:
        if not 0 <= joint_action < len(self._motions):
            raise ValueError(f"joint action {joint_action} outside 0..{len(self._motions) - 1}")
        bx, by, dtheta, moves = self._motions[joint_action]
        c, s = math.cos(self.theta), math.sin(self.theta)
        dx, dy = c * bx - s * by, s * bx + c * by
        collided = moves and collision.sweep_blocked(*self._grid, self._boundary, self._chunks, self._reach,
                                                     self.x, self.y, self.theta, dx, dy, dtheta,
                                                     collision.SAMPLE_SPACING)
        moved = moves and not collided
        distance = 0.0
        if moved:
            self.x += dx
            self.y += dy
            self.theta = _wrap(self.theta + dtheta)
            distance = math.hypot(dx, dy)
        stats = self.stats
        stats.steps += 1
        stats.collisions += int(collided)
        stats.path_length += distance
        reached = self.scenario.goal.contains(self.x, self.y)
        stats.reached = reached
        truncated = not reached and stats.steps >= self.params.max_steps
        info = StepInfo(collided=collided, moved=moved, reached=reached, distance=distance)
        return self.observe(), (1.0 if reached else 0.0), reached, truncated, info

    # -- sensing -----------------------------------------------------------------------
    def observe(self) -> Observation:
        collision.cast_rays(*self._grid, self.corners, self.ray_angles, self.x, self.y, self.theta,
                            self.params.sensor_range, self._ranges)
        return Observation(self.x, self.y, self.theta, self._ranges.astype(np.float32), self.stats.steps)

    def footprint(self) -> np.ndarray:
        """World-frame corners (4, 2) of the object now."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        rot = np.array([[c, -s], [s, c]])
        return self.corners @ rot.T + np.array([self.x, self.y])


def _wrap(angle: float) -> float:
    """Angle in [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
