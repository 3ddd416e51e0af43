"""piano_gym: the Gymnasium env, its batch vector env and the PettingZoo parallel env (docs/gym.md).

The libraries' own checkers, the vector env against SyncVectorEnv over separate envs (bit for bit, with
episodes ending and autoresetting), the trajectory against PianoEnv, rendering and bad options.
"""

import dataclasses
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from pettingzoo.test import parallel_api_test

from piano_contract.encoding import obstacle_bits, peer_bits, quantise
from piano_gym import ENV_ID, LAYOUT, PianoMoverEnv, PianoMoverParallelEnv, PianoMoverVectorEnv, render
from piano_sim.env import PianoEnv
from piano_sim.params import SimParams
from piano_sim.physics import decode_joint_action
from piano_sim.world import Goal, load


@pytest.fixture(scope="module")
def room():
    return load("room")


@pytest.fixture(scope="module")
def near_goal(room):
    """room with the goal two unanimous pushes away: episodes terminate within a few random steps."""
    start = room.start
    return dataclasses.replace(room, goal=Goal(start.x, start.y + 12.0, 8.0))


@pytest.mark.parametrize("action_mode", ["joint", "corners"])
@pytest.mark.parametrize("reward", ["sparse", "dense"])
def test_gymnasium_check_env(action_mode, reward):
    # made through the registry: the checker needs the spec to try the other render modes
    env = gym.make(ENV_ID, scenario="room", action_mode=action_mode, reward=reward, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's warnings are failures here
        check_env(env.unwrapped, skip_render_check=False)


def test_registered_id_makes_the_env():
    env = gym.make(ENV_ID, scenario="open", action_mode="corners", max_episode_steps=10)
    assert isinstance(env.unwrapped, PianoMoverEnv)
    assert env.action_space == gym.spaces.MultiDiscrete([4, 4, 4, 4])
    vec = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", scenario="open")
    assert isinstance(vec, PianoMoverVectorEnv) and vec.num_envs == 3


def test_pettingzoo_parallel_api(room):
    env = PianoMoverParallelEnv(room, max_episode_steps=200)
    parallel_api_test(env, num_cycles=300)
    assert env.agents == []  # the episode ended (truncated) within the test's cycles


def test_parallel_env_observes_levels_and_peer_bits(room):
    env = PianoMoverParallelEnv(room, reward="dense", max_episode_steps=50)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(50):
        actions = {a: int(rng.integers(4)) for a in env.agents}
        obs, rewards, terminated, truncated, _ = env.step(actions)
        levels = quantise(env.env.ranges)
        heard = peer_bits(obstacle_bits(levels))
        for i, agent in enumerate(env.possible_agents):
            assert obs[agent].tolist() == [*levels[i].tolist(), int(heard[i])]
            assert env.observation_space(agent).contains(obs[agent])
        assert len(set(rewards.values())) == 1  # the team reward
        assert env.state_space.contains(env.state())
        if not env.agents:
            break
    assert all(truncated.values()) and env.agents == []


def test_trajectory_equals_piano_env():
    """A random policy's joint actions give PianoEnv's poses, ranges, rewards and ends, step by step
    (on the small open world, where a random walk meets the walls)."""
    scenario = load("open")
    env = PianoMoverEnv(scenario, max_episode_steps=300)
    core = PianoEnv(scenario, SimParams(max_steps=300))
    env.reset(seed=3)
    core.reset(seed=3)
    env.action_space.seed(3)
    penalty = -1.0 / 300
    for _ in range(300):
        joint = int(env.action_space.sample())
        _, reward, terminated, truncated, info = env.step(joint)
        sim_obs, sim_reward, sim_terminated, sim_truncated, step = core.step(joint)
        assert env.pose == (sim_obs.x, sim_obs.y, sim_obs.theta)
        assert np.array_equal(env.ranges, sim_obs.ranges)
        assert (terminated, truncated, info["collided"]) == (sim_terminated, sim_truncated, step.collided)
        assert reward == (sim_reward if sim_reward else penalty if step.collided else 0.0)
        if terminated or truncated:
            break
    assert truncated and core.stats.collisions == info["collisions"] > 0


def test_corners_mode_is_the_joint_action(room):
    joint_env, corners_env = PianoMoverEnv(room), PianoMoverEnv(room, action_mode="corners")
    joint_env.reset(seed=0)
    corners_env.reset(seed=0)
    for joint in (0, 5, 85, 170, 255, 27, 228):
        a, b = joint_env.step(joint), corners_env.step(np.array(decode_joint_action(joint)))
        assert np.array_equal(a[0], b[0]) and a[1:4] == b[1:4]


def test_observation_layout(room):
    env = PianoMoverEnv(room)
    obs, _ = env.reset(seed=0)
    start, goal, world = room.start, room.goal, room.map
    assert obs.shape == (26,) and obs.dtype == np.float32
    assert np.allclose(obs[LAYOUT["pose"]], [start.x / world.width, start.y / world.height, 1.0, 0.0])
    diagonal = np.hypot(world.width, world.height)
    assert np.allclose(obs[LAYOUT["goal"]], [(goal.x - start.x) / diagonal, (goal.y - start.y) / diagonal])
    ranges = obs[LAYOUT["ranges"]]
    raw = env.ranges.reshape(-1)
    assert np.allclose(ranges, np.where(np.isinf(raw), 1.0, raw / 30.0))


def test_sparse_and_dense_rewards(near_goal):
    """Straight up into the goal: sparse pays 1 on arrival only, dense also pays each step's progress."""
    table = PianoEnv(near_goal).table
    straight = (table.rotation == 0) & (table.translation[:, 0] == 0)
    up = int(np.argmax(np.where(straight, table.translation[:, 1], -np.inf)))  # 2.83 up, no turn
    rewards = {}
    for mode in ("sparse", "dense"):
        env = PianoMoverEnv(near_goal, reward=mode)
        env.reset(seed=0)
        steps = [env.step(up) for _ in range(2)]
        assert [s[2] for s in steps] == [False, True]  # terminated on arrival
        rewards[mode] = [s[1] for s in steps]
    assert rewards["sparse"] == [0.0, 1.0]
    progress = 2 * table.translation[up, 1] / 12.0  # the goal starts 12 above the centre
    assert sum(rewards["dense"]) == pytest.approx(1.0 + progress)
    blocked = PianoMoverEnv(near_goal, reward="sparse", max_episode_steps=100)
    blocked.reset(seed=0)
    down = int(np.argmin(np.where(straight, table.translation[:, 1], np.inf)))
    collisions = [blocked.step(down)[1] for _ in range(40)]
    assert -1.0 / 100 in collisions  # the wall below: the paper's penalty, -1 / max steps


def test_dense_reward_sums_to_the_progress(room):
    env = PianoMoverEnv(room, reward="dense", max_episode_steps=100)
    sparse = PianoMoverEnv(room, reward="sparse", max_episode_steps=100)
    env.reset(seed=1)
    sparse.reset(seed=1)
    env.action_space.seed(1)
    total = 0.0
    for _ in range(100):
        joint = int(env.action_space.sample())
        total += env.step(joint)[1] - sparse.step(joint)[1]
    goal = np.array([room.goal.x, room.goal.y])
    d0 = np.linalg.norm(goal - [room.start.x, room.start.y])
    assert total == pytest.approx((d0 - np.linalg.norm(goal - env.pose[:2])) / d0, abs=1e-9)


@pytest.mark.parametrize("action_mode", ["joint", "corners"])
def test_vector_env_equals_separate_envs(near_goal, action_mode):
    """SyncVectorEnv over separate envs and the batch kernel: same observations, rewards, ends and infos,
    with episodes terminating (goal near) and truncating (10 steps) and NEXT_STEP autoresets."""
    n, kwargs = 6, {"action_mode": action_mode, "reward": "dense", "max_episode_steps": 10}
    vec = PianoMoverVectorEnv(near_goal, n, **kwargs)
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    sync = SyncVectorEnv([lambda: PianoMoverEnv(near_goal, **kwargs) for _ in range(n)])
    a, b = vec.reset(seed=7), sync.reset(seed=7)
    assert np.array_equal(a[0], b[0])
    vec.action_space.seed(7)
    ends = {"terminated": 0, "truncated": 0}
    for _ in range(60):
        actions = vec.action_space.sample()
        a, b = vec.step(actions), sync.step(actions)
        for x, y in zip(a[:4], b[:4], strict=True):
            assert np.array_equal(x, y)
        for key in ("collided", "moved", "reached", "steps", "collisions", "path_length"):
            assert np.array_equal(a[4][key], b[4][key]), key
        ends["terminated"] += int(a[2].sum())
        ends["truncated"] += int(a[3].sum())
    assert ends["terminated"] > 0 and ends["truncated"] > 0
    assert vec.observation_space.contains(a[0])


def test_render_draws_the_object_at_its_pose(room):
    env = PianoMoverEnv(room, render_mode="rgb_array", render_size=260)
    env.reset(seed=0)
    for joint in (0, 0, 0, 5, 5):
        env.step(joint)
    frame = env.render()
    world = room.map
    scale = 260 / max(world.width, world.height)
    assert frame.dtype == np.uint8
    assert frame.shape == (round(world.height * scale), round(world.width * scale), 3)
    x, y, _ = env.pose
    column, row = int(x * scale), int(frame.shape[0] - y * scale)
    assert tuple(frame[row, column]) == render.OBJECT  # the centre is inside the drawn rectangle
    assert tuple(frame[row, min(column + 40, frame.shape[1] - 1)]) != render.OBJECT  # 40 px away is not
    vec = PianoMoverVectorEnv(room, 2, render_mode="rgb_array", render_size=260)
    vec.reset(seed=0)
    frames = vec.render()
    assert len(frames) == 2 and frames[0].shape == frame.shape


@pytest.mark.parametrize(("kwargs", "reason"), [
    ({"action_mode": "pairs"}, "action_mode must be one of"),
    ({"reward": "shaped"}, "reward must be one of"),
    ({"render_mode": "human"}, "render_mode must be None or one of"),
    ({"max_episode_steps": 0}, "max_episode_steps must be a positive integer"),
    ({"max_episode_steps": 2.5}, "max_episode_steps must be a positive integer"),
    ({"render_size": -1}, "render_size must be a positive integer"),
    ({"scenario": "no_such_world"}, "not a shipped world"),
    ({"scenario": 3}, "scenario must be"),
])
def test_bad_options_refused_with_one_line(kwargs, reason):
    for make in (PianoMoverEnv, PianoMoverVectorEnv, PianoMoverParallelEnv):
        drop = "action_mode" if make is PianoMoverParallelEnv else None  # the corners push one by one
        options = {k: v for k, v in kwargs.items() if k != drop}
        if not options:
            continue
        with pytest.raises(ValueError, match=reason) as error:
            make(**options)
        assert "\n" not in str(error.value)
    with pytest.raises(ValueError, match="num_envs must be a positive integer"):
        PianoMoverVectorEnv("open", 0)


def test_bad_actions_refused(room):
    env = PianoMoverEnv(room)
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="not in Discrete"):
        env.step(256)
    parallel = PianoMoverParallelEnv(room)
    parallel.reset(seed=0)
    with pytest.raises(ValueError, match="no action for corner_3"):
        parallel.step({"corner_0": 0, "corner_1": 0, "corner_2": 0})
