"""The plan shared by copies learning into the same tables (training_agent.planner.share_plan): a learning
copy that takes its field from the shared plan reads what its own plan would have given it (distances, entry
penalties, the plan's failures: all the rules read of a plan), through random walks of learning and frozen
episodes; and whole runs, fused and step by step, are those of copies planning on their own."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from test_fused_planner import CONFIG, assert_same_tables, batch, same_results
from test_planner_changes import Walk, make_agent

from training_agent import shortest as sp
from training_agent.batch import share_tables
from training_agent.planner import _NO_SHARED_PLAN, PlannerTrainingAgent, share_plan

# The scalars the rules read or count (not the repair's bookkeeping, which a copy taking the shared plan
# does not keep).
RULES = [sp.STALE, sp.SINCE_PLAN, sp.HAS_TARGET, sp.TARGET_ROW, sp.TARGET_COL, sp.TARGET_K, sp.STALLED,
         sp.BLOCK, sp.STALL_STEPS, sp.REPLAN_AFTER, sp.REPLANS, sp.VALID, sp.MISMATCHES]


def copies(seed: int, n: int, shared: bool, size: int | None = None) -> list[PlannerTrainingAgent]:
    group = [make_agent(seed, size) for _ in range(n)]
    for c, agent in enumerate(group[1:], start=1):
        agent.rng = np.random.default_rng([seed, 1, c])
    share_tables(group)
    if shared:
        share_plan(group)
    return group


def read(agent: PlannerTrainingAgent) -> np.ndarray:
    """What the rules read of the agent's plan: the plan's failures, unknown-move factors, entry penalties
    and distances (the float buffer's first 18 n)."""
    return agent._work[:18 * agent.grid.rows * agent.grid.cols]


def drive(shared: list[PlannerTrainingAgent], own: list[PlannerTrainingAgent], seed: int, episodes: int,
          steps: int) -> None:
    """The same walks of both groups, copy by copy: the same directions, tables and plans as read."""
    walks = [[Walk(a, seed + 10 * c) for c, a in enumerate(group)] for group in (shared, own)]
    for episode in range(episodes):
        learning = episode % 3 != 2
        for step in range(steps):
            for c in range(len(shared)):
                got = [w[c].begin(learning) if step == 0 else w[c].step() for w in walks]
                assert got[0] == got[1] or (np.isnan(got[0]) and np.isnan(got[1]))
                a, b = shared[c], own[c]
                np.testing.assert_array_equal(read(a), read(b))
                np.testing.assert_array_equal(a._state[RULES], b._state[RULES])
                np.testing.assert_array_equal(a._failures, b._failures)
                np.testing.assert_array_equal(a.known, b.known)


@pytest.mark.parametrize("seed", range(6))
def test_the_shared_plan_gives_each_copy_its_own_plan(seed):
    n = 4 if seed % 2 else 2
    size = 80 if seed == 0 else None
    shared, own = copies(seed, n, True, size), copies(seed, n, False, size)
    drive(shared, own, seed, episodes=5, steps=200)
    plan = shared[0]._shared[1]
    assert all(agent._shared[1] is plan for agent in shared)
    takes = sum(int(a._state[sp.SHARED]) for a in shared)
    assert takes > 0 and all(a._state[sp.SHARED] == 0 for a in own)
    assert plan[sp.REPLANS] == takes  # every learning copy's replan brought the shared plan up to date
    assert plan[sp.LOGGED_REPAIRS] > 0.5 * plan[sp.REPAIRS] > 0  # most of them repairs off the log
    assert plan[sp.MISMATCHES] == 0 and all(a._state[sp.MISMATCHES] == 0 for a in shared + own)
    assert sum(int(a._state[sp.REPAIRS]) for a in shared) > 0  # frozen copies repaired their own plans
    agent = shared[0]  # the shared plan's field is the reference's
    agent.learning = True
    agent.begin_episode()
    agent.replan()
    np.testing.assert_array_equal(agent.distance, agent.reference_distance())


def walked(seed: int) -> list[PlannerTrainingAgent]:
    group = copies(seed, 2, True)
    for c, agent in enumerate(group):
        walk = Walk(agent, seed + c)
        walk.begin(learning=True)
        for _ in range(30):
            walk.step()
    return group


def kernel_replan(agent: PlannerTrainingAgent) -> None:
    sp.replan(agent.learning, agent.visited, agent.block_visited, agent.goal, agent._failures, agent._work,
              agent._state, agent._params, bool(agent.goal.any()), agent._log, *agent._shared)


def test_the_plans_failures_are_taken_whole_when_the_log_does_not_hold_them():
    """Failures written outside the kernels (an EVERYTHING entry), or a log that overran: a copy's plan's
    failures are the tables' whole."""
    group = walked(3)
    first, second = group
    first.failures[2, 2, 1] += 3.0
    first.tables_changed()
    for agent in group:
        kernel_replan(agent)
        assert agent._state[sp.VALID]
        np.testing.assert_array_equal(agent._plan_failures, agent.failures)
        np.testing.assert_array_equal(agent.distance, agent.reference_distance())
    for _ in range(first._log.shape[0]):
        sp.log_change(first._log, 0)
    first.failures[1, 2, 3] += 3.0  # (not logged: the overrun log does not hold it)
    kernel_replan(second)
    np.testing.assert_array_equal(second._plan_failures, second.failures)
    np.testing.assert_array_equal(second.distance, second.reference_distance())
    assert not np.array_equal(first._plan_failures, second._plan_failures)  # first's is of its last plan


def test_sharing_needs_the_same_tables_and_log():
    a, b = make_agent(1), make_agent(1)
    with pytest.raises(ValueError, match="share"):
        share_plan([a, b])
    share_tables([a, b])
    share_plan([a, b])
    assert a._shared is b._shared and a._shared is not _NO_SHARED_PLAN
    b.failures = b.failures.copy()  # new tables: the plan of the old ones is no longer b's
    assert b._shared is _NO_SHARED_PLAN and a._shared is not _NO_SHARED_PLAN


@pytest.mark.parametrize("compiled", [False, True])
def test_runs_with_a_shared_plan_are_runs_with_own_plans(compiled, monkeypatch):
    """BatchRun of many copies (its TrainingBatch shares the plan), fused and step by step, against the
    step-by-step run of copies that each plan on their own."""
    config = replace(CONFIG, episodes=2, eval_episodes=1, max_steps=600, seed=5, envs=8)
    run, follower = batch("mouse", config, compiled=compiled)
    agents = run.training.agents
    assert all(a._shared is agents[0]._shared is not _NO_SHARED_PLAN for a in agents)
    monkeypatch.setattr("training_agent.batch.share_plan", lambda agents: None)
    reference, ref_follower = batch("mouse", config, compiled=False)
    assert all(a._shared is _NO_SHARED_PLAN for a in reference.training.agents)
    assert follower.finish() == ref_follower.finish()
    assert same_results(follower.results, ref_follower.results)
    assert_same_tables(run.training.tables(), reference.training.tables())
    assert_same_tables(run.intermediate.tables(), reference.intermediate.tables())
    for a, b in zip(agents, reference.training.agents, strict=True):
        assert a.rng.bit_generator.state == b.rng.bit_generator.state
        np.testing.assert_array_equal(read(a), read(b))
    assert sum(int(a._state[sp.SHARED]) for a in agents) > 0
