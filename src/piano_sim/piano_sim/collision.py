"""Collision of the rectangle against the map, checked along the motion, and the range rays.

The hot path of the simulator, compiled with numba (cached on disk, bit-identical to the
plain-Python reading of the same loops). Sampling rules that make "no tunnelling" hold:
- the rectangle's boundary is sampled every half cell; a wall one cell thick that crosses an
  edge always holds a sample;
- a motion is cut into sub-steps so that no boundary point moves more than half a cell
  between two checks, so no point can jump over a one-cell wall at any heading.
A boundary check suffices along a motion that starts free: an obstacle can only enter the
rectangle through its boundary. A pose checked on its own (the start) checks the area too.
Everything outside the map counts as an obstacle.

Speed: a clearance map (distance from each cell to the nearest obstacle) lets a check skip all
points when a disc around the centre that holds the whole rectangle is provably free, skip a run of
CHUNK consecutive boundary points when a disc that holds them is free (near a wall, most of the
boundary is not), and lets a corner skip its rays when nothing lies within sensor range. The skips
are conservative, so results are exactly those of the full check.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from scipy import ndimage

from .geometry import ObjectSpec, OccupancyMap

SAMPLE_SPACING = 0.5  # in cells: boundary sample spacing and largest sub-step displacement
CHUNK = 8  # boundary points per disc of the chunked check (4 cells of boundary at the default spacing)
SKIP_MARGIN = 1e-9  # world units: a disc is skipped only when clearly free, whatever the rounding


def boundary_samples(spec: ObjectSpec, resolution: float, spacing: float = SAMPLE_SPACING) -> np.ndarray:
    """Body-frame points on the rectangle's boundary, corners included, every spacing cells."""
    a, b = spec.a, spec.b
    corners = np.array([[a, b], [-a, b], [-a, -b], [a, -b]])
    points = []
    for k in range(4):
        p, q = corners[k], corners[(k + 1) % 4]
        n = max(1, math.ceil(np.linalg.norm(q - p) / (spacing * resolution)))
        t = np.arange(n)[:, None] / n
        points.append(p + t * (q - p))
    return np.ascontiguousarray(np.concatenate(points))


def boundary_chunks(points: np.ndarray, size: int = CHUNK) -> np.ndarray:
    """(k, 3) discs, one per run of `size` consecutive points (the last run may be shorter): body-frame
    centre x, y and radius, the largest distance of the run's points from the centre."""
    chunks = []
    for first in range(0, len(points), size):
        run = points[first:first + size]
        centre = (run.min(axis=0) + run.max(axis=0)) / 2
        chunks.append((*centre, float(np.hypot(*(run - centre).T).max())))
    return np.ascontiguousarray(chunks, dtype=np.float64)


def area_samples(spec: ObjectSpec, resolution: float, spacing: float = SAMPLE_SPACING) -> np.ndarray:
    """Body-frame points filling the rectangle, every spacing cells, boundary included."""
    step = spacing * resolution
    xs = np.linspace(-spec.a, spec.a, max(2, math.ceil(spec.length / step) + 1))
    ys = np.linspace(-spec.b, spec.b, max(2, math.ceil(spec.width / step) + 1))
    gx, gy = np.meshgrid(xs, ys)
    return np.ascontiguousarray(np.stack([gx.ravel(), gy.ravel()], axis=1))


def clearance_map(world: OccupancyMap) -> np.ndarray:
    """Per cell, a lower bound on the distance (world units) from any point of the cell to any
    obstacle or the map edge: the centre-to-centre distance transform less one cell diagonal."""
    padded = np.pad(world.occupied, 1, constant_values=True)
    distance = ndimage.distance_transform_edt(~padded)[1:-1, 1:-1]
    return np.ascontiguousarray((distance - math.sqrt(2.0)) * world.resolution)


@numba.njit(cache=True, nogil=True)
def clearance_at(clearance, resolution, origin_x, origin_y, x, y):
    rows, cols = clearance.shape
    ix = int(math.floor((x - origin_x) / resolution))
    iy = int(math.floor((y - origin_y) / resolution))
    if ix < 0 or iy < 0 or ix >= cols or iy >= rows:
        return -1.0
    return clearance[iy, ix]


@numba.njit(cache=True, nogil=True)
def _run_blocked(occupied, origin_x, origin_y, body_points, first, last, x, y, c, s, inv):
    """True if a body point first..last-1 at (x, y) rotated by (c, s) = (cos, sin) lies in an occupied or
    outside cell (inv = 1 / resolution)."""
    rows, cols = occupied.shape
    for k in range(first, last):
        bx = body_points[k, 0]
        by = body_points[k, 1]
        ix = int(math.floor((x + c * bx - s * by - origin_x) * inv))
        iy = int(math.floor((y + s * bx + c * by - origin_y) * inv))
        if ix < 0 or iy < 0 or ix >= cols or iy >= rows or occupied[iy, ix]:
            return True
    return False


@numba.njit(cache=True, nogil=True)
def points_blocked(occupied, resolution, origin_x, origin_y, body_points, x, y, theta):
    """True if any body point, placed at pose (x, y, theta), lies in an occupied or outside cell."""
    return _run_blocked(occupied, origin_x, origin_y, body_points, 0, body_points.shape[0], x, y,
                        math.cos(theta), math.sin(theta), 1.0 / resolution)


