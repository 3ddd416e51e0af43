"""Short routes: the planner training agent learns short routes; the paper's mode is unchanged."""

from __future__ import annotations

import pytest

from learning_agents.params import LearnerParams
from piano_sim.world import load
from piano_training.trainer import RunConfig, train
from training_agent.params import TrainingParams

OMPL_LENGTH = {"open": 205.3, "room": 358.4}  # docs/baseline.md, RRT* 20 s


def config(max_steps: int, **fields) -> RunConfig:
    penalty = -1.0 / max_steps  # as `piano train` sets it
    return RunConfig(max_steps=max_steps, learner=LearnerParams(penalty=penalty),
                     training=TrainingParams(blocked_penalty=penalty), **fields)


@pytest.mark.parametrize("world", ["open", "room"])
def test_planner_reaches_the_goal_early_and_evaluates_greedily_within_one_and_a_half_ompl(world):
    summary = train(load(world), config(5000, episodes=100, eval_episodes=1, seed=0, training_agent="planner",
                                        intermediate_agent="heading"), None, progress=False)
    assert summary["first_success_episode"] is not None and summary["first_success_episode"] < 10
    assert summary["successes"] >= 80  # it keeps the route once found
    assert summary["eval_reached"] == 1  # frozen greedy evaluation, no learning
    assert summary["eval_path_length"][0] <= 1.5 * OMPL_LENGTH[world]


def test_paper_mode_on_open_is_unchanged():
    """The paper's agents (with the documented refinements) on open, seed 0: the metrics measured
    when the planner and tabu agents were added. A change here is a change to the paper's mode."""
    summary = train(load("open"), config(2000, episodes=5, eval_episodes=1, seed=0), None, progress=False)
    got = [(r.steps, r.collisions, r.reached, round(r.path_length, 6)) for r in summary["results"]]
    assert got == [(1078, 162, True, 1670.366267), (2000, 467, False, 2732.003092),
                   (2000, 464, False, 2692.428138), (2000, 463, False, 2818.298034),
                   (2000, 511, False, 2674.975412), (2000, 0, False, 3803.06471)]
