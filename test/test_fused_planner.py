"""The fused compiled loop of the planner and the heading agent (piano_training.fused_planner) against the
step-by-step loops it replaces: the same trace, results, tables, agents' state and generator states, with
one copy (InProcessRun) and with many (BatchRun, serial and parallel), learning on and off (frozen, with
and without the planner's working memory), on every shipped world."""

from dataclasses import replace

import numba
import numpy as np
import pytest

from piano_contract import parallel
from piano_sim.world import load
from piano_training import fused, fused_planner
from piano_training.batch_run import BatchRun
from piano_training.follower import RunFollower
from piano_training.trainer import InProcessRun, RunConfig

CONFIG = RunConfig(training_agent="planner", intermediate_agent="heading")


def one_copy(world: str, config: RunConfig, compiled: bool, prepare=None):
    run = InProcessRun(load(world), config, compiled=compiled)
    if prepare is not None:
        prepare(run)
    rows, results = [], []
    for e in range(config.episodes + config.eval_episodes):
        results.append(run.run_episode(e, learning=e < config.episodes, keep_path=e % 2 == 0,
                                       on_step=lambda ep, k, pose, joint: rows.append((ep, k, *pose, joint))))
    return run, rows, results


def same_results(a, b) -> bool:
    keys = ("phase", "episode", "steps", "collisions", "reached", "path_length", "copy")
    if [[getattr(r, k) for k in keys] for r in a] != [[getattr(r, k) for k in keys] for r in b]:
        return False
    return all((r.path is None) == (s.path is None) and (r.path is None or (
        np.array_equal(r.path, s.path) and np.array_equal(r.actions, s.actions)))
        for r, s in zip(a, b, strict=True))


