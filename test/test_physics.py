"""Physics of the object against the paper's section 3.1 (and SPEC.md's reading of it).

Notation of the paper: long side 2a, short side 2b, push magnitude f, mass M, and (in its
moment formula) "t" standing for the force magnitude. The scale is fixed by SPEC.md: a
unanimous push moves the centre 4 units, i.e. f t^2 / (2M) = step / 4 for one corner's push.
"""

import math

import numpy as np
import pytest

from piano_sim.env import PianoEnv
from piano_sim.params import SimParams
from piano_sim.physics import (
    N_JOINT_ACTIONS,
    PUSH_ANGLES,
    corner_positions,
    decode_joint_action,
    encode_joint_action,
    joint_action_table,
    moment_of_inertia,
    world_motion,
)
from piano_sim.world import Goal, ObjectSpec, OccupancyMap, Pose2D, Scenario

SPEC = ObjectSpec()  # 40 x 20, mass 1
A, B, M = 20.0, 10.0, 1.0
STEP = 4.0
I_PAPER = M * (A ** 2 + B ** 2) / 3.0  # 500/3
# corner i's body-frame position, counter-clockwise from (+a, +b)
CORNERS = [(A, B), (-A, B), (-A, -B), (A, -B)]
ACTION_OF_ANGLE = {math.pi / 4: 0, 3 * math.pi / 4: 1, -3 * math.pi / 4: 2, -math.pi / 4: 3}


def open_scenario(theta=0.0, size=200, x=100.0, y=100.0):
    occ = np.zeros((size, size), dtype=bool)
    return Scenario("open", "<memory>", "<memory>", OccupancyMap(occ, 1.0), Pose2D(x, y, theta),
                    Goal(10.0, 10.0, 2.0))


def paper_motion(angles, f=1.0, spec=SPEC, step=STEP):
    """The paper's equations with explicit f and t: F t^2 / (2M) translation, M_P t^2 / (2I) rotation.

    t is chosen so that one push of magnitude f moves the centre by step/4.
    """
    a, b, mass = spec.a, spec.b, spec.mass
    corners = [(a, b), (-a, b), (-a, -b), (a, -b)]
    t2 = 2.0 * mass * (step / 4.0) / f  # f t^2 / (2M) = step / 4
    fx = sum(f * math.cos(p) for p in angles)
    fy = sum(f * math.sin(p) for p in angles)
    pairs = zip(corners, angles, strict=True)
    moment = sum(rx * f * math.sin(p) - ry * f * math.cos(p) for (rx, ry), p in pairs)  # z of r x f
    inertia = mass * (a ** 2 + b ** 2) / 3.0
    return fx * t2 / (2 * mass), fy * t2 / (2 * mass), moment * t2 / (2 * inertia)


# -- moment of inertia ------------------------------------------------------------------


def test_moment_of_inertia_is_m_a2_plus_b2_over_3():
    assert moment_of_inertia(SPEC) == pytest.approx(500.0 / 3.0, rel=1e-15)
    other = ObjectSpec(length=30.0, width=10.0, mass=2.0)  # a = 15, b = 5
    assert moment_of_inertia(other) == pytest.approx(2.0 * (225.0 + 25.0) / 3.0, rel=1e-15)


def test_corner_positions_counter_clockwise():
    np.testing.assert_array_equal(corner_positions(SPEC), np.array(CORNERS))
    np.testing.assert_allclose(PUSH_ANGLES, [math.pi / 4, 3 * math.pi / 4, -3 * math.pi / 4, -math.pi / 4])


# -- the worked example of section 3.1 --------------------------------------------------


@pytest.mark.parametrize("angles", [
    # corner 0..3 pushing tangentially counter-clockwise: 3pi/4, -3pi/4, -pi/4, pi/4
    (3 * math.pi / 4, -3 * math.pi / 4, -math.pi / 4, math.pi / 4),
    # the paper's list in the paper's order, read as corners 0..3: -3pi/4, 3pi/4, pi/4, -pi/4
    (-3 * math.pi / 4, 3 * math.pi / 4, math.pi / 4, -math.pi / 4),
    # clockwise tangential pushes
    (-math.pi / 4, math.pi / 4, 3 * math.pi / 4, -3 * math.pi / 4),
])
def test_worked_example_zero_translation_pure_rotation(angles):
    table = joint_action_table(SPEC, STEP)
    joint = encode_joint_action([ACTION_OF_ANGLE[p] for p in angles])
    # the paper: F_x = F_y = 0 exactly, so X = X0, Y = Y0
    assert table.translation[joint, 0] == 0.0 and table.translation[joint, 1] == 0.0
    assert bool(table.moves[joint]) and not bool(table.translates[joint])
    # theta = M_P t^2 / (2 I), the same for any f once f t^2 / (2M) = step / 4
    for f in (1.0, 2.5):
        _, _, theta = paper_motion(angles, f=f)
        assert table.rotation[joint] == pytest.approx(theta, rel=1e-12, abs=1e-15)
    assert table.rotation[joint] != 0.0


