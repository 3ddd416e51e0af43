"""A step's outcome from the poses the robots report (no rclpy).

The simulator knows what happened; a driver only sees the pose before the pushes (when it applied
them) and after (when it observes). The rules (docs/interfaces.md, "Driving a real robot"):

- moved: the centre moved more than `move_threshold` or the heading turned more than `turn_threshold`;
- collided: the joint push is one that moves the object in the paper's model (not one of the 16 whose
  forces cancel) and the object did not move: something held it. A scan below a contact distance is
  not used: a corner next to a wall may well push away from it, and the simulator's "collided" means
  "the motion was blocked", which only the motion tells;
- reached: the centre is inside the scenario's goal square.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from piano_sim.physics import corner_positions, encode_joint_action, joint_action_table
from piano_sim.world import Goal, ObjectSpec

MOVE_FRACTION = 0.05  # default move threshold, as a fraction of the step length


@dataclass(frozen=True)
class Pose:
    x: float
    y: float
    theta: float  # rad


@dataclass(frozen=True)
class Outcome:
    moved: bool
    collided: bool
    reached: bool
    distance: float  # centre translation from before to after


def wrap(angle: float) -> float:
    """Angle in [-pi, pi), as the Observation carries theta."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def default_thresholds(step_length: float, spec: ObjectSpec) -> tuple[float, float]:
    """(move, turn): 5% of a step for the centre, and the turn that moves the farthest corner as far."""
    move = MOVE_FRACTION * step_length
    radius = float(np.hypot(*corner_positions(spec)[0]))
    return move, move / radius


class MotionModel:
    """Which joint pushes move the object in the paper's model (piano_sim.physics)."""

    def __init__(self, spec: ObjectSpec, step_length: float) -> None:
        self._moves = joint_action_table(spec, step_length).moves

    def expects_motion(self, push) -> bool:
        return bool(self._moves[encode_joint_action([int(a) for a in push])])


def decide(before: Pose, after: Pose, expects_motion: bool, goal: Goal, move_threshold: float,
           turn_threshold: float) -> Outcome:
    distance = math.hypot(after.x - before.x, after.y - before.y)
    turn = abs(wrap(after.theta - before.theta))
    moved = distance > move_threshold or turn > turn_threshold
    return Outcome(moved=moved, collided=expects_motion and not moved,
                   reached=goal.contains(after.x, after.y), distance=distance)
