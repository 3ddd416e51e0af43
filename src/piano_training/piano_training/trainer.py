"""Training in one process: the simulator core and the three kinds of agent, step by step.

One step, in the order the node graph runs it (docs/interfaces.md):
  1. the simulator observes: pose and the 4 x 5 ranges;
  2. each corner quantises its ranges, tells its bit, hears its peers' bits, and proposes the
     Q-values of its four actions in its state;
  3. the training agent indicates a direction from the pose;
  4. the intermediate agent picks the joint action;
  5. the simulator steps; the corners, the training agent and the intermediate agent learn
     from the outcome.
Training episodes learn online with greedy policies; evaluation episodes freeze the tables.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from intermediate_agent.registry import make_intermediate_agent
from learning_agents.qlearning import CornerLearner, update_corners
from learning_agents.qlearning import corner_states as corner_states_kernel
from piano_sim.env import PianoEnv
from piano_sim.vec_env import kernel_args
from piano_sim.world import Scenario
from training_agent.registry import make_training_agent
from training_agent.td import Grid

from . import fused_planner
from .batch_run import train_batch
from .fused import FusedLoop, can_fuse
from .options import RunConfig, run_config
from .results import EpisodeResult, advance, progress_bar, summarise, write_outputs
from .tables import load_into


class Agents:
    """The six agents of the paper's architecture, as plain objects."""

    def __init__(self, scenario: Scenario, env: PianoEnv, config: RunConfig):
        world = scenario.map
        self.learners = [CornerLearner(i, config.learner) for i in range(4)]
        grid = Grid(world.origin_x, world.origin_y, world.width, world.height, config.training.cell_size)
        self.training = make_training_agent(config.training_agent, grid, config.training, config.seed)
        self.intermediate = make_intermediate_agent(config.intermediate_agent, env.table, config.intermediate,
                                                    config.seed)

    def set_learning(self, on: bool) -> None:
        self.training.learning = on
        self.intermediate.learning = on

    def q_tables(self) -> list[np.ndarray]:
        return [learner.q for learner in self.learners]

    def load(self, path: str | Path, *, parts: str = "all") -> dict[str, Any]:
        """Start from a saved tables file; parts = 'all' or 'corners' (e.g. from another world)."""
        return load_into(path, self.learners, self.training, self.intermediate, parts)


