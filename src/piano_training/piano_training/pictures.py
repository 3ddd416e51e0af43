"""Pictures of a run (matplotlib, PNG): trajectories as in the paper's figures, learning curves,
and what the training agent has learned. Reads only a run's output folder.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon, Rectangle  # noqa: E402

from piano_sim.world import Scenario  # noqa: E402


def _footprint(spec, x: float, y: float, theta: float) -> np.ndarray:
    corners = np.array([[spec.a, spec.b], [-spec.a, spec.b], [-spec.a, -spec.b], [spec.a, -spec.b]])
    c, s = np.cos(theta), np.sin(theta)
    return corners @ np.array([[c, s], [-s, c]]) + np.array([x, y])


def _draw_world(ax, scenario: Scenario) -> None:
    world = scenario.map
    extent = (world.origin_x, world.origin_x + world.width, world.origin_y, world.origin_y + world.height)
    ax.imshow(world.occupied, origin="lower", extent=extent, cmap="Greys", vmin=0, vmax=1.6,
              interpolation="nearest")
    goal = scenario.goal
    ax.add_patch(Rectangle((goal.x - goal.half_size, goal.y - goal.half_size), 2 * goal.half_size,
                           2 * goal.half_size, fill=False, edgecolor="red", linewidth=2, label="goal"))
    start = scenario.start
    ax.add_patch(Polygon(_footprint(scenario.object, start.x, start.y, start.theta), closed=True,
                         facecolor="none", edgecolor="green", linewidth=1.5, label="start"))
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel(f"x ({scenario.units})")
    ax.set_ylabel(f"y ({scenario.units})")


def _switch_back(path: np.ndarray, window: int = 12) -> int | None:
    """Index of the sharpest reversal of the centre's motion along the path (a switch-back), if any."""
    if len(path) < 2 * window + 1:
        return None
    xy = path[:, :2]
    before = xy[window:-window] - xy[:-2 * window]
    after = xy[2 * window:] - xy[window:-window]
    norms = np.linalg.norm(before, axis=1) * np.linalg.norm(after, axis=1)
    ok = norms > 1e-6
    if not ok.any():
        return None
    cosine = np.full(len(before), 1.0)
    cosine[ok] = (before[ok] * after[ok]).sum(axis=1) / norms[ok]
    k = int(np.argmin(cosine))
    return k + window if cosine[k] < -0.5 else None


def _map_figsize(world, colorbar: bool = False) -> tuple[float, float]:
    """Inches for a picture of the map: 7 along its longer side, the other by its aspect (5 at least: room
    for the title and the legend), and room for a colorbar beside a map taller than wide. 7 x 7 for a
    square map."""
    aspect = world.width / world.height
    if aspect >= 1.0:
        return 7.0, max(5.0, 7.0 / aspect)
    return max(5.0, 7.0 * aspect) + (1.5 if colorbar else 0.0), 7.0


def _within(centre: float, half: float, low: float, high: float) -> float:
    """A zoom window's centre moved so that the window stays on the map (centred on it if it is wider)."""
    if high - low <= 2 * half:
        return 0.5 * (low + high)
    return min(max(centre, low + half), high - half)


