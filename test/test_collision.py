"""Collision of the rectangle against the map: checked along the motion, no tunnelling.

The one-cell wall tests use a wall that spans the whole map, so the object can only reach the
other side by passing through it; and since the wall is a straight strip, "the rectangle
touches the wall" is exact geometry: the largest corner coordinate reaches the strip.
"""

import math

import numpy as np
import pytest

from piano_sim import collision
from piano_sim.env import PianoEnv
from piano_sim.params import SimParams
from piano_sim.physics import encode_joint_action
from piano_sim.world import Goal, ObjectSpec, OccupancyMap, Pose2D, Scenario

SPEC = ObjectSpec()
A, B = SPEC.a, SPEC.b
CORNERS = np.array([[A, B], [-A, B], [-A, -B], [A, -B]])
N_ACTIONS = 256


def scenario(occ, resolution=1.0, origin=(0.0, 0.0), start=(50.0, 50.0, 0.0)):
    world = OccupancyMap(occ, resolution, origin[0], origin[1])
    return Scenario("test", "<memory>", "<memory>", world, Pose2D(*start), Goal(-1e6, -1e6, 1.0))


def corner_coords(x, y, theta):
    """World corners for arrays of poses: (n, 4) xs and ys."""
    x, y, theta = np.atleast_1d(x), np.atleast_1d(y), np.atleast_1d(theta)
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    xs = x[:, None] + c * CORNERS[:, 0] - s * CORNERS[:, 1]
    return xs, y[:, None] + s * CORNERS[:, 0] + c * CORNERS[:, 1]


def sweep_wall(env, wall_lo, axis, headings, gaps, steps_per_action):
    """Drive every joint action repeatedly from poses next to a wall strip [wall_lo, wall_lo + cell).

    axis 0: vertical wall, object on the low-x side; axis 1: horizontal wall, object below.
    Returns (moved, collided, closest approach) counts for the non-vacuity checks.
    """
    world = env.scenario.map
    fine = collision.boundary_samples(SPEC, world.resolution, 0.05)
    moved = collided = 0
    closest = math.inf
    f = np.linspace(0.0, 1.0, 41)
    for heading in headings:
        xs, ys = corner_coords(0.0, 0.0, heading)
        extent = (xs if axis == 0 else ys).max()
        for gap in gaps:
            centre = wall_lo - gap - extent
            start = (centre, 50.0, heading) if axis == 0 else (50.0 + world.origin_x, centre, heading)
            for joint in range(N_ACTIONS):
                env.x, env.y, env.theta = start
                env.stats.collisions = 0
                for _ in range(steps_per_action):
                    x0, y0, th0 = env.x, env.y, env.theta
                    obs, _, _, _, info = env.step(joint)
                    pos = obs.x if axis == 0 else obs.y
                    # centre never beyond the wall: it stays at least b from the near face
                    assert pos <= wall_lo - B + 1e-9, (heading, gap, joint, obs)
                    if not info.moved:
                        assert (obs.x, obs.y, obs.theta) == (x0, y0, th0)
                        collided += int(info.collided)
                        break  # deterministic: the same action from the same pose does the same again
                    moved += 1
                    # the end pose: no fine boundary point in an occupied cell or outside the map
                    assert not collision.points_blocked(world.occupied, world.resolution, world.origin_x,
                                                        world.origin_y, fine, obs.x, obs.y, obs.theta)
                    # along the motion (linear in x, y, theta, end pose last): never into the strip
                    dth = math.remainder(obs.theta - th0, 2 * math.pi)
                    mx, my = corner_coords(x0 + f * (obs.x - x0), y0 + f * (obs.y - y0), th0 + f * dth)
                    m = mx if axis == 0 else my
                    assert m[-1].max() < wall_lo, (heading, gap, joint, m[-1])  # exact at the end pose
                    assert m.max() < wall_lo + 0.01, (heading, gap, joint, m.max())
                    closest = min(closest, wall_lo - m[-1].max())
                assert env.stats.collisions <= steps_per_action
    return moved, collided, closest


def test_one_cell_vertical_wall_never_crossed():
    occ = np.zeros((100, 120), dtype=bool)
    occ[:, 60] = True  # the strip 60 <= x < 61, the whole height
    env = PianoEnv(scenario(occ), SimParams(max_steps=10 ** 9))
    env.reset()
    headings = np.linspace(-math.pi, math.pi, 10, endpoint=False) + 0.0137
    moved, collided, closest = sweep_wall(env, 60.0, 0, headings, gaps=(0.3, 2.9), steps_per_action=6)
    assert moved > 10_000 and collided > 2_000  # both branches exercised (at most 1 collision a run)
    assert closest < 0.5  # the object did get right up to the wall