def assert_same_tables(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for name in a:
        assert a[name].dtype == b[name].dtype and np.array_equal(a[name], b[name]), name


def assert_same_agents(training, reference_training, intermediate, reference_intermediate) -> None:
    assert_same_tables(training.tables(), reference_training.tables())
    assert_same_tables(intermediate.tables(), reference_intermediate.tables())
    for a, b in zip(getattr(training, "agents", [training]),
                    getattr(reference_training, "agents", [reference_training]), strict=True):
        assert a.rng.bit_generator.state == b.rng.bit_generator.state
        assert np.array_equal(a._state, b._state) and np.array_equal(a._work, b._work)
    for a, b in zip(getattr(intermediate, "agents", [intermediate]),
                    getattr(reference_intermediate, "agents", [reference_intermediate]), strict=True):
        assert a.rng.bit_generator.state == b.rng.bit_generator.state


@pytest.mark.parametrize("world", ["open", "room", "mouse", "pteranodon", "rooms"])
def test_one_copy_equals_the_step_by_step_loop(world):
    config = replace(CONFIG, episodes=3, eval_episodes=1, max_steps=500, seed=2)
    reference, ref_rows, ref_results = one_copy(world, config, compiled=False)
    run, rows, results = one_copy(world, config, compiled=True)
    assert isinstance(run._fused[1], fused_planner.FusedPlannerLoop)
    assert reference._fused is None
    assert rows == ref_rows and len(rows) == run.total_steps
    assert same_results(results, ref_results)
    assert_same_agents(run.agents.training, reference.agents.training, run.agents.intermediate,
                       reference.agents.intermediate)
    for x, y in zip(run.agents.learners, reference.agents.learners, strict=True):
        assert np.array_equal(x.q, y.q)
    assert run.env.stats == reference.env.stats
    assert (run.env.x, run.env.y, run.env.theta) == (reference.env.x, reference.env.y, reference.env.theta)
    a, b = run.agents.intermediate, reference.agents.intermediate
    assert np.array_equal(a._hs, b._hs) and np.array_equal(a.tried, b.tried)
    assert any(r.collisions for r in results)


@pytest.mark.parametrize("eval_memory", [True, False])
def test_frozen_episodes_from_learned_tables_equal_the_reference(eval_memory):
    """Frozen evaluations after training on `open` (hard moves, crossing headings to turn to), with the
    planner's working memory and without."""
    config = replace(CONFIG, episodes=4, eval_episodes=0, max_steps=3000, seed=0)
    trained, _, results = one_copy("open", config, compiled=True)
    assert any(r.reached for r in results)
    training, intermediate = trained.agents.training.tables(), trained.agents.intermediate.tables()
    store = trained.agents.intermediate.store
    store.refresh_targets(trained.agents.intermediate.params.min_concentration)
    assert np.isfinite(store.targets).any()  # some moves have a heading to turn to

    def prepare(run):
        run.agents.training.load_tables(training)
        run.agents.intermediate.load_tables(intermediate)
        run.agents.training.planner = replace(run.agents.training.planner, eval_memory=eval_memory)

    again = replace(CONFIG, episodes=1, eval_episodes=3, max_steps=1500, seed=4)
    reference, ref_rows, ref_results = one_copy("open", again, compiled=False, prepare=prepare)
    run, rows, results = one_copy("open", again, compiled=True, prepare=prepare)
    assert rows == ref_rows and same_results(results, ref_results)
    assert any(r.reached for r in results if r.phase == "eval")
    assert_same_agents(run.agents.training, reference.agents.training, run.agents.intermediate,
                       reference.agents.intermediate)


def batch(world: str, config: RunConfig, compiled: bool):
    run = BatchRun(load(world), config, compiled=compiled)
    follower = RunFollower(config, config.envs, trace=True)
    run.run(follower)
    return run, follower


@pytest.mark.parametrize("world, envs, threads", [("room", 3, 1), ("mouse", 12, 1), ("rooms", 12, 1),
                                                  ("room", 3, 2), ("mouse", 12, 2)])
def test_copies_equal_the_step_by_step_batch(world, envs, threads, monkeypatch):
    """Shared planner and heading tables, a copy replanning when another found the goal; the corners'
    proposals and the simulator's steps serial, or on numba's threads (as NUMBA_NUM_THREADS=2 asks)."""
    monkeypatch.setattr(parallel, "THREADS", threads)  # piano_contract.parallel's rule
    monkeypatch.setattr(parallel, "PARALLEL_FROM", 2)
    config = replace(CONFIG, episodes=2, eval_episodes=2, max_steps=400, seed=3, envs=envs)
    reference, ref_follower = batch(world, config, compiled=False)
    run, follower = batch(world, config, compiled=True)
    assert follower.finish() == ref_follower.finish()
    assert same_results(follower.results, ref_follower.results)
    assert len(follower.results) == envs * 2 + 2 and follower.total_steps == ref_follower.total_steps
    for x, y in zip(run.learners, reference.learners, strict=True):
        assert np.array_equal(x.q, y.q)
    assert_same_agents(run.training, reference.training, run.intermediate, reference.intermediate)


def test_copies_that_found_the_goal_make_the_others_replan():
    """On `open` the goal is found within the first episodes: the shared goal reaches every copy."""
    config = replace(CONFIG, episodes=3, eval_episodes=1, max_steps=1200, seed=0, envs=4)
    reference, ref_follower = batch("open", config, compiled=False)
    run, follower = batch("open", config, compiled=True)
    assert any(r.reached for r in follower.results)
    assert follower.finish() == ref_follower.finish()
    assert_same_agents(run.training, reference.training, run.intermediate, reference.intermediate)


def test_the_pipelined_kernel_runs_two_tasks_on_numbas_threads():
    assert not fused_planner.fused_steps.targetoptions.get("parallel")
    assert fused_planner._two_tasks.targetoptions.get("parallel")


@pytest.mark.parametrize("threads", [1, 2])
def test_the_pipelined_kernel_alone_or_on_two_threads_equals_the_serial_one(threads, monkeypatch):
    """With one of numba's threads the two tasks cannot run at once: the first runs every step alone."""
    config = replace(CONFIG, episodes=2, eval_episodes=1, max_steps=300, seed=5, envs=4)
    results = []
    for kernel in (fused_planner.fused_steps, fused_planner.fused_steps_pipelined):
        run = BatchRun(load("mouse"), config)
        follower = RunFollower(config, config.envs, trace=True)
        monkeypatch.setattr(fused_planner, "kernel_for",
                            lambda copies, serial, parallel, kernel=kernel: kernel)
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))  # (a machine of one core: alone)
        try:
            run.run(follower)
        finally:
            numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        results.append((run, follower))
    (reference, ref_follower), (run, follower) = results
    assert follower.finish() == ref_follower.finish() and same_results(follower.results, ref_follower.results)
    for x, y in zip(run.learners, reference.learners, strict=True):
        assert np.array_equal(x.q, y.q)
    assert_same_agents(run.training, reference.training, run.intermediate, reference.intermediate)


def test_which_agents_the_loop_runs():
    run = InProcessRun(load("open"), replace(CONFIG, max_steps=30))
    agents = run.agents
    assert fused_planner.can_fuse(agents.learners, agents.training, agents.intermediate)
    assert not fused.can_fuse(agents.learners, agents.training, agents.intermediate)
    paper = InProcessRun(load("open"), RunConfig(training_agent="planner", intermediate_agent="tabu",
                                                 max_steps=30))
    assert not fused_planner.can_fuse(paper.agents.learners, paper.agents.training, paper.agents.intermediate)
    assert paper.run_episode(0).steps == 30 and paper._fused is None


