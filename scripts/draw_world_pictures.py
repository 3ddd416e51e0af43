#!/usr/bin/env python3
"""Draw a picture of each shipped world into docs/worlds/<name>.png (matplotlib, Agg backend).

The map in grey (obstacles dark), the start pose as the object's rectangle with an arrow
along its long side (body x), the goal square in red, axes in world units; the title gives
the narrowest passage from start to goal as piano_sim.check computes it.

Usage: python scripts/draw_world_pictures.py [--out DIR] [names...]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Polygon, Rectangle  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def draw(name: str, out: Path) -> Path:
    from piano_sim.check import check_scenario
    from piano_sim.world import load

    scenario = load(name)
    report = check_scenario(scenario)
    world = scenario.map
    extent = (world.origin_x, world.origin_x + world.width, world.origin_y, world.origin_y + world.height)
    scale = max(world.width, world.height) / 800.0
    size = (2.5 + 5.5 * world.width / 800 / scale, 2 + 5.5 * world.height / 800 / scale)
    fig, ax = plt.subplots(figsize=size, dpi=100)
    ax.imshow(world.occupied, origin="lower", extent=extent, cmap="Greys", vmin=0, vmax=1.6,
              interpolation="nearest")
    start, spec = scenario.start, scenario.object
    c, s = math.cos(start.theta), math.sin(start.theta)
    corners = [(start.x + c * bx - s * by, start.y + s * bx + c * by)
               for bx, by in ((spec.a, spec.b), (-spec.a, spec.b), (-spec.a, -spec.b), (spec.a, -spec.b))]
    ax.add_patch(Polygon(corners, closed=True, facecolor="tab:blue", edgecolor="navy", alpha=0.8,
                         label=f"start ({spec.length:g} x {spec.width:g})"))
    ax.annotate("", xy=(start.x + c * spec.a * 1.6, start.y + s * spec.a * 1.6), xytext=(start.x, start.y),
                arrowprops={"arrowstyle": "->", "color": "navy"})
    goal = scenario.goal
    ax.add_patch(Rectangle((goal.x - goal.half_size, goal.y - goal.half_size), 2 * goal.half_size,
                           2 * goal.half_size, facecolor="red", edgecolor="darkred", alpha=0.7, label="goal"))
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (world units)")
    ax.set_ylabel("y (world units)")
    ax.grid(True, color="tab:gray", alpha=0.25, linewidth=0.5)
    ax.set_title(f"{scenario.name}: {world.width:g} x {world.height:g}, "
                 f"narrowest passage {report.narrowest_passage:g}", fontsize=10)
    ax.legend(loc="lower right", fontsize=8, framealpha=0.9)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{scenario.name}.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    for package in ("piano_sim", "piano_contract"):
        sys.path.insert(0, str(ROOT / "src" / package))
    from piano_sim.world import SHIPPED_WORLDS

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "worlds")
    parser.add_argument("names", nargs="*", default=list(SHIPPED_WORLDS))
    args = parser.parse_args(argv)
    for name in args.names:
        print(draw(name, args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