def test_one_cell_horizontal_wall_never_crossed_offset_grid():
    """Resolution 0.5 (a wall 0.5 units thick) and a shifted origin: the rules are in cells."""
    res, origin = 0.5, (-7.0, 3.0)
    occ = np.zeros((200, 240), dtype=bool)  # 120 x 100 units
    wall_row = 140
    occ[wall_row, :] = True
    wall_lo = origin[1] + wall_row * res  # 73.0
    env = PianoEnv(scenario(occ, res, origin), SimParams(max_steps=10 ** 9))
    env.reset()
    headings = np.linspace(-math.pi, math.pi, 8, endpoint=False) + 0.31
    moved, collided, closest = sweep_wall(env, wall_lo, 1, headings, gaps=(0.2,), steps_per_action=6)
    assert moved > 2_000 and collided > 600
    assert closest < 0.25


def test_sweep_catches_a_long_jump_through_a_thin_wall():
    """One motion of 30 units across a one-cell wall: both end poses are free, the motion is not."""
    occ = np.zeros((100, 120), dtype=bool)
    occ[:, 60] = True
    world = OccupancyMap(occ, 1.0)
    for theta in (0.0, 0.4, math.pi / 2, 2.0):
        assert collision.pose_is_free(world, SPEC, 35.0, 50.0, theta)
        assert collision.pose_is_free(world, SPEC, 85.0, 50.0, theta)
        assert not collision.motion_is_free(world, SPEC, 35.0, 50.0, theta, 50.0, 0.0, 0.0)
        assert collision.motion_is_free(world, SPEC, 35.0, 50.0, theta, -5.0, 0.0, 0.0)


def test_sweep_catches_a_rotation_through_a_wall():
    """Turning half a turn from upright: upright is free, but lying down half-way overlaps the wall."""
    occ = np.zeros((100, 120), dtype=bool)
    occ[:, 60] = True
    world = OccupancyMap(occ, 1.0)
    x = 60.0 - 15.0  # upright the object reaches x = 55; lying it would reach 65
    assert collision.pose_is_free(world, SPEC, x, 50.0, math.pi / 2)
    assert collision.pose_is_free(world, SPEC, x, 50.0, 3 * math.pi / 2)
    assert not collision.pose_is_free(world, SPEC, x, 50.0, 0.0)
    assert not collision.motion_is_free(world, SPEC, x, 50.0, math.pi / 2, 0.0, 0.0, math.pi)
    assert collision.motion_is_free(world, SPEC, x, 50.0, math.pi / 2, 0.0, 0.0, 0.2)


def test_pose_check_sees_an_obstacle_inside_the_rectangle():
    occ = np.zeros((100, 100), dtype=bool)
    occ[50, 50] = True  # one cell under the centre, far from the boundary
    world = OccupancyMap(occ, 1.0)
    assert not collision.pose_is_free(world, SPEC, 50.5, 50.5, 0.3)
    assert not collision.pose_is_free(world, SPEC, 53.7, 46.2, 0.3)  # the cell off-centre, still inside
    assert collision.pose_is_free(world, SPEC, 50.5, 50.5 + 25.0, 0.3)
    # the boundary alone (what the sweep checks) misses it: an obstacle enters through the boundary
    assert not collision.points_blocked(occ, 1.0, 0.0, 0.0, collision.boundary_samples(SPEC, 1.0),
                                        50.5, 50.5, 0.3)


def test_step_into_wall_leaves_pose_unchanged_and_counts_collision():
    occ = np.zeros((100, 120), dtype=bool)
    occ[:, 60] = True
    start = (60.0 - A - 1.0, 50.0, 0.0)  # the front edge 1 unit from the wall
    env = PianoEnv(scenario(occ, start=start), SimParams())
    env.reset()
    push_right = encode_joint_action([0, 0, 3, 3])  # +x, no turn: (1,1)+(1,1)+(1,-1)+(1,-1), 2 sqrt 2
    for n in range(1, 4):
        obs, reward, terminated, truncated, info = env.step(push_right)
        assert (obs.x, obs.y, obs.theta) == start  # bit for bit
        assert info.collided and not info.moved and info.distance == 0.0
        assert env.stats.collisions == n and env.stats.steps == n
        assert env.stats.path_length == 0.0
        assert reward == 0.0 and not terminated and not truncated
    # the opposite push is free and moves
    obs, _, _, _, info = env.step(encode_joint_action([1, 1, 2, 2]))
    assert info.moved and not info.collided and obs.theta == 0.0
    assert obs.x == pytest.approx(start[0] - 2 * math.sqrt(2), abs=1e-12) and obs.y == start[1]
    assert env.stats.collisions == 3


@pytest.mark.parametrize("joint, start", [
    (encode_joint_action([2, 2, 2, 2]), (A + 2.0, 50.0, 0.0)),  # out through x = 0
    (encode_joint_action([0, 0, 0, 0]), (100.0 - A - 2.0, 100.0 - B - 2.0, 0.0)),  # through the corner
    (encode_joint_action([1, 1, 1, 1]), (50.0, 100.0 - 23.0, -math.pi / 4)),  # rotated, up
])
def test_leaving_the_map_is_a_collision(joint, start):
    occ = np.zeros((100, 100), dtype=bool)
    env = PianoEnv(scenario(occ, start=start), SimParams())
    env.reset()
    collisions = 0
    for _ in range(5):
        before = (env.x, env.y, env.theta)
        obs, _, _, _, info = env.step(joint)
        collisions += int(info.collided)
        if info.collided:
            assert (obs.x, obs.y, obs.theta) == before
        # the whole object stays inside the map
        cx, cy = corner_coords(obs.x, obs.y, obs.theta)
        assert cx.min() >= 0.0 and cy.min() >= 0.0 and cx.max() < 100.0 and cy.max() < 100.0
    assert collisions >= 4
    assert env.stats.collisions == collisions


