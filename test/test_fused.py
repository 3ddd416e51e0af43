"""The fused compiled loop (piano_training.fused) against the step-by-step loops it replaces: the same
trace, results, tables and generator states, with one copy (InProcessRun) and with many (BatchRun,
serial and parallel), learning on and off, the paper's rules as written and refined; and the agents it
does not run take the step-by-step loops."""

from dataclasses import replace

import numba
import numpy as np
import pytest

from intermediate_agent.params import IntermediateParams
from learning_agents.params import LearnerParams
from piano_contract import parallel
from piano_sim.world import load
from piano_training import fused
from piano_training.batch_run import BatchRun
from piano_training.follower import RunFollower
from piano_training.trainer import InProcessRun, RunConfig
from training_agent.params import TrainingParams


def literal(config: RunConfig) -> RunConfig:
    """The paper as written: no blocked-target update, no deadlock rule."""
    return replace(config, training=replace(config.training, blocked_target_update=False),
                   intermediate=replace(config.intermediate, deadlock_rule=False))


def one_copy(world: str, config: RunConfig, compiled: bool, tables=None):
    run = InProcessRun(load(world), config, compiled=compiled)
    if tables is not None:
        for learner, q in zip(run.agents.learners, tables, strict=True):
            learner.q[...] = q
    rows, results = [], []
    for e in range(config.episodes + config.eval_episodes):
        learning = e < config.episodes
        result = run.run_episode(e, learning=learning, keep_path=e % 2 == 0,
                                 on_step=lambda ep, k, pose, joint: rows.append((ep, k, *pose, joint)))
        results.append(result)
    return run, rows, results


def same_result(a, b) -> bool:
    keys = ("phase", "episode", "steps", "collisions", "reached", "path_length")
    if [{k: getattr(r, k) for k in keys} for r in a] != [{k: getattr(r, k) for k in keys} for r in b]:
        return False
    for r, s in zip(a, b, strict=True):
        if (r.path is None) != (s.path is None):
            return False
        if r.path is not None and not (np.array_equal(r.path, s.path)
                                       and np.array_equal(r.actions, s.actions)):
            return False
    return True


def assert_same_agents(a, b):
    for x, y in zip(a.agents.learners, b.agents.learners, strict=True):
        assert np.array_equal(x.q, y.q)
    assert np.array_equal(a.agents.training.v, b.agents.training.v)
    assert a.agents.training.rng.bit_generator.state == b.agents.training.rng.bit_generator.state
    assert a.agents.intermediate.rng.bit_generator.state == b.agents.intermediate.rng.bit_generator.state
    assert a.env.stats == b.env.stats and (a.env.x, a.env.y, a.env.theta) == (b.env.x, b.env.y, b.env.theta)
    assert a.total_steps == b.total_steps


@pytest.mark.parametrize("world, rules", [("room", "refined"), ("mouse", "refined"), ("rooms", "literal"),
                                          ("open", "refined")])
def test_one_copy_equals_the_step_by_step_loop(world, rules):
    config = RunConfig(episodes=4, eval_episodes=1, max_steps=700, seed=5)
    config = literal(config) if rules == "literal" else config
    reference, ref_rows, ref_results = one_copy(world, config, compiled=False)
    run, rows, results = one_copy(world, config, compiled=True)
    assert rows == ref_rows and len(rows) == run.total_steps
    assert same_result(results, ref_results)
    assert_same_agents(run, reference)
    assert any(r.collisions for r in results)  # the walls were met: not a trivial trace


