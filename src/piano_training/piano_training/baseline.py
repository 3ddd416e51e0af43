"""The classical baseline: an SE(2) path for the same rectangle, planned with OMPL.

The yardstick for the learned paths (learned length / planned length). No ROS here.

- State space: SE(2), x and y bounded by the map shrunk by half the object's width (no pose
  whose centre is nearer the edge than that can be free), heading free.
- State validity: the project's own check (piano_sim.collision.points_blocked) with the
  rectangle's area samples, every half cell.
- Motion validity: the project's own swept check (sweep_blocked with boundary samples), which
  cuts a motion so that no boundary point moves more than half a cell between two checks; the
  end pose gets the full area check too. Arrays (occupancy, clearance, samples) are prepared
  once per plan.
- Goal: the object's centre inside the goal square, any heading (a sampleable goal region:
  centres drawn uniformly in the square, headings uniform; invalid samples are skipped).
- Planners: "rrtconnect" stops at the first solution (existence). "rrtstar" and "prmstar" run
  RRTConnect first to get a solution quickly, then the asymptotically optimal planner for the
  rest of the budget; the shortest is returned. The tree planners' range (longest edge tried)
  is the object's length, not OMPL's default of a fifth of the space's extent: OMPL does not
  extend an edge part way, so long edges nearly always fail in a maze of narrow doors (on
  rooms, RRTConnect found no path in 60 s with the default, and one in 10-20 s with it).
- Every solution is shortened with OMPL's PathSimplifier, then re-checked with the project's
  check at fine interpolation (each pose's area, every half cell of corner travel); the
  shortest candidate that passes is returned.
- Length: the sum of the Euclidean distances of the centre along the path. OMPL's SE(2)
  interpolation moves the centre on straight lines, so this is the sum over the waypoints,
  and it is what fine interpolation gives too. OMPL's own SE(2) length (position plus 0.5 x
  heading change in radians) is reported as se2_length.

Reproducibility: OMPL's global seed (ompl.util.RNG.setSeed) can only be set before its first
random number in a process; later plans in the same process are not reproducible, and a wall
time budget makes the number of iterations depend on the machine's speed anyway.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

PLANNERS = ("rrtstar", "rrtconnect", "prmstar")
SAMPLE_SPACING = 0.5  # cells: corner travel between two checks of the fine re-validation

_seeded = False


class BaselineError(ValueError):
    """A bad request (unknown planner, bad budget): one line."""


@dataclass
class PlanResult:
    solved: bool
    length: float  # Euclidean length of the centre's path (inf when not solved)
    path: np.ndarray  # (N, 3) waypoints x, y, theta; path[0] is the start
    planning_time: float  # seconds of planning (all planners run, simplification included)
    planner: str  # the planner whose path is returned (or the one asked for, when unsolved)
    exact: bool  # the end is inside the goal square
    se2_length: float = math.inf  # OMPL's SE(2) length of the returned path
    requested: str = ""
    time_budget: float = 0.0
    seed: int = 0
    attempts: list[dict] = field(default_factory=list)  # per planner run: planner, solved, length, time


class _Checker:
    """The project's collision check, with its arrays prepared once."""

    def __init__(self, scenario):
        from piano_sim import collision

        world = scenario.map
        spec = scenario.object
        self._c = collision
        self.occupied = np.ascontiguousarray(world.occupied)
        self.clearance = collision.clearance_map(world)
        self.res = float(world.resolution)
        self.ox = float(world.origin_x)
        self.oy = float(world.origin_y)
        self.area = collision.area_samples(spec, world.resolution)
        self.boundary = collision.boundary_samples(spec, world.resolution)
        self.chunks = collision.boundary_chunks(self.boundary)
        self.reach = float(np.hypot(self.boundary[:, 0], self.boundary[:, 1]).max())
        self.spacing = collision.SAMPLE_SPACING

    def pose_free(self, x: float, y: float, theta: float) -> bool:
        """The area check, exactly; two conservative shortcuts first: a centre whose clearance
        exceeds the reach is free, and a blocked boundary point is a quick no."""
        c = self._c
        if c.clearance_at(self.clearance, self.res, self.ox, self.oy, x, y) > self.reach:
            return True
        if c.points_blocked(self.occupied, self.res, self.ox, self.oy, self.boundary, x, y, theta):
            return False
        return not c.points_blocked(self.occupied, self.res, self.ox, self.oy, self.area, x, y, theta)

    def motion_free(self, x, y, theta, dx, dy, dtheta) -> bool:
        """From a free pose, linearly by (dx, dy, dtheta): the end's area and the swept boundary."""
        if not self.pose_free(x + dx, y + dy, theta + dtheta):
            return False
        return not self._c.sweep_blocked(self.occupied, self.clearance, self.res, self.ox, self.oy,
                                         self.boundary, self.chunks, self.reach, x, y, theta, dx, dy, dtheta,
                                         self.spacing)


