"""What a learner sees and is paid: the flat observation vector and the two rewards.

Observation (float32, 26 values, every one in [-1, 1]; `LAYOUT` names the slices):
- ranges [0:20]: corner i's ray j at 5 i + j (corners counter-clockwise from (+a, +b), rays at -90, -45,
  0, 45, 90 degrees from the corner's outward diagonal), divided by the sensor range (30): inf (nothing
  within range) is capped to 1.0, so a hit at exactly the sensor range reads the same as none.
- pose [20:24]: x and y of the centre as fractions of the map (0 = origin edge, 1 = far edge), cos theta,
  sin theta.
- goal [24:26]: the goal centre relative to the object's centre in its body frame (x along the long side),
  divided by the map's diagonal.

Everything is computed from the simulator's float32 ranges and float64 pose by one compiled loop for one
copy or a batch, so a vector env's rows equal separate envs' observations bit for bit (and a single env's
step costs little beyond PianoEnv's).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from gymnasium import spaces

from piano_sim.world import Scenario

N_RANGES = 20
LAYOUT: dict[str, slice] = {"ranges": slice(0, 20), "pose": slice(20, 24), "goal": slice(24, 26)}
OBS_SIZE = 26
REWARDS = ("sparse", "dense")


def observation_space() -> spaces.Box:
    low = np.full(OBS_SIZE, -1.0, dtype=np.float32)
    low[LAYOUT["ranges"]] = 0.0
    low[20:22] = 0.0  # the centre never leaves the map
    return spaces.Box(low=low, high=np.ones(OBS_SIZE, dtype=np.float32), dtype=np.float32)


class Encoder:
    """Observations and rewards of one scenario, for a batch of copies (arrays of shape (n,))."""

    def __init__(self, scenario: Scenario, sensor_range: float, max_steps: int, reward: str):
        world, goal = scenario.map, scenario.goal
        self.sensor_range = np.float32(sensor_range)
        self.origin = (world.origin_x, world.origin_y)
        self.extent = (world.width, world.height)
        self.diagonal = math.hypot(world.width, world.height)
        self.goal = (goal.x, goal.y)
        start = scenario.start
        self.start_distance = max(math.hypot(goal.x - start.x, goal.y - start.y), 1e-9)
        self.penalty = -1.0 / max_steps  # the paper's r = -1 / (max step number), as trainer and experiment
        self.dense = reward == "dense"

    def observe(self, x: np.ndarray, y: np.ndarray, theta: np.ndarray, ranges32: np.ndarray) -> np.ndarray:
        """(n, 26) float32 from the poses (n,) and the simulator's float32 ranges (n, 4, 5)."""
        out = np.empty((len(x), OBS_SIZE), dtype=np.float32)
        _observe_rows(x, y, theta, ranges32.reshape(len(x), N_RANGES), self.sensor_range, *self.origin,
                      *self.extent, *self.goal, self.diagonal, out)
        return out

    def distance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.hypot(self.goal[0] - x, self.goal[1] - y)

    def reward(self, reached: np.ndarray, collided: np.ndarray, before: np.ndarray,
               after: np.ndarray) -> np.ndarray:
        """sparse: +1 on reaching the goal, the penalty on a collision, else 0. dense: sparse plus the
        progress toward the goal (centre distance, straight line) as a fraction of the start's distance,
        a potential-based shaping: an episode's shaping sums to (d_start - d_end) / d_start."""
        reward = np.where(reached, 1.0, np.where(collided, self.penalty, 0.0))
        if self.dense:
            reward = reward + (before - after) / self.start_distance
        return reward


@numba.njit(cache=True, nogil=True)
def _observe_rows(x, y, theta, ranges, sensor_range, origin_x, origin_y, width, height, goal_x, goal_y,
                  diagonal, out):
    for n in range(x.shape[0]):
        for k in range(ranges.shape[1]):
            out[n, k] = min(ranges[n, k], sensor_range) / sensor_range  # inf -> 1
        c, s = math.cos(theta[n]), math.sin(theta[n])
        out[n, 20] = (x[n] - origin_x) / width
        out[n, 21] = (y[n] - origin_y) / height
        out[n, 22], out[n, 23] = c, s
        dx, dy = goal_x - x[n], goal_y - y[n]
        out[n, 24] = (c * dx + s * dy) / diagonal  # world -> body frame: rotate by -theta
        out[n, 25] = (c * dy - s * dx) / diagonal
