"""The `heading` intermediate agent: what it learns from its moves, and how a frozen policy uses it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from intermediate_agent.heading import HeadingIntermediateAgent, heading_offset, move_of
from intermediate_agent.params import IntermediateParams
from piano_sim.env import PianoEnv
from piano_sim.physics import joint_action_table
from piano_sim.world import ObjectSpec, load
from piano_training.tables import TablesError, load_intermediate_tables, load_tables, save_tables
from piano_training.trainer import Agents, RunConfig

TABLE = joint_action_table(ObjectSpec(), 4.0)
FLAT = np.zeros((4, 4))  # all corners' Q-values equal: only the heading and the alignment decide


def agent() -> HeadingIntermediateAgent:
    return HeadingIntermediateAgent.for_table(TABLE, IntermediateParams(), seed=0)


def test_headings_compare_modulo_pi_and_directions_map_to_the_nearest_move():
    assert heading_offset(0.1, math.pi + 0.1) == pytest.approx(0.0)  # the rectangle turned half-way round
    assert heading_offset(0.0, math.pi / 2) == pytest.approx(math.pi / 2)
    assert heading_offset(-0.2, 0.3) == pytest.approx(0.5)
    assert [move_of(k * math.pi / 4 + 0.3) for k in range(8)] == list(range(8))
    assert move_of(-math.pi / 2) == 6 and move_of(math.pi) == 4


def learn_a_hard_crossing(a: HeadingIntermediateAgent, *headings: float) -> None:
    """Learning episodes: two steps into the east wall of cell (0, 0), then across it at each heading."""
    a.learning = True
    for heading in headings:
        a.begin_episode()
        for _ in range(2):
            a.set_pose(5.0, 5.0, 0.0)
            a.observe(a.choose(FLAT, 0.0, 0.0), moved=False)
        a.set_pose(9.0, 5.0, heading)
        a.observe(a.choose(FLAT, 0.0, heading), moved=True)
        a.set_pose(11.0, 5.0, heading)  # in cell (1, 0): crossed east with this heading


def test_it_learns_crossing_headings_and_hard_moves_only_while_learning():
    a = agent()
    learn_a_hard_crossing(a, 1.2, 1.3 - math.pi)  # the same heading as 1.3 for the rectangle
    assert list(a.crossings) == [(0, 0, 0)]
    count, cos2, sin2 = a.crossings[(0, 0, 0)]
    assert count == 2
    assert 0.5 * math.atan2(sin2, cos2) == pytest.approx(1.25)  # circular mean modulo pi
    assert a.hard == {(0, 0, 0): 4}
    a.learning = False
    a.begin_episode()
    a.set_pose(5.0, 5.0, 0.0)
    a.observe(a.choose(FLAT, 0.0, 0.0), moved=False)
    a.set_pose(15.0, 5.0, 0.3)
    assert list(a.crossings) == [(0, 0, 0)] and a.crossings[(0, 0, 0)][0] == 2  # frozen: nothing learned
    assert a.hard == {(0, 0, 0): 4}


def test_only_concentrated_crossings_give_a_heading():
    a = agent()
    a._cell = (0, 0)
    learn_a_hard_crossing(a, 1.2)
    a._cell = (0, 0)
    assert a.crossing_heading(0.0) is None  # one crossing says little
    b = agent()
    learn_a_hard_crossing(b, 0.0, math.pi / 2)  # opposite (doubled) headings: no preferred one
    b._cell = (0, 0)
    assert b.crossing_heading(0.0) is None
    c = agent()
    learn_a_hard_crossing(c, 1.1, 1.3)
    c._cell = (0, 0)
    assert c.crossing_heading(0.0) == pytest.approx(1.2)


def test_a_frozen_policy_turns_toward_the_crossing_heading_at_a_hard_move():
    a = agent()
    target = 1.2
    learn_a_hard_crossing(a, target, target)
    a.learning = False
    a.begin_episode()
    a.set_pose(5.0, 5.0, 0.0)
    assert a.crossing_heading(0.0) == pytest.approx(target)
    joint = a.choose(FLAT, 0.0, 0.0)
    in_sector = np.flatnonzero(a.in_sector(0.0, 0.0, a.params.sector))
    offsets = heading_offset(TABLE.rotation[in_sector], target)
    assert joint in in_sector
    assert heading_offset(TABLE.rotation[joint], target) <= offsets.min() + a.params.turn_bin
    assert TABLE.rotation[joint] > 0.3  # it turns counter-clockwise, toward 1.2 rad, as far as a step allows
    # Where the move was never hard, the heading does not matter: the best aligned translation wins.
    a.set_pose(5.0, 15.0, 0.0)
    assert a.crossing_heading(0.0) is None
    joint = a.choose(FLAT, 0.0, 0.0)
    cos_offset = np.cos(TABLE.translation_angle[in_sector])
    assert math.cos(TABLE.translation_angle[joint]) == pytest.approx(cos_offset.max())


def test_a_frozen_policy_prefers_aligned_translations_then_the_summed_q():
    a = agent()
    a.learning = False
    a.begin_episode()
    a.set_pose(50.0, 50.0, 0.0)
    proposals = np.array([[0.0, 0.0, 0.0, 1.0]] * 4)  # every corner prefers action 3
    direction = math.radians(30.0)
    joint = a.choose(proposals, direction, 0.0)
    in_sector = np.flatnonzero(a.in_sector(direction, 0.0, a.params.sector))
    cos_offset = np.cos(TABLE.translation_angle[in_sector] - direction)
    best = in_sector[np.isclose(cos_offset, cos_offset.max())]
    assert joint in best
    summed = a.summed_q(proposals)
    assert summed[joint] == summed[best].max()
    # While learning it is the paper's agent: the largest summed Q in the sector, alignment aside.
    b = agent()
    b.begin_episode()
    b.set_pose(50.0, 50.0, 0.0)
    joint = b.choose(proposals, direction, 0.0)
    assert summed[joint] == summed[in_sector].max()


def test_its_tables_round_trip_through_a_tables_file_and_bad_ones_are_refused(tmp_path):
    a = agent()
    learn_a_hard_crossing(a, -0.7, -0.6)
    q = [np.full((15552, 4), 2.0) for _ in range(4)]
    path = save_tables(tmp_path / "t.npz", q, {"v": np.zeros((2, 2))}, {"scenario": "open"}, a.tables())
    load_tables(path)  # still a valid tables file of this version
    b = agent()
    b.load_tables(load_intermediate_tables(path))
    assert b.crossings == a.crossings and b.hard == a.hard
    with pytest.raises(ValueError, match="crossing_keys"):
        b.load_tables({**a.tables(), "crossing_keys": np.zeros((2, 2), dtype=np.int64)})
    with pytest.raises(ValueError, match="hard_count"):
        b.load_tables({**a.tables(), "hard_count": np.zeros(5, dtype=np.int64)})
    broken = save_tables(tmp_path / "b.npz", q, {"v": np.zeros((20, 20))}, {"scenario": "open"},
                         {**a.tables(), "hard_keys": np.zeros((1, 2), dtype=np.int64)})
    scenario = load("open")
    config = RunConfig(training_agent="paper", intermediate_agent="heading")
    agents = Agents(scenario, PianoEnv(scenario), config)
    with pytest.raises(TablesError, match=r"b\.npz: .*hard_keys"):
        agents.load(broken)


@pytest.mark.parametrize(("field", "value"), [("heading_cell", 0.0), ("turn_bin", 0.0), ("turn_bin", 2.0),
                                              ("min_concentration", 1.5)])
def test_bad_heading_parameters_are_refused(field, value):
    from dataclasses import replace

    with pytest.raises(ValueError, match=field):
        replace(IntermediateParams(), **{field: value}).validate()
