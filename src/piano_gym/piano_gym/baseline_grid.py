"""The deep-RL baselines' grid: every (world, algo, seed) run of baseline_rl, one at a
time, then one results table and one combined learning-curve figure.

  python -m piano_gym.baseline_grid [--worlds open room mouse] [--algos ppo dqn] [--seeds 0 1 2]
                                    [--steps N] [--reward dense] [--envs N] [--root runs/baseline_rl]
                                    [--table-only] [--keep DIR]

Each run is `python -m piano_gym.baseline_rl WORLD --algo A --seed S --steps N --reward R [--envs N] -o
ROOT/<world>-<algo>-s<seed>` in a child process (the same command a reader reruns one with; without
--envs, baseline_rl's default copies per algo). A run whose summary.json already holds the same budget,
reward and copies is kept, so the grid resumes. Writes
ROOT/results.md (the table) and ROOT/curves.png (every run's moving averages). `--keep DIR` copies each
run's summary.json and metrics.csv (gzipped) to DIR/<world>-<algo>-s<seed>/, a few hundred kB a grid
that can be committed: `--root DIR --table-only` draws the table and the figure again from them.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import json
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

from .baseline_rl import ALGOS, REWARDS, _Parser, _whole, moving_average

COLUMNS = ("world", "algo", "reward", "seeds", "steps per seed", "training success rate", "first success",
           "eval reached", "eval path / OMPL", "sampled eval reached", "best distance left",
           "eval distance left", "wall s", "steps/s")


def run_folder(root: Path, world: str, algo: str, seed: int) -> Path:
    return root / f"{world}-{algo}-s{seed}"


def done(folder: Path, steps: int, reward: str, envs: int | None = None) -> bool:
    """Whether the run in `folder` is finished with this budget and reward (and copies, when given)."""
    try:
        summary = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return False
    return (summary.get("steps_budget") == steps and summary.get("reward") == reward
            and (envs is None or summary.get("envs") == envs))


def run_grid(args: argparse.Namespace) -> int:
    failed = []
    for seed in args.seeds:  # seed outermost: a grid cut short still has every (world, algo)
        for world in args.worlds:
            for algo in args.algos:
                folder = run_folder(args.root, world, algo, seed)
                if done(folder, args.steps, args.reward, args.envs):
                    print(f"{folder.name}: kept", flush=True)
                    continue
                command = [sys.executable, "-m", "piano_gym.baseline_rl", world, "--algo", algo, "--seed",
                           str(seed), "--steps", str(args.steps), "--reward", args.reward, "-o", str(folder)]
                if args.envs is not None:
                    command += ["--envs", str(args.envs)]
                result = subprocess.run(command, check=False)
                if result.returncode != 0:
                    failed.append(folder.name)
                    print(f"{folder.name}: failed (exit {result.returncode})", file=sys.stderr, flush=True)
    if failed:
        print(f"baseline grid: {len(failed)} runs failed: {' '.join(failed)}", file=sys.stderr)
        return 1
    return 0


def summaries(root: Path, worlds: list[str], algos: list[str], seeds: list[int]) -> dict[tuple, list[dict]]:
    found: dict[tuple, list[dict]] = {}
    for world in worlds:
        for algo in algos:
            for seed in seeds:
                path = run_folder(root, world, algo, seed) / "summary.json"
                if path.exists():
                    found.setdefault((world, algo), []).append(json.loads(path.read_text()))
    return found


def _median(values: list[float]) -> float | None:
    return statistics.median(values) if values else None


def table(found: dict[tuple, list[dict]]) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for (world, algo), runs in found.items():
        episodes = sum(r["train_episodes"] for r in runs)
        successes = sum(r["train_successes"] for r in runs)
        firsts = [r["first_success_episode"] for r in runs if r["first_success_episode"] is not None]
        first = "never" if not firsts else (
            f"{_median(firsts):g} ({min(firsts)}-{max(firsts)}"
            + (f", {len(runs) - len(firsts)} never)" if len(firsts) < len(runs) else ")"))
        reached = [r for r in runs if r["evaluation"]["reached"]]
        ratios = [r["evaluation"]["path_over_ompl"] for r in reached if r["evaluation"]["path_over_ompl"]]
        ratio = f"{_median(ratios):.2f}" if ratios else "-"
        with_sampled = [r["evaluation_sampled"] for r in runs if "evaluation_sampled" in r]
        sampled = f"{sum(e['reached'] for e in with_sampled)}/{len(with_sampled)}" if with_sampled else "-"
        sampled_ratios = [e["path_over_ompl"] for e in with_sampled if e["reached"] and e["path_over_ompl"]]
        if sampled_ratios:
            sampled += f" ({_median(sampled_ratios):.2f}x)"
        best = _median([r["best_final_distance"] / r["start_distance"] for r in runs
                        if r["best_final_distance"] is not None])
        left = _median([r["evaluation"]["final_distance"] / r["start_distance"] for r in runs])
        budgets = sorted({r["env_steps"] for r in runs})
        row = [world, algo, runs[0]["reward"], str(len(runs)), "/".join(f"{b:,}" for b in budgets),
               f"{successes}/{episodes}" + (f" ({successes / episodes:.0%})" if episodes else ""), first,
               f"{len(reached)}/{len(runs)}", ratio, sampled, "-" if best is None else f"{best:.2f}",
               f"{left:.2f}", f"{_median([r['wall_time_s'] for r in runs]):.0f}",
               f"{_median([r['steps_per_s'] for r in runs]):.0f}"]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def training_rows(folder: Path) -> list[dict[str, str]]:
    """The training episodes of a run's metrics.csv, or of the metrics.csv.gz that --keep writes."""
    plain = folder / "metrics.csv"
    with (plain.open() if plain.exists() else gzip.open(folder / "metrics.csv.gz", "rt")) as handle:
        return [row for row in csv.DictReader(handle) if row["phase"] == "train"]