class InProcessRun:
    """A run of episodes with the simulator core and the agents in this process."""

    def __init__(self, scenario: Scenario, config: RunConfig | None = None, *, compiled: bool = True):
        """compiled: run the paper's agents in the fused compiled loop (piano_training.fused); False keeps
        the step-by-step loop below, the reference it is tested against. Without a config: the options'
        defaults on the scenario's lengths (piano_sim.lengths)."""
        config = config or run_config({}, scenario)
        config.validate()
        self.scenario = scenario
        self.config = config
        self.env = PianoEnv(scenario, config.sim_params())
        self.agents = Agents(scenario, self.env, config)
        self.total_steps = 0
        self.compiled = compiled
        self._fused: tuple[tuple, FusedLoop] | None = None  # (what it was built from, the loop)

    def __getstate__(self) -> dict[str, Any]:
        """Copies and pickles leave the fused loop out (it holds numba's typed lists): built again."""
        state = self.__dict__.copy()
        state["_fused"] = None
        return state

    def _fused_loop(self) -> FusedLoop:
        """The one-copy fused loop over the agents as they are now (rebuilt if one was replaced)."""
        agents = self.agents
        key = (*(id(learner.q) for learner in agents.learners), id(agents.training), id(agents.intermediate),
               id(agents.training.rng), id(agents.intermediate.rng))
        if self._fused is None or self._fused[0] != key:
            loop = FusedLoop(*kernel_args(self.env), agents.learners, [agents.training],
                             [agents.intermediate], 1, self.config.max_steps)
            self._fused = (key, loop)
        return self._fused[1]

    def corner_states(self, ranges: np.ndarray) -> list[int]:
        """The four corners' states at once: the same functions each corner node applies to its own
        (quantise, obstacle_bits, peer_bits, state_index), in one compiled pass."""
        p = self.config.learner
        out = np.empty(4, dtype=np.int64)
        corner_states_kernel(np.asarray(ranges, dtype=np.float32), (p.sensor_levels - 1) / p.sensor_range,
                             p.sensor_levels, out)
        return out.tolist()

    def run_episode(self, episode: int, *, learning: bool = True, keep_path: bool = False,
                    on_step: Callable[[int, int, tuple[float, float, float], int], None] | None = None
                    ) -> EpisodeResult:
        env, agents = self.env, self.agents
        learners, training, intermediate = agents.learners, agents.training, agents.intermediate
        if self.compiled and can_fuse(learners, training, intermediate):
            return self._fused_episode(episode, learning, keep_path, on_step)
        if self.compiled and fused_planner.can_fuse(learners, training, intermediate):
            return fused_planner.run_episode(self, episode, learning, keep_path, on_step)
        corner_actions = env.table.corner_actions
        agents.set_learning(learning)
        started = time.perf_counter()
        obs, _ = env.reset(seed=self.config.seed + episode)
        training.begin_episode()
        intermediate.begin_episode()
        poses = [(obs.x, obs.y, obs.theta)] if keep_path else None
        actions = [] if keep_path else None
        # Fast path: the corners' proposals are read in place from their Q tables by the intermediate
        # agent's kernel, and the four Q updates of a step run in one kernel; the same values as
        # action_values / choose / update (learning_agents.qlearning, test_speed_equivalence).
        p = self.config.learner
        scale, levels = (p.sensor_levels - 1) / p.sensor_range, p.sensor_levels
        lp = learners[0].params
        tables = tuple(learner.q for learner in learners)
        fast = (all(learner.params == lp for learner in learners)
                and all(q.dtype == np.float64 and q.flags.c_contiguous for q in tables))
        actions_of = [np.ascontiguousarray(row, dtype=np.int64) for row in corner_actions]
        alpha, gamma, penalty = lp.alpha, lp.gamma, lp.penalty
        states, next_states = np.empty(4, dtype=np.int64), np.empty(4, dtype=np.int64)
        corner_states_kernel(np.asarray(obs.ranges, dtype=np.float32), scale, levels, states)
        proposals = np.empty((4, 4))
        choose_from_tables, choose = intermediate.choose_from_tables, intermediate.choose
        direction_of, training_update, observe = training.direction, training.update, intermediate.observe
        set_pose = intermediate.set_pose
        step = env.step
        while True:
            direction = direction_of(obs.x, obs.y)
            set_pose(obs.x, obs.y, obs.theta)
            if fast:
                joint = choose_from_tables(tables, states, direction, obs.theta)
            else:
                for i, learner in enumerate(learners):
                    proposals[i] = learner.action_values(int(states[i]))
                joint = choose(proposals, direction, obs.theta)
            next_obs, _, terminated, truncated, info = step(joint)
            corner_states_kernel(np.asarray(next_obs.ranges, dtype=np.float32), scale, levels, next_states)
            if learning:
                if fast:
                    update_corners(tables, states, actions_of[joint], next_states, info.collided, info.moved,
                                   alpha, gamma, penalty)
                else:
                    for i, learner in enumerate(learners):
                        learner.update(int(states[i]), int(corner_actions[joint, i]), int(next_states[i]),
                                       collided=info.collided, moved=info.moved)
            training_update(obs.x, obs.y, next_obs.x, next_obs.y, reached=info.reached,
                            collided=info.collided, moved=info.moved)
            observe(joint, info.moved)
            if on_step is not None:
                on_step(episode, env.stats.steps, (next_obs.x, next_obs.y, next_obs.theta), joint)
            if keep_path:
                poses.append((next_obs.x, next_obs.y, next_obs.theta))
                actions.append(joint)
            obs = next_obs
            states, next_states = next_states, states  # the old buffer is refilled next step
            if terminated or truncated:
                break
        training.end_episode(info.reached)
        stats = env.stats
        self.total_steps += stats.steps
        return EpisodeResult("train" if learning else "eval", episode, stats.steps, stats.collisions,
                             stats.reached, stats.path_length, time.perf_counter() - started,
                             np.array(poses) if keep_path else None,
                             np.array(actions, dtype=np.int64) if keep_path else None)


    def _fused_episode(self, episode: int, learning: bool, keep_path: bool,
                       on_step: Callable[[int, int, tuple[float, float, float], int], None] | None
                       ) -> EpisodeResult:
        """run_episode in the fused compiled loop: one copy, the agents' own tables and generators."""
        env, agents = self.env, self.agents
        training, intermediate = agents.training, agents.intermediate
        agents.set_learning(learning)
        started = time.perf_counter()
        obs, _ = env.reset(seed=self.config.seed + episode)
        training.begin_episode()
        intermediate.begin_episode()
        loop = self._fused_loop()
        loop.reset(0, (obs.x, obs.y, obs.theta), obs.ranges, learning)
        loop.advance(np.zeros(1, dtype=np.int64))
        steps, collisions, path_length = int(loop.stats[0, 0]), int(loop.stats[0, 1]), float(loop.stats[0, 2])
        poses, actions = loop.poses[0, :steps + 1], loop.actions[0, 1:steps + 1]
        # The objects are left as the step-by-step loop leaves them.
        env.x, env.y, env.theta = (float(v) for v in loop.state[0])
        reached = bool(loop.flags[0, 2])
        env.stats.steps, env.stats.collisions, env.stats.path_length = steps, collisions, path_length
        env.stats.reached = reached
        intermediate.still_steps = int(loop.still[0])
        intermediate.tried[:] = loop.tried[0]
        training._target = tuple(loop.target[0].tolist()) if loop.has_target[0] else None  # noqa: SLF001
        training.end_episode(reached)
        if on_step is not None:
            for k, (pose, joint) in enumerate(zip(poses[1:].tolist(), actions.tolist(), strict=True),
                                              start=1):
                on_step(episode, k, tuple(pose), joint)
        self.total_steps += steps
        return EpisodeResult("train" if learning else "eval", episode, steps, collisions, reached,
                             path_length, time.perf_counter() - started, poses.copy() if keep_path else None,
                             actions.copy() if keep_path else None)


