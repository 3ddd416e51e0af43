"""PianoVecEnv: PianoMoverVectorEnv as a stable-baselines3 VecEnv (needs the deep-RL extra).

SB3 has its own VecEnv interface, not Gymnasium's VectorEnv: `step_wait` returns (obs, rewards, dones,
infos) with `infos` a list of dicts, and a copy whose episode ended is reset in the same step (its
final observation in `infos[i]["terminal_observation"]`, `infos[i]["TimeLimit.truncated"]` when it was
cut by max_episode_steps rather than reaching the goal). Gymnasium's NEXT_STEP autoreset would waste a
step per episode and hand SB3 a transition it does not expect, so this adapter resets the ended copies
at once through `PianoMoverVectorEnv.reset_copies`. All copies stay in one process, stepped by the
compiled batch kernel.

Every ended episode is recorded (`episodes`: one dict per episode, in the order they ended, with the
fields of piano_gym.baseline_rl.EPISODE_FIELDS: its length, collisions, whether it reached the goal, the
centre's path length, the final distance to the goal, the return, the env steps of all copies and the
wall time when it ended), and `infos[i]["episode"]` carries SB3's Monitor fields
(r, l, t) so SB3's own logger shows ep_rew_mean and ep_len_mean.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from .vector import PianoMoverVectorEnv


class PianoVecEnv(VecEnv):
    """SB3 VecEnv over `PianoMoverVectorEnv(scenario, num_envs, **options)` (or over a given one)."""

    def __init__(self, scenario: Any = "open", num_envs: int = 1, *, venv: PianoMoverVectorEnv | None = None,
                 **options: Any):
        self.venv = venv if venv is not None else PianoMoverVectorEnv(scenario, num_envs, **options)
        venv = self.venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: np.ndarray | None = None
        self._returns = np.zeros(self.num_envs)
        self.env_steps = 0  # steps taken by all copies together since the first reset
        self.episodes: list[dict[str, Any]] = []
        self.start_time = time.perf_counter()

    # -- the VecEnv interface ------------------------------------------------------------------

    def reset(self) -> np.ndarray:
        seed = self._seeds[0] if self._seeds and self._seeds[0] is not None else None
        obs, _ = self.venv.reset(seed=seed)
        self._reset_seeds()
        self._returns[:] = 0.0
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        venv = self.venv
        obs, rewards, terminated, truncated, info = venv.step(self._actions)
        self.env_steps += self.num_envs
        self._returns += rewards
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            now = time.perf_counter() - self.start_time
            distance = venv.encoder.distance(venv.state[:, 0], venv.state[:, 1])
            for c in np.flatnonzero(dones):
                record = {"episode": len(self.episodes), "copy": int(c), "steps": int(info["steps"][c]),
                          "collisions": int(info["collisions"][c]), "reached": int(bool(terminated[c])),
                          "path_length": float(info["path_length"][c]),
                          "final_distance": float(distance[c]), "return": float(self._returns[c]),
                          "env_steps": self.env_steps, "wall_time_s": now}
                self.episodes.append(record)
                infos[c] = {"terminal_observation": obs[c].copy(),
                            "TimeLimit.truncated": bool(truncated[c] and not terminated[c]),
                            "episode": {"r": record["return"], "l": record["steps"], "t": round(now, 6)}}
            self._returns[dones] = 0.0
            obs = venv.reset_copies(dones)
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        # the copies share one set of options: every copy's attribute is the vector env's
        return [getattr(self.venv, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        raise NotImplementedError(f"PianoVecEnv has no per-copy env to call {method_name!r} on")

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def get_images(self) -> Sequence[np.ndarray | None]:
        frames = self.venv.render()
        return list(frames) if frames is not None else [None] * self.num_envs

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)
