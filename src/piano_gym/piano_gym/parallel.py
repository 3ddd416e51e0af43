"""PianoMoverParallelEnv: the four corners as PettingZoo agents, seeing what the paper's corners see.

Agent corner_i (i = 0..3, counter-clockwise from the body-frame corner (+a, +b)) picks its push
Discrete(4) (0..3 = pi/4, 3pi/4, -3pi/4, -pi/4 in the body frame) and observes MultiDiscrete([6]*5 + [2]):
its five range levels (piano_contract.encoding.quantise: 0 = touching ... 5 = nothing within range) and
the bit it hears, 1 when any other corner senses an obstacle closer than the top level (peer_bits). That
is the state of the project's corner learners (15,552 states). The corners know nothing of the goal; the
team reward (PianoMoverEnv's, sparse or dense) goes to all four. `state()` is PianoMoverEnv's flat
observation (pose and goal included), for centralised critics.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from piano_contract.encoding import obstacle_bits, peer_bits, quantise
from piano_sim.physics import N_CORNER_ACTIONS, N_CORNERS, encode_joint_action
from piano_sim.world import Scenario

from .env import PianoMoverEnv
from .observation import observation_space
from .render import DEFAULT_SIZE

AGENTS = tuple(f"corner_{i}" for i in range(N_CORNERS))


class PianoMoverParallelEnv(ParallelEnv):
    """Options as PianoMoverEnv's (no action_mode: each agent has its own push)."""

    metadata = {"name": "piano_mover_v0", "render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, scenario: str | Path | Scenario = "open", *, reward: str = "sparse",
                 max_episode_steps: int | None = None, render_mode: str | None = None,
                 render_size: int = DEFAULT_SIZE):
        self.env = PianoMoverEnv(scenario, action_mode="joint", reward=reward,
                                 max_episode_steps=max_episode_steps, render_mode=render_mode,
                                 render_size=render_size)
        self.render_mode = render_mode
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        params = self.env.core.params
        self._levels, self._range = params.sensor_levels, params.sensor_range
        self._observation_space = spaces.MultiDiscrete([self._levels] * 5 + [2])
        self._action_space = spaces.Discrete(N_CORNER_ACTIONS)
        self.state_space = observation_space()
        self._state: np.ndarray | None = None

    @functools.cache  # noqa: B019 - PettingZoo wants the same object per agent
    def observation_space(self, agent: str) -> spaces.MultiDiscrete:
        return self._observation_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Discrete:
        return self._action_space

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        self._state, info = self.env.reset(seed=seed, options=options)
        self.agents = list(AGENTS)
        return self._observations(), {a: dict(info) for a in self.agents}

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("step() after the episode ended: reset() first")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for {', '.join(missing)}: every corner pushes every step")
        joint = encode_joint_action([int(actions[a]) for a in AGENTS])
        self._state, reward, terminated, truncated, info = self.env.step(joint)
        agents = self.agents
        observations = self._observations()
        result = (observations, dict.fromkeys(agents, reward), dict.fromkeys(agents, terminated),
                  dict.fromkeys(agents, truncated), {a: dict(info) for a in agents})
        if terminated or truncated:
            self.agents = []
        return result

    def state(self) -> np.ndarray:
        if self._state is None:
            raise RuntimeError("state() before reset()")
        return self._state.copy()

    def render(self) -> np.ndarray | None:
        return self.env.render()

    def close(self) -> None:
        self.env.close()

    def _observations(self) -> dict[str, np.ndarray]:
        levels = quantise(self.env.ranges, self._range, self._levels)  # (4, 5)
        heard = peer_bits(obstacle_bits(levels, self._levels))
        return {a: np.append(levels[i], heard[i]).astype(np.int64) for i, a in enumerate(AGENTS)}