def test_free_step_in_open_space_moves():
    occ = np.zeros((200, 200), dtype=bool)
    env = PianoEnv(scenario(occ, start=(100.0, 100.0, 0.7)), SimParams())
    env.reset()
    moving = [j for j in range(N_ACTIONS) if env.table.moves[j]]
    assert len(moving) == 240
    for joint in moving:
        env.reset()
        obs, _, _, _, info = env.step(joint)
        assert info.moved and not info.collided
        assert (obs.x, obs.y, obs.theta) != (100.0, 100.0, 0.7)
    assert env.stats.collisions == 0
    # the 16 cancelling actions do not move and are not collisions
    for joint in (j for j in range(N_ACTIONS) if not env.table.moves[j]):
        env.reset()
        obs, _, _, _, info = env.step(joint)
        assert not info.moved and not info.collided
        assert (obs.x, obs.y, obs.theta) == (100.0, 100.0, 0.7)


def test_boundary_samples_are_dense_and_on_the_boundary():
    pts = collision.boundary_samples(SPEC, 1.0)
    on_long = np.isclose(np.abs(pts[:, 1]), B) & (np.abs(pts[:, 0]) <= A + 1e-12)
    on_short = np.isclose(np.abs(pts[:, 0]), A) & (np.abs(pts[:, 1]) <= B + 1e-12)
    assert (on_long | on_short).all()
    for corner in CORNERS:
        assert np.isclose(pts, corner).all(axis=1).any()
    # consecutive samples along the perimeter are at most half a cell apart
    closed = np.vstack([pts, pts[:1]])
    assert np.hypot(*np.diff(closed, axis=0).T).max() <= 0.5 + 1e-12
    assert len(pts) >= 2 * (2 * A + 2 * B)
    # at a finer resolution the spacing follows the cells
    fine = collision.boundary_samples(SPEC, 0.25)
    assert np.hypot(*np.diff(np.vstack([fine, fine[:1]]), axis=0).T).max() <= 0.125 + 1e-12


def test_boundary_chunks_hold_their_points():
    pts = collision.boundary_samples(SPEC, 1.0)
    chunks = collision.boundary_chunks(pts)
    assert len(chunks) == math.ceil(len(pts) / collision.CHUNK)
    for k, (cx, cy, radius) in enumerate(chunks):
        run = pts[k * collision.CHUNK:(k + 1) * collision.CHUNK]
        assert np.hypot(run[:, 0] - cx, run[:, 1] - cy).max() <= radius + 1e-12
    assert chunks[:, 2].max() < 0.5 * (A + B)  # small discs: far smaller than the rectangle's


@pytest.mark.parametrize("resolution, origin", [(1.0, (0.0, 0.0)), (0.37, (-3.1, 2.2))])
def test_chunked_check_is_the_point_check(resolution, origin):
    """The chunked boundary check (the sweep's) gives exactly the point-by-point answer: random walls,
    poses near them, inside them and off the map; some chunks are skipped, both answers occur."""
    rng = np.random.default_rng(7)
    cells = int(120 / resolution)
    occ = np.zeros((cells, cells), dtype=bool)
    for _ in range(25):  # random blocks and one-cell lines
        r, c = rng.integers(0, cells, 2)
        h, w = (1, rng.integers(1, 30)) if rng.random() < 0.5 else rng.integers(1, 12, 2)
        occ[r:r + h, c:c + w] = True
    world = OccupancyMap(occ, resolution, *origin)
    clearance = collision.clearance_map(world)
    pts = collision.boundary_samples(SPEC, resolution)
    chunks = collision.boundary_chunks(pts)
    answers = {True: 0, False: 0}
    skipped = 0
    for _ in range(3000):
        x = origin[0] + rng.uniform(-10, 130)
        y = origin[1] + rng.uniform(-10, 130)
        theta = rng.uniform(-math.pi, math.pi)
        point = collision.points_blocked(occ, resolution, *origin, pts, x, y, theta)
        chunked = collision.chunks_blocked(occ, clearance, resolution, *origin, pts, chunks, x, y, theta)
        assert chunked == point, (x, y, theta)
        answers[point] += 1
        c, s = math.cos(theta), math.sin(theta)
        skipped += sum(collision.clearance_at(clearance, resolution, *origin, x + c * cx - s * cy,
                                              y + s * cx + c * cy) > r for cx, cy, r in chunks)
    assert min(answers.values()) > 100
    assert skipped > 3000 * len(chunks) // 4
