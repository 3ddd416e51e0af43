"""Reference trace of in-process training, to check that an optimisation changes no result.

    .venv/bin/python bench/reference_trace.py [--save FILE] [--check bench/reference_trace.json]

Runs `piano_training.trainer.train` with trace=True on `open` (20 episodes, max_steps 2000, seeds 0
and 1, training agents "paper" and "planner") and on `mouse` (3 episodes, max_steps 5000, paper),
and prints the sha256 of each run's trace.csv (every step's pose and joint action) and of every
array in its tables.npz. --save writes the hashes as JSON; --check compares with a saved file and
exits 1 on any difference.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for _pkg in [ROOT / "bringup", *sorted((ROOT / "src").iterdir())]:
    if (_pkg / "package.xml").exists() and str(_pkg) not in sys.path:
        sys.path.insert(0, str(_pkg))

import numpy as np  # noqa: E402

from piano_sim.world import load  # noqa: E402
from piano_training.trainer import RunConfig, train  # noqa: E402

CASES = [("open", 20, 2000, seed, agent) for agent in ("paper", "planner") for seed in (0, 1)] + [
    ("mouse", 3, 5000, 0, "paper")]


def run_case(world: str, episodes: int, max_steps: int, seed: int, agent: str) -> dict[str, str]:
    config = RunConfig(episodes=episodes, eval_episodes=1, max_steps=max_steps, seed=seed,
                       training_agent=agent)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        train(load(world), config, out, progress=False, trace=True)
        hashes = {"trace.csv": hashlib.sha256((out / "trace.csv").read_bytes()).hexdigest()}
        with np.load(out / "tables.npz") as tables:
            for name in sorted(tables.files):
                hashes[f"tables.npz:{name}"] = hashlib.sha256(tables[name].tobytes()).hexdigest()
    return hashes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--save", type=Path)
    parser.add_argument("--check", type=Path)
    args = parser.parse_args(argv)
    result = {}
    for case in CASES:
        key = "{}/episodes={}/max_steps={}/seed={}/{}".format(*case)
        result[key] = run_case(*case)
        print(key, result[key]["trace.csv"][:16], flush=True)
    if args.save:
        args.save.write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
    if args.check:
        expected = json.loads(args.check.read_text())
        bad = [f"{k}: {n}" for k in expected for n in expected[k]
               if result.get(k, {}).get(n) != expected[k][n]]
        if bad or set(expected) != set(result):
            print("DIFFERENT:\n  " + "\n  ".join(bad or ["cases differ"]))
            return 1
        print(f"identical: {len(result)} runs, trace.csv and every table")
    return 0


if __name__ == "__main__":
    sys.exit(main())