def keep(root: Path, found: dict[tuple, list[dict]], dest: Path) -> list[Path]:
    """Copy every found run's summary.json and metrics.csv (gzipped) to dest/<run>/; the folders."""
    kept = []
    for (world, algo), runs in found.items():
        for summary in runs:
            source = run_folder(root, world, algo, summary["seed"])
            target = run_folder(dest, world, algo, summary["seed"])
            target.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(source / "summary.json", target / "summary.json")
            # mtime 0: the same metrics give the same bytes, so a kept grid rewritten changes nothing
            with (source / "metrics.csv").open("rb") as raw, \
                    gzip.GzipFile(target / "metrics.csv.gz", "wb", mtime=0) as packed:
                shutil.copyfileobj(raw, packed)
            kept.append(target)
    return kept


def figure(root: Path, found: dict[tuple, list[dict]], path: Path) -> None:
    """One panel per world: every run's moving average of the distance left at episode ends (lines) and
    its successes (markers at the top), against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    worlds = list(dict.fromkeys(world for world, _ in found))
    fig, axes = plt.subplots(len(worlds), 1, figsize=(7, 2.3 * len(worlds)), dpi=80, squeeze=False)
    colours = {"ppo": "tab:blue", "dqn": "tab:red"}
    for ax, world in zip(axes[:, 0], worlds, strict=True):
        for (w, algo), runs in found.items():
            if w != world:
                continue
            for k, summary in enumerate(runs):
                rows = training_rows(run_folder(root, world, algo, summary["seed"]))
                x = [float(r["env_steps"]) for r in rows]
                left = [float(r["final_distance"]) / summary["start_distance"] for r in rows]
                ax.plot(x, moving_average(left, 5), color=colours.get(algo, "k"), lw=1, alpha=0.8,
                        label=algo.upper() if k == 0 else None)
                hits = [xi for xi, r in zip(x, rows, strict=True) if r["reached"] == "1"]
                ax.plot(hits, [1.02] * len(hits), "v", color=colours.get(algo, "k"), ms=4)
        ax.set_title(f"{world}: distance left at episode end / start (moving average of 5), "
                     f"v = reached", fontsize=8)
        ax.set_ylim(0, 1.08)
        ax.legend(loc="lower left", fontsize=7)
    axes[-1, 0].set_xlabel("env steps")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


COMPARE_COLUMNS = ("agents", "world", "seeds", "episodes in budget", "training success rate",
                   "first success", "env steps to first success", "eval reached", "eval path / OMPL")
AGENTS = {"paper": "paper's agents", "planner": "planner + heading"}


def equal_budget(experiment: Path, worlds: list[str], steps: int, ompl: dict[str, float]) -> str:
    """The project's agents cut at the same env-step budget, from a `piano experiment short_routes`
    folder: the training episodes (copy 0) that ended within `steps` env steps, and the last frozen
    greedy evaluation (greedy.csv) made within them. Training is online, so the first `steps` steps
    of a longer run are what a run of that budget would have done."""
    lines = ["| " + " | ".join(COMPARE_COLUMNS) + " |", "|" + "---|" * len(COMPARE_COLUMNS)]
    for world in worlds:
        for run, name in AGENTS.items():
            seeds = sorted(experiment.glob(f"{world}-{run}/seed*"))
            if not seeds:
                continue
            counts, successes, firsts, first_steps, reached, ratios = [], 0, [], [], 0, []
            for folder in seeds:
                with (folder / "metrics.csv").open() as handle:
                    rows = [r for r in csv.DictReader(handle) if r["phase"] == "train" and r["copy"] == "0"]
                total, episodes, first = 0, 0, None
                for r in rows:
                    total += int(r["steps"])
                    if total > steps:
                        break
                    episodes += 1
                    if r["reached"] == "1":
                        successes += 1
                        if first is None:
                            first = int(r["episode"])
                            firsts.append(first)
                            first_steps.append(total)
                counts.append(episodes)
                with (folder / "greedy.csv").open() as handle:
                    evals = [g for g in csv.DictReader(handle) if int(g["after_episodes"]) <= episodes]
                if evals and evals[-1]["reached"] == "1":
                    reached += 1
                    if world in ompl:
                        ratios.append(float(evals[-1]["path_length"]) / ompl[world])
            total_episodes = sum(counts)
            first = "never" if not firsts else (
                f"{_median(firsts):g} ({min(firsts)}-{max(firsts)}"
                + (f", {len(seeds) - len(firsts)} never)" if len(firsts) < len(seeds) else ")"))
            lines.append("| " + " | ".join([
                name, world, str(len(seeds)), f"{_median(counts):g}",
                f"{successes}/{total_episodes} ({successes / total_episodes:.0%})", first,
                f"{_median(first_steps):,.0f}" if first_steps else "-", f"{reached}/{len(seeds)}",
                f"{_median(ratios):.2f}" if ratios else "-"]) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = _Parser(prog="python -m piano_gym.baseline_grid", description=__doc__.split("\n\n")[0])
    parser.add_argument("--worlds", nargs="+", default=["open", "room", "mouse"])
    parser.add_argument("--algos", nargs="+", choices=ALGOS, default=list(ALGOS))
    parser.add_argument("--seeds", nargs="+", type=_whole(0), default=[0, 1, 2])
    parser.add_argument("--steps", type=_whole(1), default=163_840)
    parser.add_argument("--reward", choices=REWARDS, default="dense")
    parser.add_argument("--envs", type=_whole(1), default=None,
                        help="copies per run (default: baseline_rl's, 8 for PPO and 1 for DQN)")
    parser.add_argument("--root", type=Path, default=Path("runs/baseline_rl"))
    parser.add_argument("--table-only", action="store_true", help="no training: table and figure only")
    parser.add_argument("--compare", type=Path, default=None,
                        help="a `piano experiment short_routes` folder: also tabulate its agents cut at "
                             "the same env-step budget (ROOT/equal_budget.md)")
    parser.add_argument("--keep", type=Path, default=None,
                        help="copy each run's summary.json and metrics.csv (gzipped) to KEEP/<run>/, "
                             "from which --root KEEP --table-only redraws the table and the figure")
    args = parser.parse_args(argv)
    status = 0 if args.table_only else run_grid(args)
    found = summaries(args.root, args.worlds, args.algos, args.seeds)
    if found:
        text = table(found)
        (args.root / "results.md").write_text(text)
        figure(args.root, found, args.root / "curves.png")
        print(text, end="")
        print(f"wrote {args.root}/results.md and {args.root}/curves.png")
        if args.keep is not None and args.keep.resolve() != args.root.resolve():
            kept = keep(args.root, found, args.keep)
            print(f"kept {len(kept)} runs' summary.json and metrics.csv.gz in {args.keep}")
    if args.compare is not None:
        from .baseline_rl import OMPL_LENGTHS

        text = equal_budget(args.compare, args.worlds, args.steps, OMPL_LENGTHS)
        args.root.mkdir(parents=True, exist_ok=True)
        (args.root / "equal_budget.md").write_text(text)
        print(text, end="")
    return status


if __name__ == "__main__":
    sys.exit(main())
