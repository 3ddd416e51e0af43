"""The three kinds of agent against values computed by hand: the corners' Q-learning (free move,
collision, step without motion), the training agent's TD(0) (move, goal, blocked step with and
without the blocked-target refinement, direction and its seeded tie-break), and the intermediate
agent on constructed cases (sector at several headings, brute force over all 256 joint actions,
the deadlock rule level by level, the paper's pure-rotation example)."""

import itertools
import math

import numpy as np
import pytest

from intermediate_agent.params import IntermediateParams
from intermediate_agent.selector import IntermediateAgent
from learning_agents.params import LearnerParams
from learning_agents.qlearning import CornerLearner, state_index
from piano_sim.physics import (
    N_JOINT_ACTIONS,
    PUSH_ANGLES,
    encode_joint_action,
    joint_action_table,
    world_motion,
)
from piano_sim.world import ObjectSpec
from training_agent.params import TrainingParams
from training_agent.td import NEIGHBOUR_ANGLES, Grid, TDTrainingAgent

TABLE = joint_action_table(ObjectSpec(), 4.0)
PENALTY = -1.0 / 5000


# -- corner learners: Q-learning -----------------------------------------------------------

def test_learner_defaults_are_the_papers():
    p = LearnerParams()
    assert (p.alpha, p.gamma, p.initial_q, p.penalty) == (0.1, 0.9, 2.0, PENALTY)
    learner = CornerLearner(2)
    assert learner.q.shape == (15_552, 4)
    assert (learner.q == 2.0).all()


def test_state_index_by_hand():
    # levels as base-6 digits, ray 0 least significant, the peer bit on top (6^5 = 7776)
    assert state_index(np.array([1, 2, 3, 4, 5]), 1, 6) == 1 + 2 * 6 + 3 * 36 + 4 * 216 + 5 * 1296 + 7776
    assert state_index(np.zeros(5, dtype=int), 0, 6) == 0
    assert state_index(np.full(5, 5), 1, 6) == 15_551
    both = state_index(np.array([[0, 0, 0, 0, 1], [5, 0, 0, 0, 0]]), np.array([0, 1]), 6)
    assert both.tolist() == [1296, 5 + 7776]


def test_q_update_free_move_bootstraps_on_max_next():
    learner = CornerLearner(0)
    s, s2 = 10, 20
    learner.q[s2] = [2.0, 1.5, 3.0, 0.5]
    new = learner.update(s, 1, s2, collided=False, moved=True)
    # (1 - 0.1) * 2.0 + 0.1 * (0 + 0.9 * 3.0) = 1.8 + 0.27
    assert new == pytest.approx(2.07, abs=1e-15)
    assert learner.q[s, 1] == new
    assert (learner.q[s, [0, 2, 3]] == 2.0).all()  # only Q(s, o) changes
    assert (learner.q[s2] == [2.0, 1.5, 3.0, 0.5]).all()


def test_q_update_collision_penalty_and_own_bootstrap():
    learner = CornerLearner(1)
    s, s2 = 7, 8
    learner.q[s2] = 3.0  # a larger max Q(s', .) must be ignored after a collision
    new = learner.update(s, 2, s2, collided=True, moved=False)
    # 0.9 * 2.0 + 0.1 * (-1/5000 + 0.9 * 2.0) = 1.8 + 0.17998
    assert new == pytest.approx(1.97998, abs=1e-12)
    # a second collision from there: bootstrap on the new Q(s, o)
    new2 = learner.update(s, 2, s2, collided=True, moved=False)
    assert new2 == pytest.approx(0.9 * 1.97998 + 0.1 * (PENALTY + 0.9 * 1.97998), abs=1e-12)


def test_q_update_step_without_motion_uses_own_value_no_penalty():
    learner = CornerLearner(3)
    s, s2 = 3, 4
    learner.q[s2] = 5.0
    learner.q[s, 0] = 1.0
    new = learner.update(s, 0, s2, collided=False, moved=False)
    assert new == pytest.approx(0.9 * 1.0 + 0.1 * 0.9 * 1.0, abs=1e-15)  # 0.99


