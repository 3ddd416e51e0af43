"""What a run produces, whichever loop ran it (in-process, batched, the node graph): the episodes'
results, the summary, the run folder's files and the progress bar.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from piano_sim.world import Scenario

from .options import RunConfig
from .tables import save_tables

METRIC_FIELDS = ["phase", "copy", "episode", "steps", "collisions", "reached", "path_length", "wall_time_s",
                 "steps_per_s"]


@dataclass
class EpisodeResult:
    phase: str
    episode: int
    steps: int
    collisions: int
    reached: bool
    path_length: float
    wall_time_s: float
    path: np.ndarray | None = None  # (steps + 1, 3) poses, when kept
    actions: np.ndarray | None = None  # (steps,) joint actions, when kept
    copy: int = 0  # which copy of the world (piano train --envs)

    def row(self) -> dict[str, Any]:
        sps = self.steps / self.wall_time_s if self.wall_time_s > 0 else 0.0
        return {"phase": self.phase, "copy": self.copy, "episode": self.episode, "steps": self.steps,
                "collisions": self.collisions, "reached": int(self.reached),
                "path_length": round(self.path_length, 6), "wall_time_s": round(self.wall_time_s, 6),
                "steps_per_s": round(sps, 1)}


def summarise(results: list[EpisodeResult], wall_time: float, total_steps: int) -> dict[str, Any]:
    train = [r for r in results if r.phase == "train"]
    evals = [r for r in results if r.phase == "eval"]
    first = next((r.episode for r in train if r.reached), None)
    last = train[-100:]
    return {
        "episodes": len(train),
        "first_success_episode": first,
        "successes": sum(r.reached for r in train),
        "successes_last_100": sum(r.reached for r in last),
        "mean_steps_last_100": float(np.mean([r.steps for r in last])) if last else None,
        "collisions_per_episode_last_100": float(np.mean([r.collisions for r in last])) if last else None,
        "eval_episodes": len(evals),
        "eval_reached": sum(r.reached for r in evals),
        "eval_steps": [r.steps for r in evals],
        "eval_path_length": [round(r.path_length, 3) for r in evals],
        "wall_time_s": round(wall_time, 3),
        "total_steps": total_steps,
        "steps_per_s": round(total_steps / wall_time, 1) if wall_time > 0 else None,
    }


def write_outputs(out: Path, scenario: Scenario, config: RunConfig, q_tables: list[np.ndarray],
                  training_tables: dict[str, np.ndarray], results: list[EpisodeResult],
                  summary: dict[str, Any], trace_rows: list[tuple] | None,
                  intermediate_tables: dict[str, np.ndarray] | None = None) -> None:
    """A run's files: metrics.csv, tables.npz, paths.npz (and trace.csv), then summary.json, last and
    whole (written aside and renamed): a run folder with a summary is complete (experiments resume by it)."""
    with open(out / "metrics.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=METRIC_FIELDS)
        writer.writeheader()
        for r in results:
            writer.writerow(r.row())
    save_tables(out / "tables.npz", q_tables, training_tables,
                {"scenario": scenario.name, "seed": config.seed, "training_agent": config.training_agent,
                 "intermediate_agent": config.intermediate_agent, "config": config.to_dict()},
                intermediate_tables)
    kept = {f"{r.phase}_{r.episode}": r.path for r in results if r.path is not None}
    kept.update({f"{r.phase}_{r.episode}_actions": r.actions for r in results if r.actions is not None})
    np.savez_compressed(out / "paths.npz", **kept)
    if trace_rows is not None:
        with open(out / "trace.csv", "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["copy", "episode", "step", "x", "y", "theta", "joint_action"])
            writer.writerows(trace_rows)
    partial = out / "summary.json.partial"
    partial.write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
    partial.replace(out / "summary.json")


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def progress_bar(total: int, enabled: bool, name: str):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=f"train {name}", unit="ep", dynamic_ncols=True)


def advance(bar, result: EpisodeResult, successes: int, total_steps: int, started: float) -> None:
    if bar is None:
        return
    elapsed = max(1e-9, time.perf_counter() - started)
    bar.set_postfix(ep=result.episode, steps=result.steps, ok=successes, sps=f"{total_steps / elapsed:.0f}",
                    refresh=False)
    bar.update(1)