def test_worked_example_tangential_rotation_value():
    """All four corners pushing counter-clockwise: M_P = 4 f (a + b) / sqrt 2."""
    table = joint_action_table(SPEC, STEP)
    joint = encode_joint_action([1, 2, 3, 0])
    f = 1.0
    t2 = 2 * M * (STEP / 4) / f
    expected = 4 * f * (A + B) / math.sqrt(2) * t2 / (2 * I_PAPER)  # = 0.50912... rad
    assert expected == pytest.approx(0.5091168824543142, rel=1e-12)
    assert table.rotation[joint] == pytest.approx(expected, rel=1e-12)
    assert table.rotation[encode_joint_action([3, 0, 1, 2])] == pytest.approx(-expected, rel=1e-12)


def test_worked_example_through_env_step_keeps_centre_bit_for_bit():
    env = PianoEnv(open_scenario(theta=0.3), SimParams())
    env.reset(seed=0)
    joint = encode_joint_action([1, 2, 3, 0])
    obs, _, _, _, info = env.step(joint)
    assert obs.x == 100.0 and obs.y == 100.0  # no translation at all
    assert info.moved and not info.collided and info.distance == 0.0
    assert obs.theta == pytest.approx(0.3 + 0.5091168824543142, abs=1e-12)


# -- unanimous push -----------------------------------------------------------------------


