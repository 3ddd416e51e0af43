#!/usr/bin/env python3
"""Draw the shipped worlds into src/piano_sim/worlds/ (deterministic: same files every run).

For each world it writes the scenario `<name>.yaml`, the map_server map `maps/<name>.yaml` and
its image `maps/<name>.pgm` (254 = free, 0 = occupied, image row 0 = the top edge).

Worlds are drawn on a grid `occ[iy, ix]` (True = wall) whose row 0 is the lowest y, one cell
per world unit. Shapes are either walls drawn directly, or "interiors" (union of discs,
ellipses, polygons, capsules) whose outline becomes a wall of thickness WALL; doors are carved
afterwards. Narrow doors are 30-32 wide (the object is 40 x 20, so they need rotation).

After drawing, every world is checked: start pose free, goal square free, and (unless
--no-verify) a coarse configuration-space search that the 40 x 20 object can reach the goal at
all (footprint inflated by one unit, headings every 5 degrees).

Usage: python scripts/draw_worlds.py [--out DIR] [--no-verify]
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
WALL = 6  # outline thickness of drawn shapes
BORDER = 4  # thickness of the world's border wall


@dataclass
class World:
    name: str
    description: str
    occ: np.ndarray  # (rows, cols) bool, row 0 = lowest y
    start: tuple[float, float, float]
    goal: tuple[float, float, float]  # x, y, half_size


# ---------------------------------------------------------------------------------------
# Drawing primitives on a grid of cell centres (ix + 0.5, iy + 0.5).


def centres(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = shape
    ys, xs = np.mgrid[0:rows, 0:cols].astype(np.float64)
    return xs + 0.5, ys + 0.5


def blank(width: int, height: int) -> np.ndarray:
    occ = np.zeros((height, width), dtype=bool)
    occ[:BORDER, :] = occ[-BORDER:, :] = True
    occ[:, :BORDER] = occ[:, -BORDER:] = True
    return occ


def box(occ: np.ndarray, x0: int, y0: int, x1: int, y1: int, value: bool = True) -> None:
    """Cells with x0 <= ix < x1 and y0 <= iy < y1."""
    occ[y0:y1, x0:x1] = value


def segment_distance(xs, ys, p, q) -> np.ndarray:
    (px, py), (qx, qy) = p, q
    dx, dy = qx - px, qy - py
    length2 = dx * dx + dy * dy
    t = np.clip(((xs - px) * dx + (ys - py) * dy) / max(length2, 1e-12), 0.0, 1.0)
    return np.hypot(xs - (px + t * dx), ys - (py + t * dy))


def capsule(shape, p, q, half_width) -> np.ndarray:
    xs, ys = centres(shape)
    return segment_distance(xs, ys, p, q) <= half_width


def polyline(shape, points, half_width) -> np.ndarray:
    mask = np.zeros(shape, dtype=bool)
    for p, q in zip(points[:-1], points[1:], strict=True):
        mask |= capsule(shape, p, q, half_width)
    return mask


def disc(shape, cx, cy, r) -> np.ndarray:
    xs, ys = centres(shape)
    return np.hypot(xs - cx, ys - cy) <= r


def ellipse(shape, cx, cy, rx, ry) -> np.ndarray:
    xs, ys = centres(shape)
    return ((xs - cx) / rx) ** 2 + ((ys - cy) / ry) ** 2 <= 1.0


def polygon(shape, points) -> np.ndarray:
    """Even-odd point-in-polygon test on the cell centres."""
    xs, ys = centres(shape)
    inside = np.zeros(shape, dtype=bool)
    n = len(points)
    for k in range(n):
        (x0, y0), (x1, y1) = points[k], points[(k + 1) % n]
        if y0 == y1:
            continue
        crosses = (ys >= min(y0, y1)) & (ys < max(y0, y1))
        x_at = x0 + (ys - y0) * (x1 - x0) / (y1 - y0)
        inside ^= crosses & (xs < x_at)
    return inside


def outline(interior: np.ndarray, thickness: int = WALL) -> np.ndarray:
    """The wall around an interior: cells outside it within `thickness` of it."""
    from scipy.ndimage import distance_transform_edt

    return ~interior & (distance_transform_edt(~interior) <= thickness)


def band_along(shape, p, direction_deg, half_width, length) -> np.ndarray:
    """Cells within half_width of the segment from p along direction (for carving doors)."""
    a = math.radians(direction_deg)
    q = (p[0] + length * math.cos(a), p[1] + length * math.sin(a))
    xs, ys = centres(shape)
    return segment_distance(xs, ys, p, q) < half_width


# ---------------------------------------------------------------------------------------
# The worlds


def world_open() -> World:
    occ = blank(200, 200)
    box(occ, 0, 98, 200, 102)  # one wall across the world, 4 thick
    box(occ, 135, 98, 165, 102, False)  # its single gap: 30 wide, x in [135, 165)
    return World("open", "Quick-test world (200 x 200): one wall across the middle with a single gap "
                 "30 wide that the object must pass upright (rotated about 90 degrees).",
                 occ, (50.0, 40.0, 0.0), (50.0, 160.0, 20.0))


def world_room() -> World:
    # The bottom-left room of `rooms` (inside [4, 396) x [4, 396)), plus a strip outside its
    # only door; the door is in the top wall, so the object (theta 0) must turn to pass.
    occ = blank(400, 520)
    box(occ, 0, 396, 400, 404)  # top wall of the room, 8 thick like the walls in `rooms`
    box(occ, 396, 0, 400, 404)  # right wall: the border is 4, the room is closed at x = 396
    box(occ, 185, 396, 215, 404, False)  # the exit door, 30 wide
    return World("room", "One room of the rooms world (392 x 392 inside) with one exit door, 30 wide, "
                 "in its top wall; the goal is just outside. For pre-training the corner agents "
                 "(the paper's Exp.3a).", occ, (100.0, 100.0, 0.0), (200.0, 460.0, 20.0))


def world_rooms() -> World:
    occ = blank(800, 800)
    box(occ, 396, 0, 404, 800)  # vertical wall between the columns of rooms, 8 thick
    box(occ, 0, 396, 800, 404)  # horizontal wall between the rows
    box(occ, 396, 185, 404, 215, False)  # bottom-left -> bottom-right, 30 wide
    box(occ, 585, 396, 617, 404, False)  # bottom-right -> top-right, 32 wide (needs theta ~ 90)
    box(occ, 396, 585, 404, 615, False)  # top-right -> top-left, 30 wide (back to theta ~ 0)
    return World("rooms", "Four rooms of 392 x 392 (paper Fig. 9), one exit door per room on the way "
                 "from the start (bottom left) round to the goal (top left): 30, 32 and 30 wide.",
                 occ, (100.0, 100.0, 0.0), (100.0, 700.0, 20.0))


def world_mouse() -> World:
    occ = blank(800, 800)
    shape = occ.shape
    body = ellipse(shape, 340, 330, 210, 140)
    head_c, head_r = (560.0, 470.0), 105.0
    head = disc(shape, *head_c, head_r)
    ears = disc(shape, 480, 590, 52) | disc(shape, 625, 598, 50)
    interior = body | head | ears
    occ |= outline(interior)
    # The neck: the head's circle continued through the body, a wall with one door 30 wide
    # facing down-left (passage direction 45 degrees).
    xs, ys = centres(shape)
    r = np.hypot(xs - head_c[0], ys - head_c[1])
    neck = body & ~head & (r <= head_r + WALL)
    neck_door = band_along(shape, head_c, -135.0, 15.0, head_r + 3 * WALL)
    occ |= neck & ~neck_door
    # The mouth: the head's outline opened at the nose, 32 wide, passage direction 0 degrees.
    occ &= ~(band_along(shape, head_c, 0.0, 16.0, head_r + 3 * WALL) & ~interior & (r > head_r - 1))
    # A rib inside the body between the start and the neck door: go round below it.
    occ |= capsule(shape, (420, 480), (420, 300), WALL / 2)
    occ |= disc(shape, 600, 505, 10)  # the eye
    # Tail, legs and whiskers: walls outside the mouse, drawn for the shape.
    tail = [(130 - 9 * k, 330 - 24 * k + 30 * math.sin(k * 0.7)) for k in range(11)]
    occ |= polyline(shape, tail, WALL / 2)
    for x0 in (250, 430):
        y0 = 330 - 140 * math.sqrt(max(0.0, 1 - ((x0 - 340) / 210) ** 2))
        occ |= polyline(shape, [(x0, y0), (x0 - 10, 110), (x0 + 25, 110)], WALL / 2)
    return World("mouse", "A maze shaped like a mouse (paper Fig. 7): start in the middle of the body, "
                 "a rib to go round, a neck door 30 wide into the head, a mouth 32 wide out of it, "
                 "goal top right.", occ, (330.0, 330.0, 0.0), (720.0, 720.0, 20.0))


def world_pteranodon() -> World:
    occ = blank(800, 800)
    shape = occ.shape
    body = ellipse(shape, 420, 330, 75, 150)
    wings = (polygon(shape, [(380, 450), (70, 300), (60, 250), (380, 330)])
             | polygon(shape, [(460, 450), (730, 300), (740, 250), (460, 330)]))
    neck = capsule(shape, (420.0, 470.0), (470.0, 600.0), 36)  # up and a little right
    head_c, head_r = (490.0, 650.0), 58.0
    head = disc(shape, *head_c, head_r)
    beak = polygon(shape, [(530, 692), (745, 640), (532, 606)])
    # The crest points backwards from the back of the head, then up to the top-left corner.
    # It starts with a narrow part 30 wide and ~45 long heading 185 degrees, only 64 degrees
    # away from the way back down the neck: coming up the neck, the object passes the crest's
    # entrance, turns in the head and comes back down-left into it (the switch-back).
    a = math.radians(185.0)
    ux, uy = math.cos(a), math.sin(a)
    p0 = (head_c[0] + (head_r - 4) * ux, head_c[1] + (head_r - 4) * uy)
    p1 = (p0[0] + 45 * ux, p0[1] + 45 * uy)
    crest_narrow = capsule(shape, p0, p1, 15)
    p2 = (p1[0] + 36 * ux, p1[1] + 36 * uy)
    crest = capsule(shape, p2, (100.0, 730.0), 36)
    interior = body | wings | neck | head | beak | crest_narrow | crest
    occ |= outline(interior)
    # The neck leaves the body through a door 32 wide in a horizontal wall (passage direction
    # vertical: the object has to turn upright).
    door_y = 455
    xs, ys = centres(shape)
    across = interior & (ys >= door_y) & (ys < door_y + WALL)
    occ |= across & ~(np.abs(xs - 424) < 16)
    occ |= disc(shape, 505, 665, 8)  # the eye
    # Legs and a short tail below the body: walls, for the shape.
    occ |= polyline(shape, [(400, 175), (385, 100), (365, 95)], WALL / 2)
    occ |= polyline(shape, [(440, 175), (455, 100), (475, 95)], WALL / 2)
    return World("pteranodon", "A pteranodon (paper Fig. 8): start in the body, a door 32 wide up into "
                 "the neck, the head with its beak to the right, and the crest pointing back to the "
                 "top left, where the goal is. The crest starts with a narrow part 30 wide right behind "
                 "the neck: the object comes up the neck past the crest's entrance and must come back "
                 "down-left into it (a switch-back).", occ, (420.0, 300.0, 0.0), (120.0, 728.0, 20.0))


WORLDS = (world_open, world_room, world_mouse, world_pteranodon, world_rooms)


# ---------------------------------------------------------------------------------------
# Writing


def without_specks(occ: np.ndarray) -> np.ndarray:
    """Drop wall cells that no 2 x 2 block of wall covers (one-cell bumps on curved outlines):
    afterwards every wall is at least two cells thick in x and in y."""
    from scipy.ndimage import binary_opening

    return binary_opening(occ, structure=np.ones((2, 2), dtype=bool), border_value=1)


def write_world(world: World, out: Path) -> None:
    maps = out / "maps"
    maps.mkdir(parents=True, exist_ok=True)
    image = np.where(world.occ, 0, 254).astype(np.uint8)[::-1]  # image row 0 is the top
    Image.fromarray(np.ascontiguousarray(image), mode="L").save(maps / f"{world.name}.pgm")
    (maps / f"{world.name}.yaml").write_text(
        f"image: {world.name}.pgm\n"
        "resolution: 1.0\n"
        "origin: [0.0, 0.0, 0.0]\n"
        "negate: 0\n"
        "occupied_thresh: 0.65\n"
        "free_thresh: 0.25\n"
        "mode: trinary\n")
    x, y, theta = world.start
    gx, gy, half = world.goal
    (out / f"{world.name}.yaml").write_text(
        "# Generated by scripts/draw_worlds.py; edit that script, not this file.\n"
        f"name: {world.name}\n"
        f"description: \"{world.description}\"\n"
        f"map: maps/{world.name}.yaml\n"
        f"start: {{x: {x}, y: {y}, theta: {theta}}}\n"
        f"goal: {{x: {gx}, y: {gy}, half_size: {half}}}\n")


# ---------------------------------------------------------------------------------------
# Verification: can the 40 x 20 object get there at all?


def reachable(occ: np.ndarray, start, goal, length=40.0, width=20.0, inflate=1.0, step_deg=5) -> bool:
    """Coarse configuration-space search: headings every step_deg over 180 degrees (the rectangle
    is symmetric), footprint inflated by `inflate`, 6-connected cells (x, y, heading)."""
    from scipy.ndimage import label
    from scipy.signal import fftconvolve

    a, b = length / 2 + inflate, width / 2 + inflate
    reach = int(math.ceil(math.hypot(a, b))) + 1
    ky, kx = np.mgrid[-reach:reach + 1, -reach:reach + 1].astype(np.float64)
    headings = np.arange(0, 180, step_deg)
    free = np.empty((len(headings), *occ.shape), dtype=bool)
    occf = occ.astype(np.float64)
    for k, deg in enumerate(headings):
        c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
        u, v = c * kx + s * ky, -s * kx + c * ky  # body-frame coordinates of the kernel cells
        kernel = ((np.abs(u) <= a) & (np.abs(v) <= b)).astype(np.float64)
        hits = fftconvolve(occf, kernel, mode="same")
        free[k] = hits < 0.5
        free[k, :reach, :] = free[k, -reach:, :] = False
        free[k, :, :reach] = free[k, :, -reach:] = False
    labels, _ = label(free)
    # headings wrap: 180 - step is next to 0
    first, last = labels[0], labels[-1]
    both = (first > 0) & (last > 0)
    pairs = set(zip(first[both].tolist(), last[both].tolist(), strict=True))
    parent: dict[int, int] = {}

    def find(i: int) -> int:
        while parent.get(i, i) != i:
            i = parent[i]
        return i

    for p, q in pairs:
        rp, rq = find(p), find(q)
        if rp != rq:
            parent[rp] = rq
    sx, sy, st = start
    k0 = int(round(math.degrees(st) / step_deg)) % len(headings)
    start_label = labels[k0, int(sy), int(sx)]
    if start_label == 0:
        return False
    gx, gy, half = goal
    goal_labels = labels[:, int(gy - half):int(gy + half), int(gx - half):int(gx + half)]
    return any(find(int(g)) == find(int(start_label)) for g in np.unique(goal_labels) if g)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "src" / "piano_sim" / "worlds")
    parser.add_argument("--no-verify", action="store_true", help="skip the configuration-space search")
    args = parser.parse_args(argv)
    for package in ("piano_sim", "piano_contract"):
        sys.path.insert(0, str(ROOT / "src" / package))
    from piano_sim.check import check_scenario, format_report
    from piano_sim.world import load_scenario

    ok = True
    for make in WORLDS:
        world = make()
        world.occ = without_specks(world.occ)
        write_world(world, args.out)
        report = check_scenario(load_scenario(args.out / f"{world.name}.yaml"))
        print(format_report(report))
        if not args.no_verify:
            route = reachable(world.occ, world.start, world.goal)
            print(f"  route for the object (configuration-space search): {'yes' if route else 'NO'}")
            ok &= route
        ok &= report.ok and bool(report.needs_rotation)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
