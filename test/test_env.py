"""PianoEnv's episode API: reset/step, goal, truncation, path length, determinism."""

import math

import numpy as np
import pytest

from piano_sim.env import EpisodeStats, Observation, PianoEnv, StepInfo
from piano_sim.params import SimParams
from piano_sim.physics import encode_joint_action
from piano_sim.world import Goal, OccupancyMap, Pose2D, Scenario

# the object heads at -pi/4 in most tests, so the unanimous pi/4 push moves it by exactly +4 in x
HEADING = -math.pi / 4
RIGHT = encode_joint_action([0, 0, 0, 0])
LEFT = encode_joint_action([2, 2, 2, 2])
SPIN = encode_joint_action([1, 2, 3, 0])  # pure rotation, counter-clockwise
SPIN_BACK = encode_joint_action([3, 0, 1, 2])  # the same, clockwise
STILL = encode_joint_action([0, 2, 0, 2])  # cancels completely


def make_env(goal=(190.0, 100.0, 5.0), start=(100.0, 100.0, HEADING), max_steps=5000, wall_x=None):
    occ = np.zeros((200, 200), dtype=bool)
    if wall_x is not None:
        occ[:, wall_x] = True
    scenario = Scenario("t", "<memory>", "<memory>", OccupancyMap(occ, 1.0), Pose2D(*start), Goal(*goal))
    return PianoEnv(scenario, SimParams(max_steps=max_steps))


def test_reset_and_step_api():
    env = make_env(start=(100.0, 100.0, 0.25))
    obs, info = env.reset(seed=7)
    assert isinstance(obs, Observation) and isinstance(info, dict) and info.get("seed") == 7
    assert (obs.x, obs.y, obs.theta, obs.step) == (100.0, 100.0, 0.25, 0)
    assert obs.ranges.shape == (4, 5) and obs.ranges.dtype == np.float32
    result = env.step(RIGHT)
    assert len(result) == 5
    obs, reward, terminated, truncated, info = result
    assert isinstance(info, StepInfo) and isinstance(env.stats, EpisodeStats)
    assert obs.step == 1 and env.stats.steps == 1
    assert reward == 0.0 and terminated is False and truncated is False
    assert info.moved and not info.collided and not info.reached
    # the observation is a snapshot: stepping again does not change the old one
    old = obs.ranges.copy()
    env.step(SPIN)
    np.testing.assert_array_equal(obs.ranges, old)
    # reset puts everything back
    obs, _ = env.reset()
    assert (obs.x, obs.y, obs.theta) == (100.0, 100.0, 0.25)
    assert env.stats == EpisodeStats()


def test_terminated_when_centre_enters_goal_square():
    # goal square [122, 132] x [95, 105]; from x = 100 the centre reaches 124 after 6 pushes of 4;
    # after 5 (x = 120) the front of the object is over the square already, but not its centre
    env = make_env(goal=(127.0, 100.0, 5.0))
    env.reset()
    for n in range(1, 7):
        obs, reward, terminated, truncated, info = env.step(RIGHT)
        if n < 6:
            assert not terminated and reward == 0.0 and not info.reached and not env.stats.reached
    assert env.footprint()[:, 0].max() > 140.0
    assert obs.x == pytest.approx(124.0, abs=1e-9) and obs.y == pytest.approx(100.0, abs=1e-9)
    assert terminated and reward == 1.0 and info.reached and env.stats.reached and not truncated
    assert env.stats.steps == 6


def test_goal_square_edges():
    goal = Goal(125.0, 100.0, 5.0)
    assert goal.contains(120.0, 100.0) and goal.contains(130.0, 105.0)
    assert not goal.contains(119.999, 100.0) and not goal.contains(125.0, 105.001)


def test_truncated_at_max_steps():
    env = make_env(max_steps=5)
    env.reset()
    flags = [env.step(STILL)[3] for _ in range(5)]
    assert flags == [False, False, False, False, True]
    assert env.stats.steps == 5
    # reaching the goal on the last step is termination, not truncation
    env = make_env(goal=(104.0, 100.0, 0.5), max_steps=1)
    env.reset()
    _, reward, terminated, truncated, _ = env.step(RIGHT)
    assert terminated and not truncated and reward == 1.0


def test_path_length_counts_translation_of_moved_steps_only():
    # a wall at x = 130: at heading -pi/4 the object reaches 15 sqrt 2 = 21.2 ahead of its centre,
    # so from x = 100 it reaches 129.2 after 2 pushes; the third would reach 133.2 and is blocked
    env = make_env(wall_x=130)
    env.reset()
    distances, moved = [], []
    for joint in (SPIN, SPIN_BACK, RIGHT, RIGHT, RIGHT, RIGHT, SPIN, STILL, LEFT):
        _, _, _, _, info = env.step(joint)
        distances.append(info.distance)
        moved.append(info.moved)
    # two rotations in place (moved, no translation), two pushes, two blocked pushes, a blocked turn
    # (turning widens the object's reach to 22.4 > 21.2), a still action, a free push back
    assert moved == [True, True, True, True, False, False, False, False, True]
    assert distances[:2] == [0.0, 0.0]
    assert distances[2:4] == pytest.approx([4.0, 4.0], abs=1e-12)
    assert distances[4:8] == [0.0, 0.0, 0.0, 0.0]
    assert distances[8] == pytest.approx(4.0, abs=1e-12)
    assert env.stats.collisions == 3
    assert env.stats.path_length == pytest.approx(12.0, abs=1e-12)
    assert env.stats.path_length == pytest.approx(sum(distances), abs=1e-12)
    assert env.stats.steps == 9


def test_path_length_of_a_diagonal_push():
    env = make_env(start=(100.0, 100.0, 0.5))
    env.reset()
    joint = encode_joint_action([0, 0, 3, 0])  # three (1, 1) and one (1, -1): signs sum to (4, 2)
    obs, _, _, _, info = env.step(joint)
    moved = math.hypot(obs.x - 100.0, obs.y - 100.0)
    assert info.distance == pytest.approx(moved, abs=1e-12)
    assert moved == pytest.approx(math.hypot(4, 2) / math.sqrt(2), abs=1e-12)  # (1/sqrt2)(4, 2)
    assert env.stats.path_length == info.distance


def test_theta_stays_wrapped():
    env = make_env()
    env.reset()
    for _ in range(40):
        obs, *_ = env.step(SPIN)
        assert -math.pi <= obs.theta < math.pi
    assert env.stats.path_length == 0.0


def test_deterministic_bit_for_bit():
    rng = np.random.default_rng(1234)
    actions = rng.integers(0, 256, size=600)

    def run():
        env = make_env(start=(60.0, 60.0, 0.1), wall_x=90, goal=(-50.0, -50.0, 1.0))
        env.reset(seed=3)
        trace = []
        for joint in actions:
            obs, *_ = env.step(int(joint))
            trace.append((obs.x, obs.y, obs.theta, obs.ranges.tobytes()))
        return trace, env.stats

    first, stats1 = run()
    second, stats2 = run()
    assert first == second
    assert stats1 == stats2
    assert stats1.collisions > 0 and stats1.path_length > 50.0  # the walk hit the wall and moved
    # a fresh reset of the same env replays the same trace
    env = make_env(start=(60.0, 60.0, 0.1), wall_x=90, goal=(-50.0, -50.0, 1.0))
    for _ in range(2):
        env.reset()
        trace = [env.step(int(j))[0] for j in actions[:50]]
        assert [(o.x, o.y, o.theta) for o in trace] == [t[:3] for t in first[:50]]
