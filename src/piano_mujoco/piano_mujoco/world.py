"""A scenario as a MuJoCo world: walls as static boxes, the object as a planar rigid body on a floor.

Plain Python (no rclpy). The occupancy grid's occupied cells are merged into few boxes (greedy
rectangles: a run of cells along a row, grown upwards while the rows above hold the same run), the
map's edge gets four border walls outside it (leaving the map is blocked, as in piano_sim), and the
object is a box of the scenario's size and mass that slides on a floor plane with friction.

The body has four joints, slide x, slide y, slide z and hinge z: no roll or pitch (it cannot tip),
and the free vertical slide lets gravity press it onto the floor, so the floor contact carries a
normal force and Coulomb friction resists both sliding and turning. Lengths are the scenario's times
`scale` (the scenario's units taken as metres when scale = 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from piano_sim.physics import corner_positions
from piano_sim.world import OccupancyMap, Scenario

WALL_GROUP = 1  # MuJoCo geom group of walls and borders: the only group the scans see
FLOOR_GROUP = 0
BODY_GROUP = 2
BODY_NAME = "piano"


@dataclass(frozen=True)
class Box:
    """An axis-aligned wall box in the map frame: centre (x, y) and half sizes (hx, hy)."""

    x: float
    y: float
    hx: float
    hy: float

    def contains(self, px: float, py: float) -> bool:
        return abs(px - self.x) <= self.hx and abs(py - self.y) <= self.hy


@dataclass(frozen=True)
class WorldOptions:
    """What the scenario does not say. Lengths in metres (after scale), mass in kg."""

    scale: float = 1.0
    height: float = 0.2  # the body's height
    wall_height: float = 1.0
    mass: float = 0.0  # 0: the scenario's object mass
    friction: float = 0.5  # sliding friction coefficient, floor and walls
    timestep: float = 0.002  # s
    gravity: float = 9.81  # m/s^2
    border: float = 0.0  # thickness of the walls around the map; 0: the object's width
    damping: float = 0.0  # N s/m on the slides x, y; the hinge gets damping * I / M (same time constant)

    def check(self) -> None:
        for name in ("scale", "height", "wall_height", "timestep", "gravity"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value}")
        for name in ("mass", "friction", "border", "damping"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a number >= 0, got {value}")


DEFAULT_OPTIONS = WorldOptions()


def cell_rectangles(occupied: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Disjoint rectangles (ix0, iy0, ix1, iy1), end-exclusive, covering exactly the True cells.

    Greedy: scan rows from the bottom; each run of still uncovered cells becomes a rectangle grown
    upwards while the rows above are occupied and uncovered along the whole run.
    """
    occupied = np.asarray(occupied, dtype=bool)
    rows = occupied.shape[0]
    covered = np.zeros_like(occupied)
    rects = []
    for iy in range(rows):
        free_run = occupied[iy] & ~covered[iy]
        if not free_run.any():
            continue
        padded = np.concatenate(([False], free_run, [False]))
        edges = np.flatnonzero(padded[1:] != padded[:-1])
        for x0, x1 in zip(edges[::2], edges[1::2], strict=True):
            y1 = iy + 1
            while y1 < rows and occupied[y1, x0:x1].all() and not covered[y1, x0:x1].any():
                y1 += 1
            covered[iy:y1, x0:x1] = True
            rects.append((int(x0), int(iy), int(x1), int(y1)))
    return rects


def wall_boxes(world: OccupancyMap, scale: float = 1.0) -> list[Box]:
    """The occupied cells as boxes in the map frame (metres after scale)."""
    r = world.resolution * scale
    ox, oy = world.origin_x * scale, world.origin_y * scale
    return [Box(ox + (x0 + x1) * r / 2, oy + (y0 + y1) * r / 2, (x1 - x0) * r / 2, (y1 - y0) * r / 2)
            for x0, y0, x1, y1 in cell_rectangles(world.occupied)]


