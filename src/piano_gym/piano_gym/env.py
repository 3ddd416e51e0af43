"""PianoMoverEnv: the simulator core (piano_sim.env.PianoEnv) as a Gymnasium environment.

One step is one joint push of the four corners; the physics, the swept collision and the rays are
PianoEnv's, unchanged. Spaces, rewards and the observation layout: observation.py and docs/gym.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from piano_sim.env import PianoEnv
from piano_sim.params import SimParams, scenario_sim_params
from piano_sim.physics import N_CORNER_ACTIONS, N_CORNERS, N_JOINT_ACTIONS
from piano_sim.world import Scenario, load

from .observation import REWARDS, Encoder, observation_space
from .render import DEFAULT_SIZE, Renderer

ACTION_MODES = ("joint", "corners")
RENDER_MODES = ("rgb_array",)
CORNER_DIGITS = N_CORNER_ACTIONS ** np.arange(N_CORNERS)  # joint j = sum a_i 4^i (physics.py)


@dataclass(frozen=True)
class Config:
    """The constructor's options, checked once; shared by the single, vector and parallel envs."""

    scenario: Scenario
    action_mode: str
    reward: str
    max_episode_steps: int
    render_mode: str | None
    render_size: int

    @property
    def params(self) -> SimParams:
        return scenario_sim_params(self.scenario, self.max_episode_steps)  # the scenario's step and range


def make_config(scenario: str | Path | Scenario, action_mode: str, reward: str, max_episode_steps: int | None,
                render_mode: str | None, render_size: int) -> Config:
    """Raise ValueError with a one-line reason for a bad option (a bad scenario: piano_sim's WorldError)."""
    if action_mode not in ACTION_MODES:
        raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
    if reward not in REWARDS:
        raise ValueError(f"reward must be one of {REWARDS}, got {reward!r}")
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be None or one of {RENDER_MODES}, got {render_mode!r}")
    steps = SimParams().max_steps if max_episode_steps is None else max_episode_steps
    if isinstance(steps, bool) or not isinstance(steps, int | np.integer) or steps < 1:
        raise ValueError(f"max_episode_steps must be a positive integer, got {max_episode_steps!r}")
    if isinstance(render_size, bool) or not isinstance(render_size, int | np.integer) or render_size < 1:
        raise ValueError(f"render_size must be a positive integer, got {render_size!r}")
    if not isinstance(scenario, Scenario):
        if not isinstance(scenario, str | Path):
            raise ValueError(f"scenario must be a shipped world's name, a path or a Scenario, "
                             f"got {scenario!r}")
        scenario = load(scenario)
    return Config(scenario, action_mode, reward, int(steps), render_mode, int(render_size))


def action_space(mode: str) -> spaces.Space:
    if mode == "joint":
        return spaces.Discrete(N_JOINT_ACTIONS)
    return spaces.MultiDiscrete([N_CORNER_ACTIONS] * N_CORNERS)


def to_joint(mode: str, action: Any) -> np.ndarray:
    """Joint action indices (n,) from a batch of actions of the mode (n,) or (n, 4)."""
    action = np.asarray(action, dtype=np.int64)
    return action.reshape(-1) if mode == "joint" else action.reshape(-1, N_CORNERS) @ CORNER_DIGITS


def info_of(collided: bool, moved: bool, reached: bool, steps: int, collisions: int,
            path_length: float) -> dict[str, Any]:
    """Same keys after reset and step, so a vector env's info arrays are full every step. The step's
    flags, then the episode's counts so far (path_length: the centre's travel in world units)."""
    return {"collided": bool(collided), "moved": bool(moved), "reached": bool(reached), "steps": int(steps),
            "collisions": int(collisions), "path_length": float(path_length)}