def test_q_update_sequence_of_transitions():
    learner = CornerLearner(0, LearnerParams(alpha=0.5, gamma=0.5, initial_q=1.0, penalty=-0.1))
    learner.update(0, 0, 1, collided=False, moved=True)  # 0.5 + 0.5 * 0.5 * 1 = 0.75
    assert learner.q[0, 0] == pytest.approx(0.75)
    learner.update(1, 3, 0, collided=False, moved=True)  # 0.5 + 0.5 * 0.5 * max(0.75, 1, 1, 1) = 0.75
    assert learner.q[1, 3] == pytest.approx(0.75)
    learner.q[2] = 0.0
    learner.update(2, 0, 2, collided=False, moved=True)  # 0 + 0.5 * 0.5 * 0 = 0
    assert learner.q[2, 0] == 0.0
    learner.update(0, 0, 1, collided=True, moved=False)  # 0.375 + 0.5 * (-0.1 + 0.5 * 0.75)
    assert learner.q[0, 0] == pytest.approx(0.375 + 0.5 * (-0.1 + 0.375))


def test_corner_batch_takes_its_push_and_hears_the_or_of_the_other_three_bits():
    """The command as it travels (every corner's push and bit, (N, 4)): each corner's state after it is its
    levels plus the peers' digit when any other corner told 1, its own bit aside; its action its own push."""
    from learning_agents.batch import CornerBatch

    told = np.array(list(itertools.product([0, 1], repeat=4)), dtype=np.uint8)  # every pattern, a copy each
    n = len(told)
    pushes = np.random.default_rng(0).integers(0, 4, (n, 4))
    far = np.full((n, 4, 5), np.inf, dtype=np.float32)  # every level the top one: own bit 0
    no = np.zeros(n, dtype=bool)
    for corner in range(4):
        batch = CornerBatch(CornerLearner(corner), n)
        top = batch.bit_digit - 1  # the five top levels' index
        batch.observe(np.arange(n), far, 30.0, np.zeros(n, dtype=np.int64), no, no)
        batch.command(pushes, told, np.ones(n, dtype=bool), no)
        heard = [any(row[j] for j in range(4) if j != corner) for row in told.tolist()]
        assert batch.prev_state.tolist() == [top + batch.bit_digit * h for h in heard]
        assert batch.prev_action.tolist() == pushes[:, corner].tolist() and batch.armed.all()


def test_learner_rejects_bad_corner_and_table():
    with pytest.raises(ValueError):
        CornerLearner(4)
    with pytest.raises(ValueError, match="shape"):
        CornerLearner(0).load_table(np.zeros((100, 4)))


# -- training agent: TD(0) -------------------------------------------------------------------

def td_agent(seed=0, **kw) -> TDTrainingAgent:
    params = TrainingParams(blocked_penalty=PENALTY, **kw)
    return TDTrainingAgent(Grid(0.0, 0.0, 100.0, 100.0, 10.0), params, seed)


def test_training_defaults_and_grid():
    p = TrainingParams()
    assert (p.alpha, p.gamma, p.initial_v, p.goal_reward, p.cell_size) == (0.1, 0.9, 2.0, 1.0, 10.0)
    agent = td_agent()
    assert agent.v.shape == (10, 10) and (agent.v == 2.0).all()
    assert agent.grid.cell(15.0, 25.0) == (2, 1)
    assert agent.grid.cell(-5.0, 1e6) == (9, 0)  # clamped


def test_td_update_on_a_move():
    agent = td_agent()
    agent.v[1, 2] = 3.0
    agent.update(15.0, 15.0, 25.0, 15.0, reached=False, collided=False, moved=True)
    assert agent.v[1, 1] == pytest.approx(2.0 + 0.1 * (0.9 * 3.0 - 2.0), abs=1e-15)  # 2.07
    assert agent.v[1, 2] == 3.0
    # a move inside the same cell: V(s) += alpha (gamma V(s) - V(s))
    agent.update(12.0, 12.0, 14.0, 14.0, reached=False, collided=False, moved=True)
    assert agent.v[1, 1] == pytest.approx(2.07 + 0.1 * (0.9 * 2.07 - 2.07))


def test_td_update_on_reaching_the_goal_is_terminal():
    agent = td_agent()
    agent.v[5, 6] = 7.0  # the cell reached: no bootstrap from it
    agent.update(55.0, 55.0, 65.0, 55.0, reached=True, collided=False, moved=True)
    assert agent.v[5, 5] == pytest.approx(2.0 + 0.1 * (1.0 - 2.0), abs=1e-15)  # 1.9
    assert agent.v[5, 6] == 7.0