def angle_diff(a: float, b: float) -> float:
    """b - a wrapped to [-pi, pi): the turn OMPL's SO(2) interpolation takes from a to b."""
    return (b - a + math.pi) % (2.0 * math.pi) - math.pi


def interpolate(path: np.ndarray, reach: float, step: float = SAMPLE_SPACING) -> np.ndarray:
    """Poses along the path, linear in x, y and in the shorter turn, such that no point of the
    object (at most reach from the centre) moves more than step between two poses."""
    path = np.asarray(path, dtype=float)
    if len(path) < 2:
        return path.copy()
    out = [path[0]]
    for p, q in zip(path[:-1], path[1:], strict=True):
        dtheta = angle_diff(p[2], q[2])
        travel = math.hypot(q[0] - p[0], q[1] - p[1]) + abs(dtheta) * reach
        n = max(1, math.ceil(travel / step))
        f = np.arange(1, n + 1) / n
        out.append(np.stack([p[0] + f * (q[0] - p[0]), p[1] + f * (q[1] - p[1]), p[2] + f * dtheta], axis=1))
    return np.vstack([np.atleast_2d(o) for o in out])


def centre_length(path: np.ndarray) -> float:
    path = np.asarray(path, dtype=float)
    if len(path) < 2:
        return 0.0
    return float(np.hypot(np.diff(path[:, 0]), np.diff(path[:, 1])).sum())


def path_is_free(scenario, path: np.ndarray, checker: _Checker | None = None) -> bool:
    """Every pose of the finely interpolated path is free under the project's area check."""
    checker = checker or _Checker(scenario)
    step = SAMPLE_SPACING * checker.res
    poses = interpolate(path, checker.reach, step)
    return all(checker.pose_free(float(x), float(y), float(t)) for x, y, t in poses)


def _states(path) -> np.ndarray:
    count = path.getStateCount()
    out = np.empty((count, 3))
    for k in range(count):
        s = path.getState(k)
        out[k] = (s.getX(), s.getY(), s.getYaw())
    return out


def _seed_once(seed: int) -> None:
    global _seeded
    from ompl import util as ou

    if not _seeded:
        ou.RNG.setSeed(int(seed) + 1)  # OMPL refuses seed 0
        _seeded = True