@numba.njit(cache=True, nogil=True)
def chunks_blocked(occupied, clearance, resolution, origin_x, origin_y, body_points, chunks, x, y, theta):
    """points_blocked of body_points by runs of CHUNK: a run whose disc (chunks) lies in free space, by the
    clearance at its centre, holds no blocked point and is not checked point by point."""
    c = math.cos(theta)
    s = math.sin(theta)
    inv = 1.0 / resolution
    count = body_points.shape[0]
    for k in range(chunks.shape[0]):
        cx = x + c * chunks[k, 0] - s * chunks[k, 1]
        cy = y + s * chunks[k, 0] + c * chunks[k, 1]
        if clearance_at(clearance, resolution, origin_x, origin_y, cx, cy) > chunks[k, 2] + SKIP_MARGIN:
            continue
        last = min(count, (k + 1) * CHUNK)
        if _run_blocked(occupied, origin_x, origin_y, body_points, k * CHUNK, last, x, y, c, s, inv):
            return True
    return False


@numba.njit(cache=True, nogil=True)
def sweep_blocked(occupied, clearance, resolution, origin_x, origin_y, body_points, chunks, reach,
                  x, y, theta, dx, dy, dtheta, spacing):
    """True if the rectangle hits anything while moving linearly by (dx, dy, dtheta).

    reach is the largest distance of a body point from the centre: a point moves at most
    |d| + |dtheta| * reach, which fixes the number of sub-steps. A sub-step whose centre has
    clearance beyond reach holds the whole rectangle in free space and needs no point check; the
    others check the points by chunks (boundary_chunks of body_points).
    """
    distance = math.sqrt(dx * dx + dy * dy)
    if clearance_at(clearance, resolution, origin_x, origin_y, x, y) > reach + distance:
        return False  # the disc swept by the whole motion is free
    travel = distance + abs(dtheta) * reach
    n = max(1, int(math.ceil(travel / (spacing * resolution))))
    for k in range(1, n + 1):
        f = k / n
        cx = x + f * dx
        cy = y + f * dy
        if clearance_at(clearance, resolution, origin_x, origin_y, cx, cy) > reach:
            continue
        if chunks_blocked(occupied, clearance, resolution, origin_x, origin_y, body_points, chunks, cx, cy,
                          theta + f * dtheta):
            return True
    return False


@numba.njit(cache=True, nogil=True)
def ray_distance(occupied, resolution, origin_x, origin_y, px, py, ux, uy, max_range):
    """Distance from (px, py) along unit (ux, uy) to the first occupied or outside cell.

    Exact grid traversal (Amanatides-Woo). Returns inf when nothing lies within max_range.
    """
    rows, cols = occupied.shape
    gx = (px - origin_x) / resolution
    gy = (py - origin_y) / resolution
    ix = int(math.floor(gx))
    iy = int(math.floor(gy))
    limit = max_range / resolution
    if ux > 0:
        step_x = 1
        t_max_x = (ix + 1 - gx) / ux
        t_delta_x = 1.0 / ux
    elif ux < 0:
        step_x = -1
        t_max_x = (gx - ix) / -ux
        t_delta_x = -1.0 / ux
    else:
        step_x = 0
        t_max_x = math.inf
        t_delta_x = math.inf
    if uy > 0:
        step_y = 1
        t_max_y = (iy + 1 - gy) / uy
        t_delta_y = 1.0 / uy
    elif uy < 0:
        step_y = -1
        t_max_y = (gy - iy) / -uy
        t_delta_y = -1.0 / uy
    else:
        step_y = 0
        t_max_y = math.inf
        t_delta_y = math.inf
    t = 0.0
    while t <= limit:
        if ix < 0 or iy < 0 or ix >= cols or iy >= rows or occupied[iy, ix]:
            return t * resolution
        if t_max_x < t_max_y:
            t = t_max_x
            t_max_x += t_delta_x
            ix += step_x
        else:
            t = t_max_y
            t_max_y += t_delta_y
            iy += step_y
    return math.inf


@numba.njit(cache=True, nogil=True)
def cast_rays(occupied, clearance, resolution, origin_x, origin_y, corners, ray_angles, x, y, theta,
              max_range, out):
    """Fill out[i, j] with the range of ray j of corner i at pose (x, y, theta).

    corners: (4, 2) body-frame corner positions; ray_angles: (4, 5) body-frame ray directions.
    """
    c = math.cos(theta)
    s = math.sin(theta)
    for i in range(corners.shape[0]):
        px = x + c * corners[i, 0] - s * corners[i, 1]
        py = y + s * corners[i, 0] + c * corners[i, 1]
        if clearance_at(clearance, resolution, origin_x, origin_y, px, py) > max_range:
            for j in range(ray_angles.shape[1]):
                out[i, j] = math.inf  # nothing within range of this corner
            continue
        for j in range(ray_angles.shape[1]):
            angle = theta + ray_angles[i, j]
            out[i, j] = ray_distance(occupied, resolution, origin_x, origin_y, px, py,
                                     math.cos(angle), math.sin(angle), max_range)


def pose_is_free(world: OccupancyMap, spec: ObjectSpec, x: float, y: float, theta: float) -> bool:
    """The whole rectangle at (x, y, theta) lies in free cells inside the map."""
    return not points_blocked(world.occupied, world.resolution, world.origin_x, world.origin_y,
                              area_samples(spec, world.resolution), x, y, theta)


def motion_is_free(world: OccupancyMap, spec: ObjectSpec, x: float, y: float, theta: float,
                   dx: float, dy: float, dtheta: float) -> bool:
    """Moving linearly from (x, y, theta) by (dx, dy, dtheta) touches no obstacle (start assumed free)."""
    samples = boundary_samples(spec, world.resolution)
    reach = float(np.hypot(samples[:, 0], samples[:, 1]).max())
    return not sweep_blocked(world.occupied, clearance_map(world), world.resolution, world.origin_x,
                             world.origin_y, samples, boundary_chunks(samples), reach, x, y, theta, dx, dy,
                             dtheta, SAMPLE_SPACING)
