"""The object's physics (paper section 3.1): four corner pushes composed into one rigid motion.

Each corner i pushes with force f in one of four body-frame directions (action 0..3 =
pi/4, 3pi/4, -3pi/4, -pi/4). One step is quasi-static: the object starts at rest and the
forces act for a time t. The centre translates by F t^2 / (2M) with F the resultant, and the
object turns by theta = M_P t^2 / (2I) with M_P the summed moment and I = M (a^2 + b^2) / 3.
The scale is fixed by "a unanimous push moves the centre step_length (4) units", i.e.
f t^2 / (2M) = step_length / 4, and the same f and t give the rotation.

Push directions are (+-1, +-1)/sqrt(2): the sums are computed on the integer signs first, so
opposing pushes cancel exactly (16 joint actions do not move, 20 only rotate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .world import ObjectSpec

N_CORNERS = 4
N_CORNER_ACTIONS = 4
N_JOINT_ACTIONS = N_CORNER_ACTIONS ** N_CORNERS  # 256
PUSH_ANGLES = np.array([math.pi / 4, 3 * math.pi / 4, -3 * math.pi / 4, -math.pi / 4])
PUSH_SIGNS = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.int64)  # sign of (cos, sin)
CORNER_SIGNS = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.int64)  # corner i at (+-a, +-b)
DEFAULT_STEP_LENGTH = 4.0


def moment_of_inertia(spec: ObjectSpec) -> float:
    """I = M (a^2 + b^2) / 3 about the centre (paper section 3.1)."""
    return spec.mass * (spec.a ** 2 + spec.b ** 2) / 3.0


def corner_positions(spec: ObjectSpec) -> np.ndarray:
    """Body-frame corners, counter-clockwise: 0 (+a,+b), 1 (-a,+b), 2 (-a,-b), 3 (+a,-b)."""
    return CORNER_SIGNS * np.array([spec.a, spec.b])


def decode_joint_action(joint: int) -> tuple[int, int, int, int]:
    """Joint action j = sum a_i 4^i -> (a_0, a_1, a_2, a_3)."""
    if not 0 <= joint < N_JOINT_ACTIONS:
        raise ValueError(f"joint action {joint} outside 0..{N_JOINT_ACTIONS - 1}")
    return tuple((joint >> (2 * i)) & 3 for i in range(N_CORNERS))  # type: ignore[return-value]


def encode_joint_action(actions: tuple[int, ...] | list[int] | np.ndarray) -> int:
    if len(actions) != N_CORNERS or any(not 0 <= int(a) < N_CORNER_ACTIONS for a in actions):
        raise ValueError(f"expected four corner actions in 0..3, got {list(actions)}")
    return int(sum(int(a) << (2 * i) for i, a in enumerate(actions)))


@dataclass(frozen=True)
class JointActionTable:
    """Body-frame effect of every joint action, computed once.

    translation[j] = (dx, dy) of the centre in the body frame, rotation[j] = dtheta (rad),
    corner_actions[j] = the four corners' actions. moves[j] is False for the 16 that cancel.
    """

    translation: np.ndarray  # (256, 2)
    rotation: np.ndarray  # (256,)
    corner_actions: np.ndarray  # (256, 4) int
    moves: np.ndarray  # (256,) bool
    translation_angle: np.ndarray  # (256,) body-frame direction of translation (nan when none)
    step_length: float

    @property
    def translates(self) -> np.ndarray:
        return ~np.isnan(self.translation_angle)


def joint_action_table(spec: ObjectSpec = ObjectSpec(), step_length: float = DEFAULT_STEP_LENGTH
                       ) -> JointActionTable:
    scale = step_length / N_CORNERS  # f t^2 / (2M): one corner's push displaces by step/4
    inertia = moment_of_inertia(spec)
    corners = corner_positions(spec)
    actions = np.array([decode_joint_action(j) for j in range(N_JOINT_ACTIONS)], dtype=np.int64)
    signs = PUSH_SIGNS[actions]  # (256, 4, 2) integer signs of each push
    sum_signs = signs.sum(axis=1)  # exact integers
    translation = scale * sum_signs / math.sqrt(2.0)
    # moment r x u = rx uy - ry ux, with u = signs / sqrt(2)
    moments = (corners[None, :, 0] * signs[:, :, 1] - corners[None, :, 1] * signs[:, :, 0]).sum(axis=1)
    rotation = scale * spec.mass * (moments / math.sqrt(2.0)) / inertia
    still = (sum_signs == 0).all(axis=1)
    translation_angle = np.where(still, np.nan, np.arctan2(translation[:, 1], translation[:, 0]))
    moves = ~(still & (np.abs(rotation) < 1e-12))
    rotation = np.where(np.abs(rotation) < 1e-12, 0.0, rotation)
    for array in (translation, rotation, actions, moves, translation_angle):
        array.setflags(write=False)
    return JointActionTable(translation=translation, rotation=rotation, corner_actions=actions,
                            moves=moves, translation_angle=translation_angle, step_length=step_length)


def world_motion(table: JointActionTable, joint: int, theta: float) -> tuple[float, float, float]:
    """World-frame (dx, dy, dtheta) of a joint action from heading theta (start heading)."""
    bx, by = table.translation[joint]
    c, s = math.cos(theta), math.sin(theta)
    return c * bx - s * by, s * bx + c * by, float(table.rotation[joint])