def plan(scenario, *, planner: str = "rrtstar", time_budget: float = 10.0, seed: int = 0,
         simplify: bool = True, step_range: float | None = None) -> PlanResult:
    """Plan a path for scenario's rectangle from its start to its goal square; see the module doc."""
    if planner not in PLANNERS:
        raise BaselineError(f"unknown planner {planner!r} (choose from {', '.join(PLANNERS)})")
    if not (time_budget > 0 and math.isfinite(time_budget)):
        raise BaselineError(f"the time budget must be a positive number of seconds, got {time_budget}")
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_NONE)
    _seed_once(seed)
    began = time.perf_counter()
    checker = _Checker(scenario)
    world = scenario.map
    margin = scenario.object.width / 2.0
    lo_x, hi_x = world.origin_x + margin, world.origin_x + world.width - margin
    lo_y, hi_y = world.origin_y + margin, world.origin_y + world.height - margin

    space = ob.SE2StateSpace()
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0, lo_x)
    bounds.setHigh(0, hi_x)
    bounds.setLow(1, lo_y)
    bounds.setHigh(1, hi_y)
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    si.setStateValidityChecker(lambda s: checker.pose_free(s.getX(), s.getY(), s.getYaw()))

    class _Motion(ob.MotionValidator):
        def checkMotion(self, s1, s2):  # noqa: N802 - OMPL's name
            x, y, t = s1.getX(), s1.getY(), s1.getYaw()
            return checker.motion_free(x, y, t, s2.getX() - x, s2.getY() - y, angle_diff(t, s2.getYaw()))

    motion = _Motion(si)
    si.setMotionValidator(motion)
    si.setup()

    goal_spec = scenario.goal
    half = goal_spec.half_size
    g_lo_x, g_hi_x = max(lo_x, goal_spec.x - half), min(hi_x, goal_spec.x + half)
    g_lo_y, g_hi_y = max(lo_y, goal_spec.y - half), min(hi_y, goal_spec.y + half)
    rng = ou.RNG()
    rng.setLocalSeed(int(seed) + 1)

    class _Goal(ob.GoalSampleableRegion):
        def distanceGoal(self, s):  # noqa: N802
            return max(0.0, abs(s.getX() - goal_spec.x) - goal_spec.half_size,
                       abs(s.getY() - goal_spec.y) - goal_spec.half_size)

        def sampleGoal(self, s):  # noqa: N802
            s.setX(rng.uniformReal(g_lo_x, g_hi_x))
            s.setY(rng.uniformReal(g_lo_y, g_hi_y))
            s.setYaw(rng.uniformReal(-math.pi, math.pi))

        def maxSampleCount(self):  # noqa: N802
            return 1 << 30

    start = scenario.start
    runs = ["rrtconnect"] if planner == "rrtconnect" else ["rrtconnect", planner]
    allocators = {"rrtconnect": og.RRTConnect, "rrtstar": og.RRTstar, "prmstar": og.PRMstar}
    candidates: list[tuple[float, str, np.ndarray, float]] = []
    attempts: list[dict] = []
    keep = []  # OMPL objects kept alive until the end of the plan
    for name in runs:
        remaining = time_budget - (time.perf_counter() - began)
        if remaining <= 0.01:
            break
        goal = _Goal(si)
        goal.setThreshold(1e-9)
        pdef = ob.ProblemDefinition(si)
        s0 = space.allocState()
        s0.setX(start.x)
        s0.setY(start.y)
        s0.setYaw(math.remainder(start.theta, 2.0 * math.pi))
        pdef.addStartState(s0)
        pdef.setGoal(goal)
        pdef.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
        algorithm = allocators[name](si)
        if hasattr(algorithm, "setRange"):
            algorithm.setRange(step_range or scenario.object.length)
        algorithm.setProblemDefinition(pdef)
        algorithm.setup()
        t0 = time.perf_counter()
        if name == "rrtconnect":
            ptc = ob.plannerOrTerminationCondition(ob.timedPlannerTerminationCondition(remaining),
                                                   ob.exactSolnPlannerTerminationCondition(pdef))
            algorithm.solve(ptc)
        else:
            algorithm.solve(remaining)
        exact = pdef.hasExactSolution()
        attempt = {"planner": name, "solved": bool(exact), "length": math.inf,
                   "time": time.perf_counter() - t0}
        if exact:
            found = pdef.getSolutionPath()
            raw = _states(found)
            raw[0] = (start.x, start.y, start.theta)
            options = [(raw, found.length())]
            if simplify:
                short = og.PathGeometric(found)
                og.PathSimplifier(si, goal).simplifyMax(short)
                options.insert(0, (_states(short), short.length()))
                options[0][0][0] = (start.x, start.y, start.theta)
            for states, se2 in options:
                reached = goal_spec.contains(states[-1, 0], states[-1, 1])
                if reached and path_is_free(scenario, states, checker):
                    candidates.append((centre_length(states), name, states, se2))
                    attempt["length"] = centre_length(states)
                    break
        attempts.append(attempt)
        keep.append((goal, pdef, algorithm))
        if name == "rrtconnect" and not candidates and planner != "rrtconnect":
            continue  # no quick solution: the optimal planner gets the rest of the budget
    elapsed = time.perf_counter() - began
    if not candidates:
        return PlanResult(False, math.inf, np.array([[start.x, start.y, start.theta]]), elapsed, planner,
                          False, requested=planner, time_budget=time_budget, seed=seed, attempts=attempts)
    length, name, states, se2 = min(candidates, key=lambda c: c[0])
    return PlanResult(True, length, states, elapsed, name, True, se2_length=float(se2), requested=planner,
                      time_budget=time_budget, seed=seed, attempts=attempts)