def border_boxes(world: OccupancyMap, scale: float, thickness: float) -> list[Box]:
    """Four walls just outside the map's edge (corners overlapped), thickness in metres."""
    x0, y0 = world.origin_x * scale, world.origin_y * scale
    w, h = world.width * scale, world.height * scale
    t = thickness
    cx, cy = x0 + w / 2, y0 + h / 2
    return [Box(cx, y0 - t / 2, w / 2 + t, t / 2), Box(cx, y0 + h + t / 2, w / 2 + t, t / 2),
            Box(x0 - t / 2, cy, t / 2, h / 2 + t), Box(x0 + w + t / 2, cy, t / 2, h / 2 + t)]


def _f(value: float) -> str:
    return repr(float(value))


def mjcf(scenario: Scenario, options: WorldOptions | None = None) -> str:
    """The MJCF XML of the scenario's world (see the module docstring)."""
    options = options or DEFAULT_OPTIONS
    options.check()
    s = options.scale
    spec = scenario.object
    a, b, hz = spec.a * s, spec.b * s, options.height / 2
    mass = options.mass or spec.mass
    world = scenario.map
    border = options.border or spec.width * s
    walls = wall_boxes(world, s) + border_boxes(world, s, border)
    wh = options.wall_height / 2
    mu = _f(options.friction)
    # viscous damping with one time constant M / damping for translation and rotation: I = M (a^2 + b^2) / 3
    linear = options.damping
    angular = linear * (a * a + b * b) / 3.0
    lines = [
        f'<mujoco model="{_xml_name(scenario.name)}">',
        '  <compiler angle="radian"/>',
        f'  <option timestep="{_f(options.timestep)}" gravity="0 0 {_f(-options.gravity)}"/>',
        f'  <default><geom friction="{mu} 0.005 0.0001" condim="3"/></default>',
        "  <worldbody>",
        f'    <geom name="floor" type="plane" size="0 0 1" group="{FLOOR_GROUP}"/>',
    ]
    for k, box in enumerate(walls):
        lines.append(f'    <geom name="wall_{k}" type="box" group="{WALL_GROUP}" '
                     f'pos="{_f(box.x)} {_f(box.y)} {_f(wh)}" size="{_f(box.hx)} {_f(box.hy)} {_f(wh)}"/>')
    start = scenario.start
    lines += [
        f'    <body name="{BODY_NAME}" pos="0 0 {_f(hz)}">',  # the joints hold the pose: qpos = x, y, z, yaw
        f'      <joint name="x" type="slide" axis="1 0 0" damping="{_f(linear)}"/>',
        f'      <joint name="y" type="slide" axis="0 1 0" damping="{_f(linear)}"/>',
        '      <joint name="z" type="slide" axis="0 0 1"/>',
        f'      <joint name="yaw" type="hinge" axis="0 0 1" damping="{_f(angular)}"/>',
        f'      <geom name="{BODY_NAME}" type="box" group="{BODY_GROUP}" size="{_f(a)} {_f(b)} {_f(hz)}" '
        f'mass="{_f(mass)}"/>',
        "    </body>",
        "  </worldbody>",
        f'  <keyframe><key name="start" qpos="{_f(start.x * s)} {_f(start.y * s)} 0 {_f(start.theta)}"/>'
        "</keyframe>",
        "</mujoco>",
    ]
    return "\n".join(lines) + "\n"


def _xml_name(name: str) -> str:
    return "".join(c if c.isalnum() or c in "_-." else "_" for c in name) or "world"


def corners(scenario: Scenario, scale: float = 1.0) -> np.ndarray:
    """Body-frame corner points (4, 2), numbered as piano_sim.physics.corner_positions, metres."""
    return corner_positions(scenario.object) * scale


def outward_angles() -> np.ndarray:
    """Body-frame direction pointing away from the body at each corner (45, 135, -135, -45 deg)."""
    return np.array([math.pi / 4, 3 * math.pi / 4, -3 * math.pi / 4, -math.pi / 4])