class PianoMoverEnv(gym.Env[np.ndarray, Any]):
    """Move the 40 x 20 rectangle from the scenario's start into its goal square.

    Args:
        scenario: a shipped world ("open", "room", "mouse", "pteranodon", "rooms"), a scenario YAML path,
            or a loaded piano_sim Scenario.
        action_mode: "joint" (Discrete(256), j = sum a_i 4^i) or "corners" (MultiDiscrete([4, 4, 4, 4])).
        reward: "sparse" (the paper's) or "dense" (sparse plus progress toward the goal).
        max_episode_steps: truncation after this many steps (default 5,000, the paper's).
        render_mode: None or "rgb_array"; render_size: pixels of the map's longer side.

    The world is deterministic: the start is the scenario's, the seed only seeds `np_random` (the
    action space is seeded by the caller, as in Gymnasium). `reset` accepts and ignores options.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 30}

    def __init__(self, scenario: str | Path | Scenario = "open", *, action_mode: str = "joint",
                 reward: str = "sparse", max_episode_steps: int | None = None, render_mode: str | None = None,
                 render_size: int = DEFAULT_SIZE):
        self.config = config = make_config(scenario, action_mode, reward, max_episode_steps, render_mode,
                                           render_size)
        self.scenario = config.scenario
        self.core = PianoEnv(config.scenario, config.params)
        self.encoder = Encoder(config.scenario, config.params.sensor_range, config.max_episode_steps, reward)
        self.action_mode, self.reward_mode, self.render_mode = action_mode, reward, render_mode
        self.max_episode_steps = config.max_episode_steps
        self.action_space = action_space(action_mode)
        self.observation_space = observation_space()
        self._renderer: Renderer | None = None
        self._ranges = np.full((4, 5), np.inf, dtype=np.float32)
        self._started = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        sim_obs, _ = self.core.reset(seed=seed)
        self._started = True
        return self._observe(sim_obs.ranges), info_of(False, False, False, 0, 0, 0.0)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("step() before reset()")
        joint = self._joint(action)
        core = self.core
        pose = np.array([[core.x, core.y], [0.0, 0.0]])  # before and after, for the dense reward
        sim_obs, _, terminated, truncated, step = core.step(joint)
        pose[1] = core.x, core.y
        distance = self.encoder.distance(pose[:, 0], pose[:, 1])
        reward = self.encoder.reward(np.array([step.reached]), np.array([step.collided]), distance[:1],
                                     distance[1:])
        stats = core.stats
        info = info_of(step.collided, step.moved, step.reached, stats.steps, stats.collisions,
                       stats.path_length)
        if terminated or truncated:
            self._started = False  # Gymnasium: reset before stepping again
        return self._observe(sim_obs.ranges), float(reward[0]), bool(terminated), bool(truncated), info

    def _joint(self, action: Any) -> int:
        joint = self.action_mode == "joint"
        if joint and isinstance(action, int | np.integer) and 0 <= action < N_JOINT_ACTIONS:
            return int(action)  # the common case, without the space's checks
        if not self.action_space.contains(action if joint else np.asarray(action, dtype=np.int64)):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        return int(to_joint(self.action_mode, action)[0])

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() without a render_mode: pass render_mode='rgb_array' to the constructor")
            return None
        return self.renderer().frame(self.core.x, self.core.y, self.core.theta, self._ranges)

    def renderer(self) -> Renderer:
        if self._renderer is None:
            core = self.core
            self._renderer = Renderer(self.scenario, core.corners, core.ray_angles, core.params.sensor_range,
                                      self.config.render_size)
        return self._renderer

    @property
    def pose(self) -> tuple[float, float, float]:
        """The object's (x, y, theta) in world units and radians."""
        return self.core.x, self.core.y, self.core.theta

    @property
    def ranges(self) -> np.ndarray:
        """The last observation's 20 raw ranges (4, 5), float32, inf = nothing within range."""
        return self._ranges.copy()

    def _observe(self, ranges32: np.ndarray) -> np.ndarray:
        self._ranges = np.asarray(ranges32, dtype=np.float32)
        core = self.core
        pose = np.array([[core.x], [core.y], [core.theta]])
        return self.encoder.observe(pose[0], pose[1], pose[2], self._ranges[None])[0]