def test_the_heading_tables_read_as_the_dictionaries_they_were():
    run, _, _ = one_copy("room", replace(CONFIG, episodes=2, eval_episodes=0, max_steps=600, seed=1),
                         compiled=True)
    agent = run.agents.intermediate
    tables = agent.tables()
    crossings = {tuple(k): list(v) for k, v in zip(tables["crossing_keys"].tolist(),
                                                   tables["crossing_stats"].tolist(), strict=True)}
    hard = {tuple(k): v for k, v in zip(tables["hard_keys"].tolist(), tables["hard_count"].tolist(),
                                        strict=True)}
    assert crossings and hard and dict(agent.crossings) == crossings and dict(agent.hard) == hard
    assert list(agent.crossings) == sorted(crossings)


@pytest.mark.parametrize("threads", [1, 2])
def test_a_heading_problem_is_raised_from_the_serial_and_parallel_loops(threads, monkeypatch):
    """The heading agent's observation runs inside a parallel region, where numba drops exceptions: the
    loop reports its problem after the region. Here the agent's cells cover a corner of the map only, so
    the first pose is outside them."""
    monkeypatch.setattr(parallel, "THREADS", threads)
    monkeypatch.setattr(parallel, "PARALLEL_FROM", 2)
    config = replace(CONFIG, episodes=1, eval_episodes=0, max_steps=50, seed=0, envs=3)
    run = BatchRun(load("open"), config)
    world = run.scenario.map
    loop = fused_planner.FusedPlannerLoop(run.vec._world, run.vec._motion, run.learners, run.training.agents,
                                          run.intermediate.agents, config.envs, config.max_steps,
                                          extent=(world.origin_x, world.origin_y, 1.0, 1.0))
    first, _ = run.vec.env.reset(seed=0)
    assert first.x > world.origin_x + 3.0 * run.intermediate.agents[0].params.heading_cell
    for c in range(config.envs):
        loop.reset(c, (first.x, first.y, first.theta), first.ranges, True)
    with pytest.raises(RuntimeError, match="a pose outside the world's cells"):
        loop.advance(np.arange(config.envs))


def test_the_tasks_meet_or_the_first_runs_alone():
    """fused_planner._meet, one task at a time as one thread runs them: the first waits, then takes every
    step (ALONE), the one after it finds that and does nothing (IDLE); a task that finds the other
    arrived runs its part (TOGETHER), and so does the other."""
    control = np.zeros(6, dtype=np.int64)
    assert fused_planner._meet(control) == fused_planner.ALONE
    assert fused_planner._meet(control) == fused_planner.IDLE
    control = np.zeros(6, dtype=np.int64)
    control[fused_planner.ARRIVED] = 1  # the other task is there, waiting
    assert fused_planner._meet(control) == fused_planner.TOGETHER
    control[fused_planner.ARRIVED] -= 1  # (as the waiting one sees it, after its own arrival)
    assert fused_planner._meet(control) == fused_planner.TOGETHER


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("agents", ["paper", "planner"])
def test_a_loop_stopped_by_its_step_limit_has_learned_every_step(agents, threads, monkeypatch):
    """The corners learn one step late in the fused loops (fused's parallel twin, fused_planner's pipelined
    kernel): a call that stops at its step limit learns its last step before it returns, so three calls
    of 7 steps leave what one call of 21 does."""
    monkeypatch.setattr(parallel, "THREADS", threads)
    monkeypatch.setattr(parallel, "PARALLEL_FROM", 2)
    config = replace(CONFIG, episodes=1, eval_episodes=0, max_steps=300, seed=0, envs=3)
    if agents == "paper":
        config = replace(config, training_agent="paper", intermediate_agent="paper")
    loop_class = fused.FusedLoop if agents == "paper" else fused_planner.FusedPlannerLoop
    loops = []
    for calls in ([7, 7, 7], [21]):
        run = BatchRun(load("mouse"), config)
        loop = loop_class(run.vec._world, run.vec._motion, run.learners, run.training.agents,
                          run.intermediate.agents, config.envs, config.max_steps)
        first, _ = run.vec.env.reset(seed=0)
        for c in range(config.envs):
            loop.reset(c, (first.x, first.y, first.theta), first.ranges, True)
        for limit in calls:
            assert loop.advance(np.arange(config.envs), limit).size == 0
        loops.append((run, loop))
    (run, loop), (reference, whole) = loops
    assert np.array_equal(loop.stats, whole.stats) and loop.stats[0, 0] == 21
    assert np.array_equal(loop.poses, whole.poses) and np.array_equal(loop.actions, whole.actions)
    for x, y in zip(run.learners, reference.learners, strict=True):
        assert np.array_equal(x.q, y.q)
    assert any((learner.q != learner.params.initial_q).any() for learner in run.learners)
