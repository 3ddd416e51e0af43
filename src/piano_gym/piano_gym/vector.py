"""PianoMoverVectorEnv: N copies of the world in one process, stepped by piano_sim's compiled kernel.

The copies' poses and episode counters are arrays; one call of `vec_env.step_copies` (PianoEnv.step's
arithmetic compiled over the batch, the one `--envs N` uses) steps them all, so N copies cost one Python
call per step, not N environments. Autoreset is Gymnasium 1.x's NEXT_STEP: the step after a copy's
episode ended resets it (its action is ignored; reward 0, not terminated, not truncated), exactly as
SyncVectorEnv over N PianoMoverEnv does (test_gym checks this bit for bit).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from piano_sim.env import PianoEnv
from piano_sim.vec_env import kernel_args, step_copies
from piano_sim.world import Scenario

from .env import RENDER_MODES, action_space, make_config, to_joint
from .observation import Encoder, observation_space
from .render import DEFAULT_SIZE, Renderer

INFO_KEYS = ("collided", "moved", "reached", "steps", "collisions", "path_length")


class PianoMoverVectorEnv(VectorEnv):
    """`num_envs` copies of PianoMoverEnv(scenario, ...) with the same options (see PianoMoverEnv).

    Infos are Gymnasium's vector form: info[key] an array over copies and info["_" + key] its mask
    (always all True: every copy reports every key at every step)."""

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 30,
                "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, scenario: str | Path | Scenario = "open", num_envs: int = 1, *,
                 action_mode: str = "joint", reward: str = "sparse", max_episode_steps: int | None = None,
                 render_mode: str | None = None,
                 render_size: int = DEFAULT_SIZE):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.config = config = make_config(scenario, action_mode, reward, max_episode_steps, render_mode,
                                           render_size)
        self.scenario = config.scenario
        self.num_envs = int(num_envs)
        self.action_mode, self.reward_mode, self.render_mode = action_mode, reward, render_mode
        self.max_episode_steps = config.max_episode_steps
        self.core = PianoEnv(config.scenario, config.params)  # holds the world; the copies are arrays
        self._world, self._motion = kernel_args(self.core)
        self.encoder = Encoder(config.scenario, config.params.sensor_range, config.max_episode_steps, reward)
        self.single_action_space = action_space(action_mode)
        self.single_observation_space = observation_space()
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        start = config.scenario.start
        self._start = np.array([start.x, start.y, start.theta], dtype=np.float64)
        self._start_ranges = self.core.reset()[0].ranges.astype(np.float32)  # the reset is deterministic
        self.state = np.zeros((self.num_envs, 3))  # x, y, theta
        self.stats = np.zeros((self.num_envs, 3))  # steps, collisions, path length
        self.ranges = np.zeros((self.num_envs, 4, 5), dtype=np.float32)
        self._flags = np.zeros((self.num_envs, 5), dtype=np.bool_)  # collided, moved, reached, term, trunc
        self._done = np.zeros(self.num_envs, dtype=np.bool_)
        self._started = False
        self._renderer: Renderer | None = None

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """All copies to the start (the world is deterministic; seed seeds np_random, options are ignored)."""
        super().reset(seed=seed[0] if isinstance(seed, list | tuple) else seed)
        everyone = np.ones(self.num_envs, dtype=np.bool_)
        self._reset(everyone)
        self._started = True
        return self._observe(), self._infos()

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("step() before reset()")
        joints = to_joint(self.action_mode, actions)
        if len(joints) != self.num_envs or ((joints < 0) | (joints >= len(self._motion[3]))).any():
            raise ValueError(f"actions {actions!r} are not in {self.action_space}")
        resetting = self._done.copy()
        going = np.flatnonzero(~resetting)
        before = self.encoder.distance(self.state[:, 0], self.state[:, 1])
        flags = np.zeros((len(going), 5), dtype=np.bool_)
        ranges = np.empty((len(going), 4, 5))
        if len(going):
            step_copies(*self._world, *self._motion, going.astype(np.int64),
                        np.ascontiguousarray(joints[going]), self.state, self.stats, flags, ranges)
        self._flags[going] = flags
        self.ranges[going] = ranges.astype(np.float32)  # as PianoEnv.observe casts its float64 ranges
        self._reset(resetting)
        after = self.encoder.distance(self.state[:, 0], self.state[:, 1])
        f = self._flags
        rewards = self.encoder.reward(f[:, 2], f[:, 0], before, after)
        rewards[resetting] = 0.0
        terminated, truncated = f[:, 3].copy(), f[:, 4].copy()
        self._done = terminated | truncated
        return self._observe(), rewards, terminated, truncated, self._infos()

    def reset_copies(self, mask: np.ndarray) -> np.ndarray:
        """Reset the masked copies to the start now (not at their next step) and return every copy's
        observation (n, 26): the immediate autoreset of SB3's VecEnv (piano_gym.sb3_vec). The other
        copies are untouched; a reset copy's next step is an ordinary step from the start."""
        mask = np.asarray(mask, dtype=np.bool_)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"mask must have shape ({self.num_envs},), got {mask.shape}")
        if not self._started:
            raise RuntimeError("reset_copies() before reset()")
        self._reset(mask)
        return self._observe()

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One frame per copy, as SyncVectorEnv's render of rgb_array envs."""
        if self.render_mode is None:
            gym.logger.warn("render() without a render_mode: pass render_mode='rgb_array' to the constructor")
            return None
        if self._renderer is None:
            core = self.core
            self._renderer = Renderer(self.scenario, core.corners, core.ray_angles, core.params.sensor_range,
                                      self.config.render_size)
        return tuple(self._renderer.frame(*self.state[c], self.ranges[c]) for c in range(self.num_envs))

    def _reset(self, mask: np.ndarray) -> None:
        self.state[mask] = self._start
        self.stats[mask] = 0.0
        self.ranges[mask] = self._start_ranges
        self._flags[mask] = False
        self._done[mask] = False

    def _observe(self) -> np.ndarray:
        return self.encoder.observe(self.state[:, 0], self.state[:, 1], self.state[:, 2], self.ranges)

    def _infos(self) -> dict[str, Any]:
        f, stats = self._flags, self.stats
        values = {"collided": f[:, 0].copy(), "moved": f[:, 1].copy(), "reached": f[:, 2].copy(),
                  "steps": stats[:, 0].astype(np.int64), "collisions": stats[:, 1].astype(np.int64),
                  "path_length": stats[:, 2].copy()}
        mask = np.ones(self.num_envs, dtype=np.bool_)
        return {**values, **{f"_{key}": mask.copy() for key in INFO_KEYS}}
