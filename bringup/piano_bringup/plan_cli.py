"""`piano plan SCENARIO`: the classical baseline (OMPL) from the command line.

  piano plan SCENARIO [--planner rrtstar|rrtconnect|prmstar] [--time S] [--seed N] [--output DIR]

Prints the shortest path length found (the centre's Euclidean length), the planner that found
it and the planning time. Exit 0 when solved, 1 when no path was found within the budget,
2 for a user error. --output DIR writes path.csv (x, y, theta of each waypoint) and plan.png.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from .cli_common import UserError, count, load_scenario

EXIT_UNSOLVED = 1


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text}")
    return value


def add_commands(sub: argparse._SubParsersAction) -> None:
    from piano_training.baseline import PLANNERS

    parser = sub.add_parser("plan", help="plan an SE(2) path with OMPL (the classical baseline)")
    parser.add_argument("scenario", help="scenario YAML, or a shipped world name")
    parser.add_argument("--planner", choices=PLANNERS, default="rrtstar",
                        help="rrtstar or prmstar: RRTConnect first, then the optimal planner for the rest "
                             "of the budget; rrtconnect: stop at the first path (default rrtstar)")
    parser.add_argument("--time", type=_seconds, default=10.0,
                        help="planning time budget in seconds (default 10)")
    parser.add_argument("--seed", type=count, default=0, help="OMPL's random seed (default 0)")
    parser.add_argument("--output", "-o", type=Path, help="folder for path.csv and plan.png")
    parser.set_defaults(func=cmd_plan)


def cmd_plan(args: argparse.Namespace) -> int:
    from piano_training.baseline import plan

    scenario = load_scenario(args.scenario)
    if args.output is not None and args.output.exists() and not args.output.is_dir():
        raise UserError(f"--output: {args.output} exists and is not a folder")
    result = plan(scenario, planner=args.planner, time_budget=args.time, seed=args.seed)
    if not result.solved:
        print(f"{scenario.name}: no path found by {args.planner} within {args.time:g} s "
              f"(seed {args.seed})")
        return EXIT_UNSOLVED
    first = next((a["time"] for a in result.attempts if a["solved"]), None)
    print(f"{scenario.name}: shortest path {result.length:.1f} (centre length; SE(2) length "
          f"{result.se2_length:.1f}) found by {result.planner}, {len(result.path)} waypoints; "
          f"planning time {result.planning_time:.1f} s, first path after {first:.1f} s "
          f"(planner {args.planner}, budget {args.time:g} s, seed {args.seed})")
    if args.output is not None:
        try:
            args.output.mkdir(parents=True, exist_ok=True)
            write_csv(result, args.output / "path.csv")
            draw(scenario, result, args.output / "plan.png")
        except OSError as exc:
            raise UserError(f"--output: cannot write {args.output}: {exc.strerror or exc}") from None
        print(f"wrote {args.output}/path.csv and {args.output}/plan.png")
    return 0


def write_csv(result, path: Path) -> None:
    lines = ["x,y,theta"] + [f"{x:.6f},{y:.6f},{t:.6f}" for x, y, t in result.path]
    path.write_text("\n".join(lines) + "\n")


def draw(scenario, result, path: Path) -> None:
    """Map, start, goal square, the path and the rectangle every few cells along it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Polygon, Rectangle

    from piano_training.baseline import interpolate

    world = scenario.map
    spec = scenario.object
    extent = (world.origin_x, world.origin_x + world.width, world.origin_y, world.origin_y + world.height)
    size = 7.0
    aspect = world.height / world.width
    fig, ax = plt.subplots(figsize=(size, max(3.0, size * aspect)), dpi=110)
    ax.imshow(world.occupied, origin="lower", extent=extent, cmap="Greys", vmin=0, vmax=1.3,
              interpolation="nearest")
    goal = scenario.goal
    ax.add_patch(Rectangle((goal.x - goal.half_size, goal.y - goal.half_size), 2 * goal.half_size,
                           2 * goal.half_size, facecolor="tab:green", alpha=0.35, edgecolor="tab:green",
                           label="goal"))
    reach = math.hypot(spec.a, spec.b)
    fine = interpolate(result.path, reach, 0.5 * world.resolution)
    ax.plot(fine[:, 0], fine[:, 1], color="tab:red", lw=1.5, label=f"path {result.length:.0f}")
    corners = np.array([[spec.a, spec.b], [-spec.a, spec.b], [-spec.a, -spec.b], [spec.a, -spec.b]])
    # the rectangle every ~3 object widths of travel, and at both ends
    travel = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(fine[:, 0]), np.diff(fine[:, 1]))
                                              + reach * np.abs(np.diff(fine[:, 2])))])
    marks = sorted({0, len(fine) - 1, *np.searchsorted(travel, np.arange(0, travel[-1], 3 * spec.width))})
    for k in marks:
        x, y, t = fine[min(k, len(fine) - 1)]
        rot = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
        first, last = k == 0, k == len(fine) - 1
        colour = "tab:blue" if first else "tab:green" if last else "tab:orange"
        ax.add_patch(Polygon(corners @ rot.T + (x, y), closed=True, fill=False, edgecolor=colour,
                             lw=1.6 if first or last else 0.9))
    ax.plot([scenario.start.x], [scenario.start.y], "o", color="tab:blue", ms=4, label="start")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_title(f"{scenario.name}: {result.planner}, length {result.length:.1f}, "
                 f"{result.planning_time:.1f} s")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
