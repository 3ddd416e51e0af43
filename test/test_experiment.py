"""piano experiment: the smoke config end to end, the frozen greedy evaluations leave training
alone, and the robustness pair (route-given training agent, tabu intermediate agent) on `open`.
These run on the process pool engine (no Ray); the Ray engine is test_experiment_ray.py's, inside
a loopback-only network namespace."""

from __future__ import annotations

import csv
import time
from pathlib import Path

import pytest

from piano_training.experiment import TABLE_COLUMNS, load_config, plan_world, run_experiment, run_job

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "bringup" / "experiments"


def test_smoke_config_end_to_end(tmp_path):
    from PIL import Image

    config = load_config(CONFIGS / "smoke.yaml")
    started = time.perf_counter()
    rows = run_experiment(config, tmp_path, jobs=2, engine="pool", log=lambda line: None)
    assert time.perf_counter() - started < 60
    with open(tmp_path / "results.csv", newline="") as f:
        reader = csv.DictReader(f)
        assert reader.fieldnames == TABLE_COLUMNS
        table = list(reader)
    assert [r["run"] for r in table] == ["paper", "planner-tabu", "route"] == [r["run"] for r in rows]
    assert all(r["seeds"] == "1" and r["ompl_length"] != "-" for r in table)
    md = (tmp_path / "results.md").read_text()
    assert "| run | world |" in md and "OMPL" in md
    for png, size in [(tmp_path / "pictures" / "open_curves.png", (880, 770)),
                      (tmp_path / "route" / "seed0" / "trajectory.png", (770, 770))]:
        with Image.open(png) as image:
            image.verify()
        with Image.open(png) as image:
            assert image.format == "PNG" and image.size == size
            assert len(set(image.convert("L").tobytes())) > 10  # not a blank canvas
    # run again: every job is found done and kept
    lines = []
    run_experiment(config, tmp_path, jobs=1, engine="pool", log=lines.append)
    assert sum("done earlier" in line for line in lines) == 3


def test_frozen_evaluations_leave_training_unchanged(tmp_path):
    base = {"name": "x", "world": "open", "seed": 3, "episodes": 4, "max_steps": 800, "eval_episodes": 1,
            "training_agent": "paper", "intermediate_agent": "tabu", "literal": False, "init": None,
            "pictures": False}
    with_evals = run_job({**base, "eval_every": 1, "output": str(tmp_path / "a")})
    without = run_job({**base, "eval_every": 0, "output": str(tmp_path / "b")})
    rows_a = [r[:6] for r in csv.reader(open(tmp_path / "a" / "metrics.csv"))]
    rows_b = [r[:6] for r in csv.reader(open(tmp_path / "b" / "metrics.csv"))]
    assert rows_a == rows_b
    assert len(with_evals["experiment"]["greedy"]) == 4 and len(without["experiment"]["greedy"]) == 1


@pytest.fixture(scope="module")
def open_route(tmp_path_factory):
    out = tmp_path_factory.mktemp("plan") / "open.json"
    return plan_world("open", "rrtconnect", 5.0, 0, str(out))


def test_route_training_agent_reaches_goal_on_open(tmp_path, open_route):
    assert open_route["solved"]
    # Every training episode reaches the goal; a frozen greedy run (corners no longer learning) can
    # still loop in the first few episodes (after 2-4 here), so the evaluation comes after 10.
    job = {"name": "route", "world": "open", "seed": 0, "episodes": 10, "max_steps": 5000, "eval_episodes": 1,
           "eval_every": 0, "training_agent": "route", "intermediate_agent": "paper", "literal": False,
           "init": None, "pictures": False, "route": open_route["path"], "ompl_length": open_route["length"],
           "output": str(tmp_path)}
    summary = run_job(job)
    assert summary["training_agent"] == "route"
    assert summary["successes"] == 10
    assert summary["eval_reached"] == 1


def test_tabu_intermediate_agent_reaches_goal_on_open(tmp_path):
    job = {"name": "tabu", "world": "open", "seed": 0, "episodes": 30, "max_steps": 5000, "eval_episodes": 1,
           "eval_every": 0, "training_agent": "paper", "intermediate_agent": "tabu", "literal": False,
           "init": None, "pictures": False, "output": str(tmp_path)}
    summary = run_job(job)
    assert summary["intermediate_agent"] == "tabu"
    assert summary["first_success_episode"] is not None
    assert summary["successes"] >= 1


def test_bad_configs_are_one_line_errors(tmp_path):
    from piano_training.experiment import ExperimentError

    bad = tmp_path / "bad.yaml"
    for text in ["runs: []\n", "runs:\n  - {name: a}\n", "runs:\n  - {name: a, world: open, colour: red}\n",
                 "runs:\n  - {name: a, world: open, init_from: b}\n",
                 "runs:\n  - {name: a, world: open, training_agent: magic}\n"]:
        bad.write_text(text)
        with pytest.raises(ExperimentError) as info:
            load_config(bad)
        assert "\n" not in str(info.value) and str(bad) in str(info.value)


def test_runs_filter_brings_init_from_along():
    config = load_config(CONFIGS / "paper.yaml", only=["rooms-exp3a"], episodes=3, seeds=[0])
    assert [r["name"] for r in config["runs"]] == ["room-pretrain", "rooms-exp3a"]
    assert all(r["episodes"] == 3 and r["seeds"] == [0] for r in config["runs"])