def train(scenario: Scenario, config: RunConfig, output: str | Path | None = None, *,
          init: str | Path | None = None, init_parts: str = "all", progress: bool = True,
          trace: bool = False) -> dict[str, Any]:
    """`piano train`: train, evaluate, and write metrics, summary, tables and paths to output."""
    if config.envs > 1:
        return train_batch(scenario, config, output, init=init, init_parts=init_parts, progress=progress,
                           trace=trace)
    run = InProcessRun(scenario, config)
    init_meta = run.agents.load(init, parts=init_parts) if init else None
    out = Path(output) if output else None
    if out:
        out.mkdir(parents=True, exist_ok=True)
    trace_rows: list[tuple] = []
    on_step = (lambda e, k, pose, joint: trace_rows.append((0, e, k, *pose, joint))) if trace else None
    results: list[EpisodeResult] = []
    started = time.perf_counter()
    bar = progress_bar(config.episodes + config.eval_episodes, progress, scenario.name)
    successes = 0
    try:
        for episode in range(config.episodes):
            keep = episode % max(1, config.path_every) == 0 or episode == config.episodes - 1
            result = run.run_episode(episode, learning=True, keep_path=keep, on_step=on_step)
            results.append(result)
            successes += result.reached
            advance(bar, result, successes, run.total_steps, started)
        for k in range(config.eval_episodes):
            result = run.run_episode(config.episodes + k, learning=False, keep_path=True, on_step=on_step)
            results.append(result)
            advance(bar, result, successes, run.total_steps, started)
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - started
    summary = {"scenario": scenario.name, "scenario_path": scenario.path, "seed": config.seed,
               "mode": "in-process", "envs": config.envs, "training_agent": config.training_agent,
               **summarise(results, wall, run.total_steps), "config": config.to_dict(),
               "init": str(init) if init else None, "init_scenario": (init_meta or {}).get("scenario")}
    if out:
        write_outputs(out, scenario, config, run.agents.q_tables(), run.agents.training.tables(), results,
                      summary, trace_rows if trace else None, run.agents.intermediate.tables())
    summary["results"] = results
    return summary