def trajectory_figure(scenario: Scenario, paths: dict[str, np.ndarray], out: Path, *, every: int = 8) -> Path:
    """The map, start, goal, earlier training paths faint, the evaluation path with the rectangle
    drawn every few steps, and a zoomed inset where the path switches back (on a map at least four times
    the zoom's half width across)."""
    fig, ax = plt.subplots(figsize=_map_figsize(scenario.map), dpi=110)
    _draw_world(ax, scenario)
    train = sorted((k for k in paths if k.startswith("train_")), key=lambda k: int(k.split("_")[1]))
    for k in train:
        ax.plot(paths[k][:, 0], paths[k][:, 1], color="tab:blue", alpha=0.15, linewidth=0.7)
    evals = sorted(k for k in paths if k.startswith("eval_"))
    shown = paths[evals[0]] if evals else (paths[train[-1]] if train else None)
    title = f"{scenario.name}: "
    if shown is not None:
        ax.plot(shown[:, 0], shown[:, 1], color="tab:orange", linewidth=1.5,
                label="evaluation path" if evals else "last training path")
        for x, y, theta in shown[::every]:
            ax.add_patch(Polygon(_footprint(scenario.object, x, y, theta), closed=True, facecolor="none",
                                 edgecolor="tab:orange", linewidth=0.6, alpha=0.8))
        title += f"{'evaluation' if evals else 'last training'} path, {len(shown) - 1} steps"
        k = _switch_back(shown)
        half = 1.5 * scenario.object.length  # 60 for the paper's object: the zoom follows the object
        world = scenario.map
        if k is not None and 4 * half <= min(world.width, world.height):  # else the map shows it as large
            x0, y0 = shown[k, :2]
            inset = ax.inset_axes([0.62, 0.02, 0.36, 0.36])
            _draw_world(inset, scenario)
            inset.plot(shown[:, 0], shown[:, 1], color="tab:orange", linewidth=1.0)
            for x, y, theta in shown[max(0, k - 30):k + 30:2]:
                inset.add_patch(Polygon(_footprint(scenario.object, x, y, theta), closed=True,
                                        facecolor="none", edgecolor="tab:orange", linewidth=0.5))
            x0 = _within(x0, half, world.origin_x, world.origin_x + world.width)
            y0 = _within(y0, half, world.origin_y, world.origin_y + world.height)
            inset.set_xlim(x0 - half, x0 + half)
            inset.set_ylim(y0 - half, y0 + half)
            inset.set_xticks([])
            inset.set_yticks([])
            inset.set_xlabel("")
            inset.set_ylabel("")
            inset.set_title("switch-back", fontsize=8)
            ax.indicate_inset_zoom(inset, edgecolor="black")
    ax.set_title(title + f"; {len(train)} earlier training paths (faint)", fontsize=9)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def read_metrics(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def learning_curves(rows: list[dict[str, str]], out: Path, *, window: int = 20, title: str = "") -> Path:
    """Steps and collisions per training episode (log scale), with the rolling success rate."""
    train = [r for r in rows if r["phase"] == "train"]
    episodes = np.array([int(r["episode"]) for r in train])
    steps = np.array([int(r["steps"]) for r in train])
    collisions = np.array([int(r["collisions"]) for r in train])
    reached = np.array([int(r["reached"]) for r in train], dtype=float)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), dpi=110, sharex=True)
    ax1.plot(episodes, np.maximum(steps, 1), color="tab:blue", linewidth=0.8, label="steps")
    ax1.plot(episodes, np.maximum(collisions, 1), color="tab:red", linewidth=0.8, alpha=0.7,
             label="collisions")
    ax1.set_yscale("log")
    ax1.set_ylabel("per episode")
    ax1.legend(fontsize=8)
    ax1.set_title(title or "learning curves", fontsize=10)
    if len(reached):
        kernel = np.ones(min(window, len(reached))) / min(window, len(reached))
        rolling = np.convolve(reached, kernel, mode="valid")
        ax2.plot(episodes[len(episodes) - len(rolling):], rolling, color="tab:green")
    ax2.set_ylim(-0.05, 1.05)
    ax2.set_ylabel(f"success rate ({window} ep.)")
    ax2.set_xlabel("training episode")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def value_map(scenario: Scenario, tables: dict[str, np.ndarray], out: Path) -> Path:
    """The training agent's learned value: V for the paper's agent, the visited cells and
    learned failures for the planner."""
    fig, ax = plt.subplots(figsize=_map_figsize(scenario.map, colorbar=True), dpi=110)
    world = scenario.map
    extent = (world.origin_x, world.origin_x + world.width, world.origin_y, world.origin_y + world.height)
    if "training_v" in tables:
        v = tables["training_v"]
        shown = np.log10(np.clip(v, 1e-12, None))
        image = ax.imshow(shown, origin="lower", extent=extent, cmap="viridis", interpolation="nearest")
        fig.colorbar(image, ax=ax, shrink=0.8, label="log10 V")
        ax.set_title(f"{scenario.name}: training agent's V (log scale)", fontsize=10)
    elif "training_failures" in tables:
        failures = tables["training_failures"].sum(axis=2)
        visited = tables["training_visited"]
        shown = np.where(visited, np.log10(1.0 + failures), np.nan)
        image = ax.imshow(shown, origin="lower", extent=extent, cmap="magma", interpolation="nearest")
        fig.colorbar(image, ax=ax, shrink=0.8, label="log10(1 + failed moves) of visited cells")
        ax.set_title(f"{scenario.name}: planner's learned model (blank = never visited)", fontsize=10)
    ax.contour(world.occupied.astype(float), levels=[0.5], colors="white", linewidths=0.6,
               extent=extent, origin="lower")
    goal = scenario.goal
    ax.add_patch(Rectangle((goal.x - goal.half_size, goal.y - goal.half_size), 2 * goal.half_size,
                           2 * goal.half_size, fill=False, edgecolor="red", linewidth=2))
    ax.set_aspect("equal")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def run_pictures(run_dir: str | Path, scenario: Scenario | None = None) -> list[Path]:
    """All pictures of a run folder (metrics.csv, paths.npz, tables.npz, summary.json)."""
    run_dir = Path(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    if scenario is None:
        from piano_sim.world import load

        scenario = load(summary.get("scenario_path") or summary["scenario"])
    written = []
    with np.load(run_dir / "paths.npz") as data:
        paths = {k: data[k] for k in data.files if not k.endswith("_actions")}
    written.append(trajectory_figure(scenario, paths, run_dir / "trajectory.png"))
    written.append(learning_curves(read_metrics(run_dir / "metrics.csv"), run_dir / "learning_curves.png",
                                   title=f"{scenario.name}, training agent {summary.get('training_agent')}"))
    with np.load(run_dir / "tables.npz") as data:
        tables = {k: data[k] for k in data.files}
    written.append(value_map(scenario, tables, run_dir / "value_map.png"))
    return written