def test_one_copy_from_learned_tables_reaches_the_goal_as_the_reference():
    """Frozen and learning episodes from tables that already lead to the goal (ties in the choices
    and the reached/terminated path of the kernel)."""
    config = RunConfig(episodes=30, eval_episodes=0, max_steps=1500, seed=2)
    trained, _, results = one_copy("open", config, compiled=True)
    assert any(r.reached for r in results)
    tables = [learner.q.copy() for learner in trained.agents.learners]
    again = RunConfig(episodes=2, eval_episodes=2, max_steps=1500, seed=7)
    reference, ref_rows, ref_results = one_copy("open", again, compiled=False, tables=tables)
    run, rows, results = one_copy("open", again, compiled=True, tables=tables)
    assert rows == ref_rows and same_result(results, ref_results)
    assert_same_agents(run, reference)


def batch(world: str, config: RunConfig, compiled: bool):
    run = BatchRun(load(world), config, compiled=compiled)
    follower = RunFollower(config, config.envs, trace=True)
    run.run(follower)
    return run, follower


@pytest.mark.parametrize("envs, parallel_from", [(3, 8), (12, 8), (12, 100)])
def test_copies_equal_the_step_by_step_batch(envs, parallel_from, monkeypatch):
    """Serial and parallel (numba threads over the copies) simulator steps alike."""
    monkeypatch.setattr(parallel, "PARALLEL_FROM", parallel_from)
    monkeypatch.setattr(parallel, "THREADS", 2)  # as NUMBA_NUM_THREADS=2 asks
    config = RunConfig(episodes=3, eval_episodes=2, max_steps=400, seed=3, envs=envs)
    reference, ref_follower = batch("room", config, compiled=False)
    run, follower = batch("room", config, compiled=True)
    assert follower.finish() == ref_follower.finish()
    assert same_result(follower.results, ref_follower.results)
    assert [r.copy for r in follower.results] == [r.copy for r in ref_follower.results]
    assert len(follower.results) == envs * 3 + 2 and follower.total_steps == ref_follower.total_steps
    for x, y in zip(run.learners, reference.learners, strict=True):
        assert np.array_equal(x.q, y.q)
    assert np.array_equal(run.training.agent.v, reference.training.agent.v)
    for a, b in zip(run.training.agents + run.intermediate.agents,
                    reference.training.agents + reference.intermediate.agents, strict=True):
        assert a.rng.bit_generator.state == b.rng.bit_generator.state


def test_evaluation_only_batch():
    config = RunConfig(episodes=0, eval_episodes=2, max_steps=300, seed=1, envs=4)
    _, ref_follower = batch("open", config, compiled=False)
    _, follower = batch("open", config, compiled=True)
    assert follower.finish() == ref_follower.finish()
    assert [(r.phase, r.copy, r.episode) for r in follower.results] == [("eval", 0, 0), ("eval", 0, 1)]


@pytest.mark.parametrize("training_agent, intermediate_agent, cell_size",
                         [("planner", "heading", 10.0), ("paper", "tabu", 10.0), ("paper", "paper", 1e4)])
def test_other_agents_take_the_step_by_step_loop(training_agent, intermediate_agent, cell_size):
    config = RunConfig(episodes=1, eval_episodes=0, max_steps=50, training_agent=training_agent,
                       intermediate_agent=intermediate_agent, training=TrainingParams(cell_size=cell_size))
    run = InProcessRun(load("open"), config)
    assert not fused.can_fuse(run.agents.learners, run.agents.training, run.agents.intermediate)
    assert run.run_episode(0).steps == 50


def test_corners_of_different_parameters_take_the_step_by_step_loop():
    run = InProcessRun(load("open"), RunConfig(episodes=1, max_steps=20))
    run.agents.learners[2].params = LearnerParams(alpha=0.5)
    assert not fused.can_fuse(run.agents.learners, run.agents.training, run.agents.intermediate)
    assert fused.can_fuse(InProcessRun(load("open"), RunConfig()).agents.learners, run.agents.training,
                          run.agents.intermediate)