@pytest.mark.parametrize("heading", [0.0, 0.3, math.pi / 2, 2.5, -math.pi / 3, -2.9, math.pi / 7])
def test_unanimous_push_moves_4_units_in_rotated_frame(heading):
    env = PianoEnv(open_scenario(theta=heading), SimParams())
    for k in range(4):
        env.reset()
        joint = encode_joint_action([k] * 4)
        assert joint == 85 * k
        obs, _, _, _, info = env.step(joint)
        direction = heading + PUSH_ANGLES[k]
        assert obs.x - 100.0 == pytest.approx(4.0 * math.cos(direction), abs=1e-12)
        assert obs.y - 100.0 == pytest.approx(4.0 * math.sin(direction), abs=1e-12)
        assert math.hypot(obs.x - 100.0, obs.y - 100.0) == pytest.approx(4.0, abs=1e-12)
        assert info.distance == pytest.approx(4.0, abs=1e-12)
        # no rotation: the four moments of a unanimous push cancel
        assert math.remainder(obs.theta - heading, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
        assert env.stats.path_length == pytest.approx(4.0, abs=1e-12)


def test_step_length_scales_unanimous_push():
    table = joint_action_table(SPEC, step_length=10.0)
    np.testing.assert_allclose(np.hypot(*table.translation[85 * 2]), 10.0, rtol=1e-14)
    assert table.rotation[85 * 2] == 0.0


# -- one corner's moment ------------------------------------------------------------------


def test_single_corner_moment_matches_paper():
    """Corner 3 at (a, -b) pushing pi/4: M_P = a t sin(pi/4) + b t cos(pi/4) (t standing for f)."""
    f = 1.7
    r = corner_positions(SPEC)[3]
    assert tuple(r) == (A, -B)
    u = f * np.array([math.cos(PUSH_ANGLES[0]), math.sin(PUSH_ANGLES[0])])
    moment = r[0] * u[1] - r[1] * u[0]  # z of r x f, the paper's determinant
    assert moment == pytest.approx(A * f * math.sin(math.pi / 4) + B * f * math.cos(math.pi / 4), rel=1e-14)
    _, _, theta = paper_motion([math.pi / 4] * 4, f=f)  # sanity: unanimous has no rotation
    assert theta == pytest.approx(0.0, abs=1e-14)


@pytest.mark.parametrize("others", [(0, 0, 0), (1, 2, 3), (3, 3, 1), (2, 0, 1)])
def test_single_corner_rotation_by_superposition(others):
    """The rotation is linear in the pushes: flipping corner 3 from pi/4 to the opposite -3pi/4 changes
    theta by twice the single-corner rotation (a sin pi/4 + b cos pi/4) f t^2 / (2I), and moves the
    centre by twice one push's displacement, whatever the other corners do."""
    table = joint_action_table(SPEC, STEP)
    j_plus = encode_joint_action([*others, 0])
    j_minus = encode_joint_action([*others, 2])
    f = 1.0
    t2 = 2 * M * (STEP / 4) / f
    theta_single = (A * f * math.sin(math.pi / 4) + B * f * math.cos(math.pi / 4)) * t2 / (2 * I_PAPER)
    assert table.rotation[j_plus] - table.rotation[j_minus] == pytest.approx(2 * theta_single, rel=1e-12)
    diff = table.translation[j_plus] - table.translation[j_minus]
    one_push = (STEP / 4) * np.array([math.cos(math.pi / 4), math.sin(math.pi / 4)])
    np.testing.assert_allclose(diff, 2 * one_push, rtol=1e-12)


# -- the whole table against an independent reading -----------------------------------


def test_table_matches_paper_equations_for_all_256():
    table = joint_action_table(SPEC, STEP)
    for joint in range(N_JOINT_ACTIONS):
        actions = [(joint // 4 ** i) % 4 for i in range(4)]
        angles = [float(PUSH_ANGLES[a]) for a in actions]
        tx, ty, theta = paper_motion(angles)
        assert table.translation[joint, 0] == pytest.approx(tx, abs=1e-12)
        assert table.translation[joint, 1] == pytest.approx(ty, abs=1e-12)
        assert table.rotation[joint] == pytest.approx(theta, abs=1e-12)
        np.testing.assert_array_equal(table.corner_actions[joint], actions)


def test_16_still_and_20_pure_rotations():
    table = joint_action_table(SPEC, STEP)
    no_translation = (table.translation == 0.0).all(axis=1)
    assert int(no_translation.sum()) == 36  # 2 of 4 corners push +x and 2 push +y: 6 * 6
    still = no_translation & (table.rotation == 0.0)
    pure_rotation = no_translation & (table.rotation != 0.0)
    assert int(still.sum()) == 16
    assert int(pure_rotation.sum()) == 20
    assert int((~table.moves).sum()) == 16
    np.testing.assert_array_equal(~table.moves, still)
    np.testing.assert_array_equal(table.translates, ~no_translation)
    assert np.isnan(table.translation_angle[no_translation]).all()
    # the exact cancellations agree with the float reading of the paper's equations
    for joint in range(N_JOINT_ACTIONS):
        tx, ty, theta = paper_motion([float(PUSH_ANGLES[(joint // 4 ** i) % 4]) for i in range(4)])
        assert bool(still[joint]) == (abs(tx) < 1e-9 and abs(ty) < 1e-9 and abs(theta) < 1e-9)


def test_translation_angle_is_body_frame_direction():
    table = joint_action_table(SPEC, STEP)
    for k in range(4):
        assert table.translation_angle[85 * k] == pytest.approx(PUSH_ANGLES[k], abs=1e-12)
    moving = table.translates
    length = np.hypot(*table.translation[moving].T)
    np.testing.assert_allclose(np.cos(table.translation_angle[moving]) * length, table.translation[moving, 0],
                               atol=1e-12)
    np.testing.assert_allclose(np.sin(table.translation_angle[moving]) * length, table.translation[moving, 1],
                               atol=1e-12)


def test_world_motion_rotates_body_translation():
    table = joint_action_table(SPEC, STEP)
    joint = encode_joint_action([0, 0, 3, 0])
    bx, by = table.translation[joint]
    theta = 1.1
    dx, dy, dth = world_motion(table, joint, theta)
    assert dx == pytest.approx(math.cos(theta) * bx - math.sin(theta) * by, abs=1e-14)
    assert dy == pytest.approx(math.sin(theta) * bx + math.cos(theta) * by, abs=1e-14)
    assert dth == table.rotation[joint]


# -- joint action encoding ----------------------------------------------------------------


def test_encode_decode_round_trip():
    for joint in range(N_JOINT_ACTIONS):
        actions = decode_joint_action(joint)
        assert all(0 <= a < 4 for a in actions)
        assert sum(a * 4 ** i for i, a in enumerate(actions)) == joint
        assert encode_joint_action(actions) == joint
    assert encode_joint_action([1, 2, 3, 0]) == 1 + 2 * 4 + 3 * 16
    assert decode_joint_action(255) == (3, 3, 3, 3)
    assert decode_joint_action(64) == (0, 0, 0, 1)


@pytest.mark.parametrize("bad", [-1, 256, 1000])
def test_decode_rejects_out_of_range(bad):
    with pytest.raises(ValueError):
        decode_joint_action(bad)


@pytest.mark.parametrize("bad", [[0, 0, 0], [0, 0, 0, 4], [-1, 0, 0, 0], [0, 0, 0, 0, 0]])
def test_encode_rejects_bad_actions(bad):
    with pytest.raises(ValueError):
        encode_joint_action(bad)


def test_env_rejects_bad_joint_action():
    env = PianoEnv(open_scenario(), SimParams())
    env.reset()
    for bad in (-1, 256):
        with pytest.raises(ValueError):
            env.step(bad)


def test_pure_sideways_translation_is_2_sqrt2():
    """All four x-signs +1, y-signs (+, +, -, -): +x by (step/4) * 4 / sqrt 2 = 2 sqrt 2, no turn."""
    table = joint_action_table(SPEC, STEP)
    for actions, direction in (([0, 0, 3, 3], (1, 0)), ([1, 1, 2, 2], (-1, 0)),
                               ([0, 1, 1, 0], (0, 1)), ([3, 2, 2, 3], (0, -1))):
        joint = encode_joint_action(actions)
        assert table.rotation[joint] == 0.0
        expected = 2 * math.sqrt(2) * np.array(direction)
        np.testing.assert_allclose(table.translation[joint], expected, atol=1e-14)
