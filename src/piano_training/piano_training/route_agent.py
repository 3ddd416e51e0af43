"""A route-given training agent: the paper's "the path can be given directly to the training
agent" (section 3.3). Used by the robustness experiment (only the training agent changed).

It is given a route as waypoints (x, y[, theta]) from the start to the goal, e.g. the OMPL
baseline's path, densified so that consecutive waypoints are at most `spacing` apart. It
indicates the direction toward the next waypoint not yet reached; a waypoint counts as reached
when the object's centre comes within `reach` of it (looking up to `lookahead` waypoints ahead,
so that a detour forced by the corners does not send the object back for a waypoint it has
cut). After the last waypoint it points at the goal square's centre. It learns nothing: the
four corners and the intermediate agent still learn and choose the joint actions, and the
headings along the route are ignored (the agent does not know its shape).

Same interface as training_agent.td.TDTrainingAgent: begin_episode, direction, update,
end_episode, learning, tables, load_tables.
"""

from __future__ import annotations

import math

import numpy as np


def densify(points: np.ndarray, spacing: float) -> np.ndarray:
    """x-y points along the polyline, at most spacing apart (the vertices kept)."""
    xy = np.asarray(points, dtype=float)[:, :2]
    out = [xy[0]]
    for p, q in zip(xy[:-1], xy[1:], strict=True):
        n = max(1, math.ceil(math.hypot(*(q - p)) / spacing))
        f = (np.arange(1, n + 1) / n)[:, None]
        out.extend(p + f * (q - p))
    return np.array(out)


class RouteTrainingAgent:
    """Follows a given route's waypoints (mode `route`); see the module docstring."""

    name = "route"

    def __init__(self, route: np.ndarray, goal: tuple[float, float], *, spacing: float = 10.0,
                 reach: float = 10.0, lookahead: int = 20):
        route = np.asarray(route, dtype=float)
        if route.ndim != 2 or route.shape[1] < 2 or len(route) < 1:
            raise ValueError(f"route: expected (N, 2) or (N, 3) waypoints, got shape {route.shape}")
        if not (spacing > 0 and reach > 0 and lookahead >= 1):
            raise ValueError("route agent: spacing and reach must be positive, lookahead at least 1")
        self.waypoints = np.vstack([densify(route, spacing), np.asarray(goal, dtype=float)[None, :]])
        self.reach = float(reach)
        self.lookahead = int(lookahead)
        self.learning = True
        self.next = 0

    def begin_episode(self) -> None:
        self.next = 0

    def _advance(self, x: float, y: float) -> None:
        last = len(self.waypoints) - 1
        window = self.waypoints[self.next:min(last, self.next + self.lookahead) + 1]
        if len(window) == 0:
            return
        near = np.flatnonzero(np.hypot(window[:, 0] - x, window[:, 1] - y) <= self.reach)
        if len(near):
            self.next = min(last, self.next + int(near[-1]) + 1)

    def direction(self, x: float, y: float) -> float:
        """Direction (radians, world frame) toward the next waypoint not yet reached."""
        self._advance(x, y)
        tx, ty = self.waypoints[self.next]
        return math.atan2(ty - y, tx - x)

    def update(self, x: float, y: float, next_x: float, next_y: float, *,
               reached: bool, collided: bool, moved: bool) -> None:
        """Nothing to learn; the waypoints reached are counted in direction()."""

    def end_episode(self, reached: bool) -> None:
        pass

    def tables(self) -> dict[str, np.ndarray]:
        return {"route": self.waypoints}

    def load_tables(self, tables: dict[str, np.ndarray]) -> None:
        route = tables.get("route")
        if route is None or route.ndim != 2 or route.shape[1] != 2:
            raise ValueError("route agent: the tables hold no route of (N, 2) waypoints")
        self.waypoints = np.array(route, dtype=float)
        self.next = 0