def test_td_blocked_step_with_target_refinement():
    agent = td_agent()
    agent.v[1, 2] = 3.0
    assert agent.direction(15.0, 15.0) == 0.0  # east, toward the 3.0
    agent.update(15.0, 15.0, 15.0, 15.0, reached=False, collided=True, moved=False)
    v_s = 2.0 + 0.1 * (PENALTY + 0.9 * 2.0 - 2.0)  # 1.97998
    assert agent.v[1, 1] == pytest.approx(v_s, abs=1e-15)
    # V[target] += alpha (0 + gamma V[current] - V[target]), V[current] as just updated
    assert agent.v[1, 2] == pytest.approx(3.0 + 0.1 * (0.0 + 0.9 * v_s - 3.0), abs=1e-15)
    changed = np.argwhere(agent.v != 2.0).tolist()
    assert changed == [[1, 1], [1, 2]]


def test_td_blocked_step_without_refinement_leaves_the_target():
    agent = td_agent(blocked_target_update=False)
    agent.v[1, 2] = 3.0
    agent.direction(15.0, 15.0)
    agent.update(15.0, 15.0, 15.0, 15.0, reached=False, collided=True, moved=False)
    assert agent.v[1, 1] == pytest.approx(1.97998, abs=1e-12)
    assert agent.v[1, 2] == 3.0


def test_td_no_learning_when_off():
    agent = td_agent()
    agent.learning = False
    agent.direction(15.0, 15.0)
    agent.update(15.0, 15.0, 25.0, 15.0, reached=True, collided=False, moved=True)
    agent.update(15.0, 15.0, 15.0, 15.0, reached=False, collided=True, moved=False)
    assert (agent.v == 2.0).all()


@pytest.mark.parametrize("k", range(8))
def test_direction_picks_the_best_neighbour(k):
    agent = td_agent()
    dc, dr = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)][k]
    agent.v[5 + dr, 5 + dc] = 2.5
    agent.v[5, 5] = 9.0  # the own cell is not a neighbour
    assert agent.direction(55.0, 55.0) == pytest.approx(k * math.pi / 4)
    assert agent._target == (5 + dr, 5 + dc)


def test_direction_never_leaves_the_grid():
    agent = td_agent()
    for _ in range(50):  # corner cell: only east, north-east and north are inside
        assert agent.direction(1.0, 1.0) in (0.0, math.pi / 4, math.pi / 2)


def test_direction_ties_reproducible_for_a_seed():
    def sequence(seed):
        agent = td_agent(seed)
        return [agent.direction(55.0, 55.0) for _ in range(40)]

    first = sequence(3)
    assert first == sequence(3)
    assert set(first) <= set(NEIGHBOUR_ANGLES.tolist()) and len(set(first)) > 1
    assert sequence(4) != first


# -- intermediate agent ----------------------------------------------------------------------

def make_agent(seed=0, **kw) -> IntermediateAgent:
    return IntermediateAgent.for_table(TABLE, IntermediateParams(**kw), seed)


def angle_between(a: float, b: float) -> float:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


def brute_force_sector(direction: float, theta: float, half_width: float) -> np.ndarray:
    mask = np.zeros(N_JOINT_ACTIONS, dtype=bool)
    for j in range(N_JOINT_ACTIONS):
        dx, dy, _ = world_motion(TABLE, j, theta)
        if math.hypot(dx, dy) > 1e-9:
            mask[j] = angle_between(math.atan2(dy, dx), direction) <= half_width + 1e-9
    return mask


def brute_force_summed_q(proposals: np.ndarray) -> np.ndarray:
    return np.array([sum(proposals[i, TABLE.corner_actions[j, i]] for i in range(4))
                     for j in range(N_JOINT_ACTIONS)])


HEADINGS = [0.0, 0.3, math.pi / 2, 2.0, -math.pi / 4, -2.7, math.pi - 1e-3]
DIRECTIONS = [k * math.pi / 4 for k in range(8)] + [0.1, -1.3, 2.9]


