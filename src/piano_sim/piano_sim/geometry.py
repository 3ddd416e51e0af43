"""The shapes of a world: the occupancy grid of a map and the object's rectangle. world reads them
from files and collision tests them against each other; both import them from here (and collision
nothing of world's).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class OccupancyMap:
    """Obstacles on a grid. occupied[iy, ix] is the cell at x = origin_x + (ix + 0.5) * resolution.

    Row 0 is the lowest y (map_server's image row 0 is the top edge; it is flipped on load).
    The object may only move where the map says free (0): unknown cells (-1) and partly occupied
    ones (1..99 of a scale map) count as obstacles.
    """

    occupied: np.ndarray
    resolution: float
    origin_x: float = 0.0
    origin_y: float = 0.0
    source: str = "<memory>"
    occupancy: np.ndarray | None = field(default=None, compare=False, repr=False)

    @property
    def rows(self) -> int:
        return int(self.occupied.shape[0])

    @property
    def cols(self) -> int:
        return int(self.occupied.shape[1])

    @property
    def width(self) -> float:
        return self.cols * self.resolution

    @property
    def height(self) -> float:
        return self.rows * self.resolution

    def contains(self, x: float, y: float) -> bool:
        return (self.origin_x <= x < self.origin_x + self.width
                and self.origin_y <= y < self.origin_y + self.height)

    @property
    def unknown_cells(self) -> int:
        """Cells the map marks unknown (-1): obstacles for the object."""
        return int((self.occupancy_values() < 0).sum())

    def occupancy_values(self) -> np.ndarray:
        """Cells as OccupancyGrid values (0 free, 100 occupied, -1 unknown), row 0 lowest y."""
        if self.occupancy is not None:
            return self.occupancy
        return np.where(self.occupied, 100, 0).astype(np.int8)



@dataclass(frozen=True)
class ObjectSpec:
    """The rigid rectangle: long side 2a = length, short side 2b = width."""

    length: float = 40.0
    width: float = 20.0
    mass: float = 1.0

    @property
    def a(self) -> float:
        return self.length / 2.0

    @property
    def b(self) -> float:
        return self.width / 2.0
