"""Range sensors: hand-computed distances and levels next to walls, the range limit, the peer bit.

Rays of corner i point at theta + PUSH_ANGLES[i] + (-90, -45, 0, 45, 90) degrees.
"""

import math

import numpy as np
import pytest

from piano_contract.encoding import (
    RAY_OFFSETS,
    SENSOR_RANGE,
    obstacle_bit,
    obstacle_bits,
    peer_bits,
    quantise,
)
from piano_sim import collision
from piano_sim.env import PianoEnv
from piano_sim.params import SimParams
from piano_sim.physics import PUSH_ANGLES
from piano_sim.world import Goal, ObjectSpec, OccupancyMap, Pose2D, Scenario

SPEC = ObjectSpec()
R2 = math.sqrt(2.0)
INF = math.inf


def env_for(occ, start, resolution=1.0, origin=(0.0, 0.0)):
    world = OccupancyMap(occ, resolution, origin[0], origin[1])
    env = PianoEnv(Scenario("s", "<memory>", "<memory>", world, Pose2D(*start), Goal(-1e6, -1e6, 1.0)),
                   SimParams())
    env.reset()
    return env


def room():
    """100 x 100; free inside 15 <= x < 73, 16 <= y < 67. The object at (40, 50), theta 0 has its
    corners at (60, 60), (20, 60), (20, 40), (60, 40): 13 from the right wall (corners 0 and 3), 7 below
    the top wall (corners 0, 1), 5 from the left wall (corners 1, 2), 24 above the floor (2, 3)."""
    occ = np.zeros((100, 100), dtype=bool)
    occ[:, 73:] = True
    occ[67:, :] = True
    occ[:, :15] = True
    occ[:16, :] = True
    return occ


# rays of corner 0 at -45, 0, 45, 90, 135 deg; 1 at 45..225; 2 at 135..315; 3 at -135..45
ROOM_RANGES = np.array([
    [13 * R2, 13.0, 7 * R2, 7.0, 7 * R2],   # corner 0 (60, 60): right wall, right, top, top, top
    [7 * R2, 7.0, 5 * R2, 5.0, 5 * R2],     # corner 1 (20, 60): top, top, left, left, left
    [5 * R2, 5.0, 5 * R2, 24.0, INF],       # corner 2 (20, 40): left x3, floor, floor at 24 sqrt 2 > 30
    [INF, 24.0, 13 * R2, 13.0, 13 * R2],    # corner 3 (60, 40): floor at 33.9, floor, right x3
])
ROOM_LEVELS = np.array([
    [3, 2, 1, 1, 1],  # 18.38 -> 3, 13 -> 2, 9.90 -> 1, 7 -> 1
    [1, 1, 1, 0, 1],  # 7.07 -> 1, 5 -> 0
    [1, 0, 1, 4, 5],  # 24 -> 4, nothing within 30 -> 5
    [5, 4, 3, 2, 3],
])


def test_ray_directions_follow_push_angles():
    env = env_for(room(), (40.0, 50.0, 0.0))
    offsets = np.deg2rad([-90, -45, 0, 45, 90])
    np.testing.assert_allclose(env.ray_angles, PUSH_ANGLES[:, None] + offsets[None, :])
    np.testing.assert_allclose(RAY_OFFSETS, np.deg2rad([-90, -45, 0, 45, 90]))


def test_room_hand_computed_ranges_and_levels():
    env = env_for(room(), (40.0, 50.0, 0.0))
    obs = env.observe()
    assert obs.ranges.dtype == np.float32 and obs.ranges.shape == (4, 5)
    np.testing.assert_allclose(obs.ranges, ROOM_RANGES, rtol=1e-6)
    assert np.isinf(obs.ranges[2, 4]) and np.isinf(obs.ranges[3, 0])
    np.testing.assert_array_equal(quantise(obs.ranges), ROOM_LEVELS)


def test_room_rotated_a_quarter_turn_gives_the_same_readings():
    """Turn the world about (50, 50) by +90 deg: (x, y) -> (100 - y, x). The object goes to (50, 40),
    heading pi/2; every corner keeps its index, so the readings are the same."""
    occ = np.zeros((100, 100), dtype=bool)
    occ[73:, :] = True   # right wall x >= 73 -> y >= 73
    occ[:, :33] = True   # top wall y >= 67 -> x <= 33
    occ[:15, :] = True   # left wall x < 15 -> y < 15
    occ[:, 84:] = True   # floor y < 16 -> x > 84
    np.testing.assert_array_equal(occ, np.rot90(room(), -1))
    env = env_for(occ, (50.0, 40.0, math.pi / 2))
    obs = env.observe()
    np.testing.assert_allclose(obs.ranges, ROOM_RANGES, rtol=1e-6)
    np.testing.assert_array_equal(quantise(obs.ranges), ROOM_LEVELS)


def test_room_off_grid_pose_and_scaled_grid():
    """Shift the object by (0.3, -0.45) and use 0.5-unit cells with an offset origin: same geometry."""
    occ = np.repeat(np.repeat(room(), 2, axis=0), 2, axis=1)  # the same room in 0.5-unit cells
    origin = (-10.0, 5.0)
    env = env_for(occ, (40.0 + 0.3 + origin[0], 50.0 - 0.45 + origin[1], 0.0), resolution=0.5, origin=origin)
    obs = env.observe()
    dx, dy = 0.3, -0.45  # corners move right by 0.3 and down by 0.45
    expected = np.array([
        [(13 - dx) * R2, 13 - dx, (7 - dy) * R2, 7 - dy, (7 - dy) * R2],
        [(7 - dy) * R2, 7 - dy, (5 + dx) * R2, 5 + dx, (5 + dx) * R2],
        [(5 + dx) * R2, 5 + dx, (5 + dx) * R2, 24 + dy, INF],
        [INF, 24 + dy, (13 - dx) * R2, 13 - dx, (13 - dx) * R2],
    ])
    np.testing.assert_allclose(obs.ranges, expected, rtol=1e-6)