def test_deadlock_levels_are_reached():
    """On `mouse` the object gets stuck: the widened and any-move levels of the deadlock rule run."""
    config = RunConfig(episodes=1, eval_episodes=0, max_steps=1500, seed=0,
                       intermediate=IntermediateParams(widen_after=1, any_after=2))
    reference, ref_rows, _ = one_copy("mouse", config, compiled=False)
    run, rows, _ = one_copy("mouse", config, compiled=True)
    still = sum(1 for a, b in zip(rows, rows[1:], strict=False) if a[2:5] == b[2:5])
    assert still > 10  # steps without motion: the wider levels were used
    assert rows == ref_rows
    assert_same_agents(run, reference)


def test_a_frozen_copy_of_the_run_leaves_it_as_it_was():
    """As `piano experiment`'s greedy evaluations do: a deep copy runs a frozen episode, the run goes on."""
    import copy

    config = RunConfig(episodes=4, eval_episodes=0, max_steps=600, seed=4)
    traces = {}
    for compiled in (False, True):
        run = InProcessRun(load("room"), config, compiled=compiled)
        rows = []
        record = lambda ep, k, pose, joint, rows=rows: rows.append((ep, k, *pose, joint))  # noqa: E731
        for e in range(2):
            run.run_episode(e, on_step=record)
        copy.deepcopy(run).run_episode(9, learning=False, on_step=record)
        for e in range(2, 4):
            run.run_episode(e, on_step=record)
        traces[compiled] = rows
    assert traces[True] == traces[False]


def test_the_serial_and_parallel_kernels_have_cache_files_of_their_own():
    """numba's cache names a kernel's file by its qualified name: with one name for both variants, the
    one compiled first was loaded for both (the parallel kernel ran serially)."""
    serial, parallel = fused.fused_steps, fused.fused_steps_parallel
    assert not serial.targetoptions.get("parallel") and parallel.targetoptions.get("parallel")
    names = {k._cache._cache_file._index_name for k in (serial, parallel)}  # noqa: SLF001
    assert len(names) == 2, names


def test_threads_are_asked_for_not_numbas_default():
    assert parallel.asked_threads({}) == 1
    assert parallel.asked_threads({"NUMBA_NUM_THREADS": "2"}) == 2
    assert parallel.asked_threads({"NUMBA_NUM_THREADS": "many"}) == 1


def test_the_simulators_batch_step_is_the_same_on_numbas_threads():
    """vec_env's step_copies and its parallel twin (piano_contract.parallel.kernel_for picks it when threads
    are asked for): the same poses, statistics, flags and ranges, step after step."""
    from piano_sim.params import SimParams
    from piano_sim.vec_env import VecPianoEnv, step_copies, step_copies_parallel

    vec = VecPianoEnv(load("room"), SimParams(max_steps=50), 16, 1, 0)
    vec.start()
    copies = np.arange(16, dtype=np.int64)
    state, stats = vec.state.copy(), vec.stats.copy()
    rng = np.random.default_rng(5)
    for _ in range(40):
        joints = rng.integers(0, 256, 16)
        out = []
        for kernel, s, t in ((step_copies, vec.state, vec.stats), (step_copies_parallel, state, stats)):
            flags, ranges = np.zeros((16, 5), dtype=np.bool_), np.empty((16, 4, 5))
            kernel(*vec._world, *vec._motion, copies, joints, s, t, flags, ranges)  # noqa: SLF001
            out.append((flags, ranges))
        assert np.array_equal(vec.state, state) and np.array_equal(vec.stats, stats)
        assert np.array_equal(out[0][0], out[1][0]) and np.array_equal(out[0][1], out[1][1])


def test_the_atomic_hand_overs_read_write_and_swap_an_item():
    @numba.njit
    def use(items):
        parallel.store_release(items, 1, 7)
        first = parallel.compare_swap(items, 1, 7, 9)  # 7 there: swapped
        second = parallel.compare_swap(items, 1, 7, 11)  # 9 there: left
        return parallel.load_acquire(items, 1), first, second

    items = np.zeros(3, dtype=np.int64)
    assert use(items) == (9, True, False)
    assert items.tolist() == [0, 9, 0]
