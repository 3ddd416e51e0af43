"""`piano train --envs N`: N copies of the world in one process, in the node graph's order.

Each step of the batch is what the graph does with one observation (docs/interfaces.md):
  1. every corner proposes, for every copy, its bit and the Q-values of both states it can be in
     (learning_agents.batch.CornerBatch.observe, the corner node's code);
  2. the training agent learns from the step that led here and indicates a direction per copy
     (training_agent.batch.TrainingBatch.step, the training node's code);
  3. the intermediate agent takes each corner's row by the OR of its peers' bits and chooses the
     joint action per copy (intermediate_agent.batch.IntermediateBatch, the intermediate node's code);
  4. the command reaches the corners, which learn (CornerBatch.command), and the simulator, which
     steps the copies (piano_sim.vec_env.VecPianoEnv, the simulator node's code).
With N = 1 this gives step for step what InProcessRun gives (test_batch.py).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from intermediate_agent.batch import IntermediateBatch
from learning_agents.batch import CornerBatch
from learning_agents.qlearning import CornerLearner
from piano_sim.vec_env import VecPianoEnv
from piano_sim.world import Scenario
from training_agent.batch import TrainingBatch
from training_agent.td import Grid

from . import fused_planner
from .follower import RunFollower
from .fused import FusedLoop, can_fuse
from .options import RunConfig
from .results import progress_bar, summarise, write_outputs
from .tables import load_into


class BatchRun:
    """The copies and the agents of a run with config.envs copies."""

    def __init__(self, scenario: Scenario, config: RunConfig, *, compiled: bool = True):
        """compiled: the fused loop where it runs the agents (False: the step-by-step reference)."""
        config.validate()
        self.compiled = compiled
        self.scenario, self.config = scenario, config
        n = config.envs
        self.vec = VecPianoEnv(scenario, config.sim_params(), n, config.episodes, config.eval_episodes,
                               config.seed)
        world = scenario.map
        grid = Grid(world.origin_x, world.origin_y, world.width, world.height, config.training.cell_size)
        self.learners = [CornerLearner(i, config.learner) for i in range(4)]
        self.corners = [CornerBatch(learner, n) for learner in self.learners]
        self.training = TrainingBatch(config.training_agent, grid, config.training, config.seed, n)
        self.intermediate = IntermediateBatch(config.intermediate_agent, self.vec.table, config.intermediate,
                                              config.seed, n, warm_up=False)  # no answer waits in-process

    def load(self, path: str | Path, *, parts: str = "all") -> dict[str, Any]:
        """Start from a saved tables file; parts = 'all' or 'corners' (as Agents.load)."""
        return load_into(path, self.learners, self.training, self.intermediate, parts)

    def run(self, follower: RunFollower) -> None:
        """Every step of the run: each observation and command given to the follower, or, for the agents
        the fused loop runs (piano_training.fused), each episode."""
        if self.compiled and can_fuse(self.learners, self.training.agent, self.intermediate.agent):
            self._run_fused(follower, FusedLoop)
        elif self.compiled and fused_planner.can_fuse(self.learners, self.training.agent,
                                                      self.intermediate.agent):
            self._run_fused(follower, fused_planner.FusedPlannerLoop)
        else:
            self._run_steps(follower)

    def _run_fused(self, follower: RunFollower, loop_class: type) -> None:
        """The run's schedule (VecPianoEnv's) over a fused loop (FusedLoop, FusedPlannerLoop), which
        returns when episodes end."""
        vec, config = self.vec, self.config
        loop = loop_class(vec._world, vec._motion, self.learners, self.training.agents,  # noqa: SLF001
                         self.intermediate.agents, config.envs, config.max_steps)
        first, _ = vec.env.reset(seed=vec.episode_seed(0, 0))  # every episode starts from the same pose
        start, ranges = (first.x, first.y, first.theta), first.ranges
        episode = np.full(config.envs, -1, dtype=np.int64)
        started = np.zeros(config.envs)
        evaluating = config.episodes == 0

        def reset(c: int) -> None:
            episode[c] += 1
            loop.reset(c, start, ranges, bool(episode[c] < config.episodes))
            started[c] = time.perf_counter()

        def more(c: int) -> bool:
            return episode[c] + 1 < config.episodes + (config.eval_episodes if evaluating else 0)

        active = [0] if evaluating else list(range(config.envs))
        for c in active:
            reset(c)
        while active:
            ended = loop.advance(np.array(active, dtype=np.int64)).tolist()
            now = time.perf_counter()
            for c in ended:
                follower.record_episode(c, int(episode[c]), bool(episode[c] < config.episodes),
                                        loop.stats[c], bool(loop.flags[c, 2]), loop.poses[c], loop.actions[c],
                                        now - started[c])
            resets = [c for c in ended if more(c)]
            for c in resets:
                reset(c)
            going = sorted(set(active) - set(ended))
            if not going and not resets and not evaluating and config.eval_episodes > 0:
                evaluating = True  # every copy has trained: evaluate on copy 0
                reset(0)
                resets = [0]
            active = sorted(going + resets)
        follower.finish_episodes()

    def _run_steps(self, follower: RunFollower) -> None:
        p = self.config.learner
        obs = self.vec.start()
        k = 0
        while True:
            follower.on_observation(obs, k)
            final = obs.final
            observed = [corner.observe(obs.copy, obs.ranges, p.sensor_range, obs.step, obs.collided,
                                       obs.moved) for corner in self.corners]
            directions = self.training.step(obs.copy, obs.step, obs.x, obs.y, obs.reached, obs.collided,
                                            obs.moved, final, obs.learning)
            near, joints, pushes = self.intermediate.decide(obs.copy, obs.step, obs.moved, obs.x, obs.y,
                                                            obs.theta, final, obs.learning, observed,
                                                            directions)
            for corner in self.corners:
                corner.command(pushes, near, obs.learning, final)
            follower.on_command(k, obs.copy, joints)
            if obs.done:
                return
            obs = self.vec.step(joints)
            k += 1


def train_batch(scenario: Scenario, config: RunConfig, output: str | Path | None = None, *,
                init: str | Path | None = None, init_parts: str = "all", progress: bool = True,
                trace: bool = False) -> dict[str, Any]:
    """`piano train --envs N`: as trainer.train, with N copies learning into the same tables."""
    run = BatchRun(scenario, config)
    init_meta = run.load(init, parts=init_parts) if init else None
    out = Path(output) if output else None
    if out:
        out.mkdir(parents=True, exist_ok=True)
    bar = progress_bar(config.envs * config.episodes + config.eval_episodes, progress, scenario.name)
    started = time.perf_counter()

    def advance(result, successes: int, total_steps: int) -> None:
        if bar is not None:
            elapsed = max(1e-9, time.perf_counter() - started)
            bar.set_postfix(copy=result.copy, ep=result.episode, steps=result.steps, ok=successes,
                            sps=f"{total_steps / elapsed:.0f}", refresh=False)
            bar.update(1)

    follower = RunFollower(config, config.envs, trace=trace, on_episode=advance)
    try:
        run.run(follower)
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - started
    trace_rows = follower.finish()
    summary = {"scenario": scenario.name, "scenario_path": scenario.path, "seed": config.seed,
               "mode": "in-process", "envs": config.envs, "training_agent": config.training_agent,
               **summarise(follower.results, wall, follower.total_steps), "config": config.to_dict(),
               "init": str(init) if init else None, "init_scenario": (init_meta or {}).get("scenario")}
    if out:
        write_outputs(out, scenario, config, [c.q for c in run.learners], run.training.tables(),
                      follower.results, summary, trace_rows, run.intermediate.tables())
    summary["results"] = follower.results
    return summary