@pytest.mark.parametrize("theta", [0.0, 0.2, 0.7, -0.5, 1.3, 2.6, -2.2, math.pi])
def test_single_wall_at_any_heading(theta):
    """One straight wall x >= 128 in a 200 x 200 world, object centre (100, 100): a ray from P along u
    with u_x > 0 meets the wall after (128 - P_x) / u_x; nothing else lies within 30."""
    occ = np.zeros((200, 200), dtype=bool)
    occ[:, 128:] = True
    env = env_for(occ, (100.0, 100.0, theta))
    obs = env.observe()
    c, s = math.cos(theta), math.sin(theta)
    seen = 0
    for i, (bx, by) in enumerate([(20, 10), (-20, 10), (-20, -10), (20, -10)]):
        px = 100.0 + c * bx - s * by
        for j, offset in enumerate(np.deg2rad([-90, -45, 0, 45, 90])):
            ux = math.cos(theta + PUSH_ANGLES[i] + offset)
            d = (128.0 - px) / ux if ux > 1e-12 else INF
            expected = d if d <= SENSOR_RANGE else INF
            assert abs(d - SENSOR_RANGE) > 1e-3  # the case is not on the edge of the range
            if math.isinf(expected):
                assert math.isinf(obs.ranges[i, j]), (i, j, obs.ranges[i, j], d)
            else:
                seen += 1
                assert obs.ranges[i, j] == pytest.approx(expected, rel=1e-6), (i, j)
                assert quantise(obs.ranges[i, j]) == int(expected // 6)
    assert seen >= 2


def test_range_limit_and_map_edge():
    occ = np.zeros((60, 200), dtype=bool)
    grid = (occ, 1.0, 0.0, 0.0)
    occ[:, 100] = True
    # from x = 70.5: the wall face at 100 is 29.5 away; from 69.5 it is 30.5 away -> inf
    assert collision.ray_distance(*grid, 70.5, 30.5, 1.0, 0.0, 30.0) == pytest.approx(29.5)
    assert math.isinf(collision.ray_distance(*grid, 69.5, 30.5, 1.0, 0.0, 30.0))
    # exactly 30 away: whatever the float, the level is the top one
    at30 = collision.ray_distance(*grid, 70.0, 30.5, 1.0, 0.0, 30.0)
    assert quantise(np.array([at30]))[0] == 5
    # the map edge counts as an obstacle: 10.25 from the bottom edge, going down
    assert collision.ray_distance(*grid, 150.0, 10.25, 0.0, -1.0, 30.0) == pytest.approx(10.25)
    # up-left at 45 deg from (120.5, 50.5) to the wall face x = 101: 19.5 sqrt 2 = 27.58
    u = 1.0 / R2
    assert collision.ray_distance(*grid, 120.5, 40.5, -u, u, 30.0) == pytest.approx(19.5 * R2, rel=1e-9)
    # a ray that starts inside an obstacle reads 0
    assert collision.ray_distance(*grid, 100.5, 30.5, 1.0, 0.0, 30.0) == 0.0
    # a world with nothing within 30 of a corner reads all inf
    env = env_for(np.zeros((200, 200), dtype=bool), (100.0, 100.0, 0.4))
    assert np.isinf(env.observe().ranges).all()
    np.testing.assert_array_equal(quantise(env.observe().ranges), np.full((4, 5), 5))


def test_quantise_bin_edges():
    ranges = np.array([0.0, 5.99, 6.0, 11.99, 12.0, 18.0, 24.0, 29.99, 30.0, 45.0, np.inf], dtype=np.float32)
    np.testing.assert_array_equal(quantise(ranges), [0, 0, 1, 1, 2, 3, 4, 4, 5, 5, 5])
    assert quantise(np.full((4, 5), np.inf)).shape == (4, 5)
    # 4 levels over 12: bins of 4
    assert quantise(np.array([3.9, 4.0, 11.9, 12.0]), max_range=12.0, levels=4).tolist() == [0, 1, 2, 3]


def test_peer_bit():
    assert obstacle_bit(np.array([5, 5, 5, 5, 5])) == 0
    assert obstacle_bit(np.array([5, 5, 4, 5, 5])) == 1
    assert obstacle_bit(np.array([0, 5, 5, 5, 5])) == 1
    # a block of 2 x 2 cells seen by corner 0 only: (120, 110) looks at 45 deg onto (125, 115)
    occ = np.zeros((200, 200), dtype=bool)
    occ[115:117, 125:127] = True
    env = env_for(occ, (100.0, 100.0, 0.0))
    levels = quantise(env.observe().ranges)
    assert levels[0, 2] == 1  # 5 sqrt 2 = 7.07
    own = [obstacle_bit(levels[i]) for i in range(4)]
    assert own == [1, 0, 0, 0]
    heard = [int(any(own[k] for k in range(4) if k != i)) for i in range(4)]
    assert heard == [0, 1, 1, 1]
    assert obstacle_bits(levels).tolist() == own
    assert peer_bits(np.array(own)).tolist() == heard
    assert peer_bits(np.array([1, 1, 0, 0])).tolist() == [1, 1, 1, 1]
    assert peer_bits(np.array([0, 0, 0, 0])).tolist() == [0, 0, 0, 0]
    # the room: every corner sees something, everyone hears 1
    env = env_for(room(), (40.0, 50.0, 0.0))
    assert [obstacle_bit(quantise(env.observe().ranges)[i]) for i in range(4)] == [1, 1, 1, 1]
