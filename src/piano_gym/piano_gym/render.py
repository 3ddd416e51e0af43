"""rgb_array frames with Pillow: the map, the goal square, the object and its 20 rays.

The map is drawn once per scenario; a frame copies it and draws the rest (no matplotlib per frame).
Image row 0 is the map's top edge (highest y), as in the map_server image.
"""

from __future__ import annotations

import math

import numpy as np
from PIL import Image, ImageDraw

from piano_sim.world import Scenario

FREE, OCCUPIED = (255, 255, 255), (60, 60, 60)
GOAL, OBJECT, OUTLINE, RAY, HIT = (120, 200, 120), (40, 90, 200), (10, 30, 90), (230, 120, 40), (200, 20, 20)
DEFAULT_SIZE = 400  # pixels of the map's longer side


class Renderer:
    def __init__(self, scenario: Scenario, corners: np.ndarray, ray_angles: np.ndarray, sensor_range: float,
                 size: int = DEFAULT_SIZE):
        world = scenario.map
        self.scale = size / max(world.width, world.height)  # pixels per world unit
        self.width = max(1, round(world.width * self.scale))
        self.height = max(1, round(world.height * self.scale))
        self.origin = (world.origin_x, world.origin_y)
        self.corners, self.ray_angles, self.sensor_range = corners, ray_angles, sensor_range
        cells = np.where(world.occupied[::-1, :, None], OCCUPIED, FREE).astype(np.uint8)  # row 0 = top
        self.base = Image.fromarray(cells, "RGB").resize((self.width, self.height), Image.NEAREST)
        goal = scenario.goal
        ImageDraw.Draw(self.base).rectangle(
            [self.pixel(goal.x - goal.half_size, goal.y + goal.half_size),
             self.pixel(goal.x + goal.half_size, goal.y - goal.half_size)], fill=GOAL)

    def pixel(self, x: float, y: float) -> tuple[float, float]:
        """Image coordinates (column, row) of the world point (x, y)."""
        return (x - self.origin[0]) * self.scale, self.height - (y - self.origin[1]) * self.scale

    def frame(self, x: float, y: float, theta: float, ranges: np.ndarray) -> np.ndarray:
        """(height, width, 3) uint8 of the object at (x, y, theta) with its ranges (4, 5)."""
        image = self.base.copy()
        draw = ImageDraw.Draw(image)
        c, s = math.cos(theta), math.sin(theta)
        corners = [(x + c * bx - s * by, y + s * bx + c * by) for bx, by in self.corners]
        draw.polygon([self.pixel(*p) for p in corners], fill=OBJECT, outline=OUTLINE)
        for i, (px, py) in enumerate(corners):
            for j, offset in enumerate(self.ray_angles[i]):
                length = float(ranges[i, j])
                hit = math.isfinite(length)
                length = length if hit else self.sensor_range
                end = (px + length * math.cos(theta + offset), py + length * math.sin(theta + offset))
                draw.line([self.pixel(px, py), self.pixel(*end)], fill=HIT if hit else RAY, width=1)
        return np.asarray(image, dtype=np.uint8)