@pytest.mark.parametrize("theta", HEADINGS)
def test_choice_in_sector_and_maximises_summed_q(theta):
    rng = np.random.default_rng(7)
    agent = make_agent()
    for direction in DIRECTIONS:
        proposals = rng.uniform(1.0, 3.0, size=(4, 4))
        expected = brute_force_sector(direction, theta, math.pi / 4)
        mask, level = agent.candidates(direction, theta)
        assert level == 0
        assert (mask == expected).all()
        joint = agent.choose(proposals, direction, theta)
        dx, dy, _ = world_motion(TABLE, joint, theta)
        assert math.hypot(dx, dy) > 0
        assert angle_between(math.atan2(dy, dx), direction) <= math.pi / 4 + 1e-9
        summed = brute_force_summed_q(proposals)
        assert np.allclose(agent.summed_q(proposals), summed)
        assert summed[joint] == summed[expected].max()
        assert joint == int(np.flatnonzero(expected)[np.argmax(summed[expected])])


def test_summed_q_by_hand():
    proposals = np.arange(16, dtype=float).reshape(4, 4)  # Q_i(a) = 4 i + a
    joint = encode_joint_action([1, 2, 3, 0])
    assert make_agent().summed_q(proposals)[joint] == 1 + 6 + 11 + 12


def test_tie_break_reproducible_for_a_seed():
    proposals = np.full((4, 4), 2.0)  # all candidates tie

    def choices(seed):
        agent = make_agent(seed)
        return [agent.choose(proposals, 0.0, 0.0) for _ in range(30)]

    first = choices(5)
    assert first == choices(5)
    assert len(set(first)) > 1
    assert choices(6) != first
    assert all(brute_force_sector(0.0, 0.0, math.pi / 4)[j] for j in first)


def distinct_proposals(seed=1) -> np.ndarray:
    return np.random.default_rng(seed).uniform(1.0, 3.0, size=(4, 4))


def test_deadlock_widens_after_widen_after_then_any_after():
    agent = make_agent(widen_after=3, any_after=6)
    proposals, direction, theta = distinct_proposals(), 0.4, 1.1
    sector = brute_force_sector(direction, theta, math.pi / 4)
    wide = brute_force_sector(direction, theta, math.pi / 2)
    chosen = []
    for still in range(9):
        joint = agent.choose(proposals, direction, theta)
        level = 0 if still < 3 else (1 if still < 6 else 2)
        assert agent.last_level == level, still
        allowed = {0: sector, 1: wide, 2: TABLE.moves}[level]
        assert allowed[joint]
        assert joint not in chosen  # tried actions are not repeated at the same pose
        mask, _ = agent.candidates(direction, theta)
        assert not mask[chosen].any() if chosen else True
        chosen.append(joint)
        agent.observe(joint, moved=False)
    assert agent.still_steps == 9
    # at level 2 the best untried moving action is chosen, pure rotations included
    mask, level = agent.candidates(direction, theta)
    expected = TABLE.moves.copy()
    expected[chosen] = False
    assert level == 2 and (mask == expected).all()


def test_deadlock_level_change_at_once_when_no_untried_candidate():
    agent = make_agent(widen_after=1000, any_after=1000)
    proposals, direction, theta = distinct_proposals(2), -2.0, 0.5
    sector = brute_force_sector(direction, theta, math.pi / 4)
    wide = brute_force_sector(direction, theta, math.pi / 2)
    seen = set()
    for _ in range(int(sector.sum())):
        joint = agent.choose(proposals, direction, theta)
        assert agent.last_level == 0 and sector[joint] and joint not in seen
        seen.add(joint)
        agent.observe(joint, moved=False)
    joint = agent.choose(proposals, direction, theta)  # every sector candidate tried: wide sector at once
    assert agent.last_level == 1 and wide[joint] and not sector[joint]
    agent.observe(joint, moved=False)
    seen.add(joint)
    for _ in range(int(wide.sum() - sector.sum()) - 1):
        agent.observe(agent.choose(proposals, direction, theta), moved=False)
    joint = agent.choose(proposals, direction, theta)
    assert agent.last_level == 2 and TABLE.moves[joint] and not wide[joint]
    # every moving action tried: the memory is cleared and every moving action is a candidate again
    agent.tried[:] = TABLE.moves
    mask, level = agent.candidates(direction, theta)
    assert level == 2 and (mask == TABLE.moves).all() and not agent.tried.any()


def test_deadlock_memory_cleared_on_motion():
    agent = make_agent()
    proposals, direction, theta = distinct_proposals(3), 1.0, -0.5
    first = agent.choose(proposals, direction, theta)
    for _ in range(4):
        agent.observe(agent.choose(proposals, direction, theta), moved=False)
    assert agent.still_steps == 4 and agent.tried.sum() == 4
    agent.observe(agent.choose(proposals, direction, theta), moved=True)
    assert agent.still_steps == 0 and not agent.tried.any()
    assert agent.choose(proposals, direction, theta) == first and agent.last_level == 0
    agent.observe(first, moved=False)
    agent.begin_episode()
    assert agent.still_steps == 0 and not agent.tried.any()


def test_deadlock_rule_off_uses_only_the_sector():
    agent = make_agent(deadlock_rule=False)
    proposals, direction, theta = distinct_proposals(4), 2.2, 0.7
    sector = brute_force_sector(direction, theta, math.pi / 4)
    first = agent.choose(proposals, direction, theta)
    for _ in range(20):
        joint = agent.choose(proposals, direction, theta)
        assert joint == first and agent.last_level == 0 and sector[joint]
        agent.observe(joint, moved=False)
    assert not agent.tried.any()


def test_sixteen_still_twenty_pure_rotations():
    translates = ~np.isnan(TABLE.translation_angle)
    assert (~TABLE.moves).sum() == 16
    assert (TABLE.moves & ~translates).sum() == 20
    assert np.allclose(TABLE.translation[~translates], 0.0)


def test_papers_pure_rotation_example():
    # Pushes -3pi/4, 3pi/4, pi/4, -pi/4: the paper puts pi/4 on its agent 2 at (a, -b), our corner 3.
    # Each push tangent to the corner's circle: 3pi/4 at (a, b), -3pi/4 at (-a, b), -pi/4 at (-a, -b).
    index = {round(float(a), 9): i for i, a in enumerate(PUSH_ANGLES)}
    pushes = [3 * math.pi / 4, -3 * math.pi / 4, -math.pi / 4, math.pi / 4]
    joint = encode_joint_action([index[round(p, 9)] for p in pushes])
    assert np.allclose(TABLE.translation[joint], 0.0) and math.isnan(TABLE.translation_angle[joint])
    a, b = 20.0, 10.0
    # M_P = 4 (a sin pi/4 + b cos pi/4) f; theta = M_P / I at the movement-length-4 scale (f t^2/2M = 1)
    assert TABLE.rotation[joint] == pytest.approx(4 * (a + b) / math.sqrt(2) / ((a * a + b * b) / 3))
    assert TABLE.moves[joint]
    # every assignment of the four distinct pushes to the corners cancels the translation
    rotations = []
    for perm in itertools.permutations(range(4)):
        j = encode_joint_action(list(perm))
        assert np.allclose(TABLE.translation[j], 0.0)
        rotations.append(abs(TABLE.rotation[j]))
    assert max(rotations) == pytest.approx(abs(TABLE.rotation[joint]))
    # and it is never a sector candidate, at any heading, direction or sector width
    agent = make_agent()
    for theta in HEADINGS:
        for direction in DIRECTIONS:
            for width in (math.pi / 4, math.pi / 2, math.pi):
                assert not agent.in_sector(direction, theta, width)[joint]


@pytest.mark.parametrize("silent", [(), (2,), (0, 3)])
def test_proposal_rows_pick_each_corners_row_by_its_peers_bits(silent):
    """The intermediate agent's inputs from four proposals (the paper's rule: a corner's state holds the OR
    of its peers' bits); a silent corner tells bit 0 and gives zeros. Against the rule written in numpy."""
    from intermediate_agent.batch import proposal_rows

    rng = np.random.default_rng(len(silent))
    n = 9
    bits = rng.integers(0, 2, (4, n)).astype(np.uint8)
    clear, dear = rng.random((4, n, 4)), rng.random((4, n, 4))
    proposals = [None if i in silent else (bits[i] if i % 2 else bits[i].astype(bool), clear[i], dear[i])
                 for i in range(4)]
    near, rows = proposal_rows(n, proposals)
    told = bits.T.astype(bool).copy()
    told[:, list(silent)] = False
    heard = (told.sum(axis=1, keepdims=True) - told) > 0
    want = np.where(heard[:, :, None], dear.transpose(1, 0, 2), clear.transpose(1, 0, 2))
    want[:, list(silent)] = 0.0
    np.testing.assert_array_equal(near, told)
    np.testing.assert_array_equal(rows, want)
