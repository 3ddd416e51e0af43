"""`piano baseline-rl WORLD --algo ppo|dqn`: a deep-RL baseline (stable-baselines3) on piano/PianoMover-v0.

  piano baseline-rl WORLD [--algo ppo|dqn] [--seed N] [--steps N] [--reward dense|sparse] [--envs N]
                          [--max-steps N] [--ompl-length L] [--threads N] [--output DIR]
  python -m piano_gym.baseline_rl WORLD ...      (the same, without the piano command)

Trains SB3's PPO or DQN for --steps env steps (all copies together) through piano_gym's environment:
the simulator core of `piano train`, the 26-value observation, a Discrete(256) joint push (docs/gym.md).
The copies (--envs) are one PianoMoverVectorEnv in this process, behind an SB3 VecEnv adapter
(piano_gym.sb3_vec). Then one frozen, deterministic evaluation episode from the start. Writes to
--output (default runs/baseline_rl/<world>-<algo>-s<seed>):

- metrics.csv: one row per training episode that ended (phase "train") and the evaluation (phase
  "eval"): EPISODE_FIELDS (length, collisions, reached, the centre's path length, the final distance
  to the goal, the return, the env steps when it ended, the wall time);
- summary.json: success rate in training, first success, the evaluation (reached, path, path / OMPL),
  the same for one episode of the frozen policy sampling its actions, wall time, steps/s, the reward,
  the hyperparameters and the library versions;
- model.zip: the trained model (SB3's save; `PPO.load` / `DQN.load`);
- learning_curve.png: success per episode with its moving average, and the distance left to the goal.

A long run keeps a checkpoint every --checkpoint-every env steps in --output/checkpoint/ (the model, DQN's
replay buffer, the episodes so far), at the start of a rollout (after the learner's update on the last
one). Run the same command again after an interruption and it resumes from there: the model, its step
count and schedules, the episodes already recorded; the episodes in progress then start again from the
start, so a resumed run is not the same run as an uninterrupted one (summary.json lists the env steps
it resumed at). The checkpoint is removed once the run's outputs are written.

The arguments are parsed and checked (world loaded) before stable_baselines3 or torch is imported: a
bad input is one line and exit status 2 without the extra installed. Needs the deep-RL extra
(requirements-rl.txt) to train.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import platform
import shutil
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

EXIT_USAGE = 2
PROG = "piano baseline-rl"
ALGOS = ("ppo", "dqn")
REWARDS = ("dense", "sparse")
EPISODE_FIELDS = ("episode", "copy", "steps", "collisions", "reached", "path_length", "final_distance",
                  "return", "env_steps", "wall_time_s")
CSV_FIELDS = ("phase", *EPISODE_FIELDS)

# OMPL's shortest centre path per shipped world: RRTConnect then RRT* for 20 s, seed 0, as cached by
# `piano experiment short_routes` (runs/full/short_routes/baseline/<world>.json) and listed in
# docs/RESULTS.md, "Short routes at the paper's full budget". The OMPL baseline itself lives in the
# bringup package (being moved), which this package does not import: pass --ompl-length for other worlds
# or another plan.
OMPL_LENGTHS = {"open": 206.2, "room": 358.4, "mouse": 699.3, "pteranodon": 655.9, "rooms": 1201.6}
OMPL_SOURCE = "docs/RESULTS.md, Short routes at the paper's full budget (OMPL RRT*, 20 s, seed 0)"

# Hyperparameters: SB3's defaults except where stated (the budget here is small, so PPO's rollouts and
# epochs are shortened, and DQN's buffer is no larger than the budget).
PPO_STEPS_PER_COPY = 256   # rollout: 256 x --envs steps (2,048 with 8 copies, SB3's default rollout size)
PPO_BATCH = 256            # SB3 default 64: fewer, larger minibatches cost less per sample on one core
PPO_EPOCHS = 4             # SB3 default 10
PPO_ENT_COEF = 0.01        # SB3 default 0.0: keeps the 256-way policy exploring
DQN_LEARNING_STARTS = 1000  # SB3 default 100
DQN_EXPLORATION = 0.2      # fraction of the budget over which epsilon falls from 1 to 0.05 (SB3 default 0.1)
DQN_TRAIN_FREQ = 4         # SB3 default: a training round every 4 steps of the (vector) env


class BaselineError(Exception):
    """A user error: one line, exit status 2."""


@dataclass(frozen=True)
class Settings:
    world: str
    algo: str
    seed: int
    steps: int
    reward: str
    envs: int
    max_steps: int
    ompl_length: float | None
    threads: int
    output: Path
    checkpoint_every: int = 0  # env steps; 0 = none


# -- arguments ---------------------------------------------------------------------------------

def _whole(minimum: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value
    return parse


def _length(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a length, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a positive length, got {text}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("world", help="a shipped world (open, room, mouse, pteranodon, rooms) or a "
                                      "scenario YAML")
    parser.add_argument("--algo", choices=ALGOS, default="ppo",
                        help="stable-baselines3 learner (default ppo)")
    parser.add_argument("--seed", type=_whole(0), default=0, help="the learner's seed (default 0)")
    parser.add_argument("--steps", type=_whole(1), default=100_000,
                        help="env-step budget, all copies together (default 100000; PPO rounds it up "
                             "to whole rollouts)")
    parser.add_argument("--reward", choices=REWARDS, default="dense",
                        help="dense (sparse plus progress toward the goal) or sparse (the paper's); "
                             "default dense")
    parser.add_argument("--envs", type=_whole(1), default=None,
                        help="copies of the world stepped together (default 8 for ppo, 1 for dqn; dqn takes "
                             "as many gradient steps a round, one per 4 env steps)")
    parser.add_argument("--max-steps", type=_whole(1), default=5000,
                        help="steps before an episode is truncated (default 5000, the paper's)")
    parser.add_argument("--ompl-length", type=_length, default=None,
                        help="OMPL's path length for path / OMPL (default: the shipped world's, "
                             "from docs/RESULTS.md)")
    parser.add_argument("--threads", type=_whole(1), default=1, help="torch threads (default 1)")
    parser.add_argument("--output", "-o", type=Path, default=None,
                        help="output folder (default runs/baseline_rl/<world>-<algo>-s<seed>)")
    parser.add_argument("--checkpoint-every", type=_whole(0), default=500_000,
                        help="env steps between checkpoints in OUTPUT/checkpoint, from which the same "
                             "command resumes an interrupted run (default 500000; 0: none)")


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Register `baseline-rl` on a parent parser's subcommands (the piano command's)."""
    parser = sub.add_parser("baseline-rl", help="train a deep-RL baseline (stable-baselines3 PPO or DQN) "
                                                "through the Gymnasium environment")
    add_arguments(parser)
    parser.set_defaults(func=cmd_baseline_rl)


def settings_from(args: argparse.Namespace) -> Settings:
    """Check the arguments and load the world; BaselineError with one line for a bad one. No torch."""
    from piano_sim.world import WorldError, load

    try:
        scenario = load(args.world)
    except WorldError as exc:
        raise BaselineError(str(exc)) from None
    name = world_name(args.world, scenario)
    envs = args.envs if args.envs is not None else (8 if args.algo == "ppo" else 1)
    ompl = args.ompl_length if args.ompl_length is not None else OMPL_LENGTHS.get(name)
    output = args.output if args.output is not None else \
        Path("runs/baseline_rl") / f"{name}-{args.algo}-s{args.seed}"
    if output.exists() and not output.is_dir():
        raise BaselineError(f"--output: {output} exists and is not a folder")
    return Settings(str(args.world), args.algo, args.seed, args.steps, args.reward, envs, args.max_steps,
                    ompl, args.threads, output, args.checkpoint_every)


def world_name(world: str, scenario: Any) -> str:
    from piano_sim.world import SHIPPED_WORLDS

    return world if world in SHIPPED_WORLDS else (getattr(scenario, "name", None) or Path(world).stem)


def cmd_baseline_rl(args: argparse.Namespace) -> int:
    try:
        settings = settings_from(args)
        require_extra()
        summary = train(settings)
    except BaselineError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    ev = summary["evaluation"]
    ratio = f", {ev['path_over_ompl']:.2f}x OMPL" if ev["path_over_ompl"] is not None else ""
    first = summary["first_success_episode"]
    print(f"{summary['world']} {settings.algo} seed {settings.seed} ({settings.reward} reward): "
          f"{summary['env_steps']} env steps in {summary['wall_time_s']:.0f} s "
          f"({summary['steps_per_s']:.0f}/s), "
          f"{summary['train_successes']}/{summary['train_episodes']} training episodes reached the goal "
          f"(first {'never' if first is None else first}); frozen evaluation "
          f"{'reached the goal' if ev['reached'] else 'did not reach the goal'} in {ev['steps']} steps, "
          f"path {ev['path_length']:.1f}{ratio}; sampling its actions "
          f"{'reached' if summary['evaluation_sampled']['reached'] else 'did not reach'} it")
    print(f"wrote {settings.output}/metrics.csv, summary.json, learning_curve.png")
    return 0


def require_extra() -> None:
    try:
        import stable_baselines3  # noqa: F401
        import torch  # noqa: F401
    except ModuleNotFoundError as exc:
        raise BaselineError(f"{exc.name} is not installed: the deep-RL extra, "
                            f".venv/bin/pip install -r requirements-rl.txt") from None


# -- training ----------------------------------------------------------------------------------

def hyperparameters(settings: Settings) -> dict[str, Any]:
    if settings.algo == "ppo":
        return {"policy": "MlpPolicy", "n_steps": PPO_STEPS_PER_COPY, "batch_size": PPO_BATCH,
                "n_epochs": PPO_EPOCHS, "ent_coef": PPO_ENT_COEF, "gamma": 0.99, "learning_rate": 3e-4}
    return {"policy": "MlpPolicy", "buffer_size": min(1_000_000, settings.steps),
            "learning_starts": min(DQN_LEARNING_STARTS, max(1, settings.steps // 10)),
            "exploration_fraction": DQN_EXPLORATION, "gamma": 0.99, "learning_rate": 1e-4,
            "train_freq": DQN_TRAIN_FREQ, "batch_size": 32, "target_update_interval": 10_000,
            # SB3 counts train_freq in steps of the vector env: with N copies a round comes every 4N env
            # steps, so N gradient steps keep SB3's single-env ratio (one per 4 env steps); the target
            # update, learning_starts and epsilon are counted in env steps by SB3 itself
            "gradient_steps": settings.envs}


def train(settings: Settings) -> dict[str, Any]:
    """Train, evaluate, write metrics.csv, summary.json and learning_curve.png; return the summary."""
    import gymnasium
    import numpy as np
    import stable_baselines3
    import torch
    from stable_baselines3 import DQN, PPO

    from .env import PianoMoverEnv
    from .sb3_vec import PianoVecEnv

    torch.set_num_threads(settings.threads)
    options = {"reward": settings.reward, "max_episode_steps": settings.max_steps}
    try:
        settings.output.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BaselineError(f"--output: cannot create {settings.output}: {exc.strerror or exc}") from None
    vec = PianoVecEnv(settings.world, settings.envs, **options)
    params = hyperparameters(settings)
    kwargs = {k: v for k, v in params.items() if k != "policy"}
    learner = PPO if settings.algo == "ppo" else DQN
    checkpoint = Checkpoint(settings)
    progress = checkpoint.load()
    if progress is None:
        model = learner(params["policy"], vec, seed=settings.seed, device="cpu", verbose=0, **kwargs)
        resumed, spent = [], 0.0
    else:
        model = checkpoint.load_model(learner, vec)
        vec.episodes, vec.env_steps = progress["episodes"], int(model.num_timesteps)
        resumed = [*progress["resumed_at_env_steps"], int(model.num_timesteps)]
        spent = float(progress["wall_time_s"])
        print(f"{PROG}: resuming {settings.output} from its checkpoint at {model.num_timesteps} env steps",
              file=sys.stderr)
    vec.start_time = start = time.perf_counter() - spent
    callback = checkpoint.callback(vec, resumed, start) if settings.checkpoint_every else None
    model.learn(total_timesteps=settings.steps - int(model.num_timesteps), callback=callback,
                reset_num_timesteps=progress is None)
    wall = time.perf_counter() - start
    env_steps = int(model.num_timesteps)

    env = PianoMoverEnv(settings.world, **options)
    evaluation = evaluate(model, env, settings.seed, settings.ompl_length)
    sampled = evaluate(model, env, settings.seed, settings.ompl_length, deterministic=False)
    model.save(settings.output / "model.zip")
    episodes = vec.episodes
    write_metrics(settings.output / "metrics.csv", episodes, {**evaluation["row"], "env_steps": env_steps})
    successes = [e["episode"] for e in episodes if e["reached"]]
    first = successes[0] if successes else None
    scenario_name = world_name(settings.world, vec.venv.scenario)
    summary = {
        "world": scenario_name, "algo": settings.algo, "seed": settings.seed, "reward": settings.reward,
        "reward_meaning": REWARD_MEANING[settings.reward],
        "steps_budget": settings.steps, "env_steps": env_steps, "envs": settings.envs,
        "gradient_updates": int(model._n_updates),  # SB3's train/n_updates (a resumed run counts on)
        "max_episode_steps": settings.max_steps,
        "train_episodes": len(episodes), "train_successes": len(successes),
        "train_success_rate": len(successes) / len(episodes) if episodes else None,
        "unfinished_episodes": int((vec.venv.stats[:, 0] > 0).sum()),  # cut by the budget, not counted
        "first_success_episode": first,
        "first_success_env_steps": episodes[first]["env_steps"] if first is not None else None,
        "best_final_distance": min((e["final_distance"] for e in episodes), default=None),
        "start_distance": float(vec.venv.encoder.start_distance),
        "evaluation": {k: v for k, v in evaluation.items() if k != "row"},
        # the same frozen policy acting as it trained: PPO samples its distribution, DQN is epsilon-greedy
        # at its final epsilon (SB3's predict(deterministic=False)); one episode, not in metrics.csv
        "evaluation_sampled": {k: v for k, v in sampled.items() if k != "row"},
        "ompl_length": settings.ompl_length,
        "ompl_source": None if settings.ompl_length is None else
        OMPL_SOURCE if settings.ompl_length == OMPL_LENGTHS.get(scenario_name) else "--ompl-length",
        "wall_time_s": round(wall, 3), "steps_per_s": round(env_steps / wall, 1) if wall > 0 else None,
        "hyperparameters": params, "threads": settings.threads,
        "versions": {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__,
                     "gymnasium": gymnasium.__version__, "numpy": np.__version__,
                     "python": platform.python_version()},
        "machine": {"cpus": _cpus(), "platform": platform.machine()},
        "settings": {**asdict(settings), "output": str(settings.output)},
        "resumed_at_env_steps": resumed,
    }
    (settings.output / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    draw_curve(settings.output / "learning_curve.png", episodes, summary)
    checkpoint.remove()
    return summary


class Checkpoint:
    """A run's checkpoint folder, OUTPUT/checkpoint: model.zip, replay_buffer.pkl (DQN) and progress.json
    (what the run is, its episodes so far, its wall time, the env steps it resumed at before)."""

    IDENTITY = ("world", "algo", "seed", "steps", "reward", "envs", "max_steps")

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.folder = settings.output / "checkpoint"
        self.partial = settings.output / "checkpoint.partial"  # a new checkpoint being written
        self.progress = self.folder / "progress.json"

    def identity(self) -> dict[str, Any]:
        return {key: getattr(self.settings, key) for key in self.IDENTITY}

    def load(self) -> dict[str, Any] | None:
        """The checkpoint's progress, None when there is none; BaselineError for one of another run. A new
        checkpoint whose last file was written (progress.json) while the old one was already gone, an
        interruption between the two moves of save(), is the checkpoint."""
        if not self.progress.exists() and (self.partial / "progress.json").exists():
            shutil.rmtree(self.folder, ignore_errors=True)
            self.partial.rename(self.folder)
        if not self.progress.exists():
            return None
        try:
            progress = json.loads(self.progress.read_text())
            run = progress["run"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise BaselineError(f"{self.progress}: not a checkpoint of this command ({exc}); remove "
                                f"{self.folder} to start afresh") from None
        for key, value in self.identity().items():
            if run.get(key) != value:
                raise BaselineError(f"{self.progress}: the checkpoint is of {key} = {run.get(key)!r}, this "
                                    f"run has {value!r}; remove {self.folder} to start afresh")
        return progress

    def load_model(self, learner: Any, vec: Any) -> Any:
        model = learner.load(self.folder / "model.zip", env=vec, device="cpu")
        buffer = self.folder / "replay_buffer.pkl"
        if buffer.exists():
            model.load_replay_buffer(buffer)
        return model

    def save(self, model: Any, vec: Any, resumed: list[int], start: float) -> None:
        """Written beside, progress.json last, then moved into place: an interruption leaves the last whole
        checkpoint (load() takes the new one if it was whole and the old one gone)."""
        partial = self.partial
        shutil.rmtree(partial, ignore_errors=True)
        partial.mkdir(parents=True)
        model.save(partial / "model.zip")
        if hasattr(model, "save_replay_buffer"):
            model.save_replay_buffer(partial / "replay_buffer.pkl")
        progress = {"run": self.identity(), "env_steps": int(model.num_timesteps), "episodes": vec.episodes,
                    "wall_time_s": time.perf_counter() - start, "resumed_at_env_steps": resumed}
        written = partial / "progress.json.tmp"
        written.write_text(json.dumps(progress) + "\n")
        written.replace(partial / "progress.json")  # the partial checkpoint is whole once this is there
        shutil.rmtree(self.folder, ignore_errors=True)
        partial.rename(self.folder)

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
        shutil.rmtree(self.partial, ignore_errors=True)

    def callback(self, vec: Any, resumed: list[int], start: float) -> Any:
        """An SB3 callback that saves at the first rollout start every checkpoint_every env steps."""
        from stable_baselines3.common.callbacks import BaseCallback

        checkpoint, every = self, self.settings.checkpoint_every

        class SaveCheckpoint(BaseCallback):
            def _init_callback(self) -> None:
                self.next = (self.model.num_timesteps // every + 1) * every

            def _on_rollout_start(self) -> None:
                if self.model.num_timesteps >= self.next:
                    checkpoint.save(self.model, vec, resumed, start)
                    self.next = (self.model.num_timesteps // every + 1) * every

            def _on_step(self) -> bool:
                return True

        return SaveCheckpoint()


REWARD_MEANING = {
    "sparse": "+1 on reaching the goal, -1/max_episode_steps on a collision, 0 otherwise (the paper's)",
    "dense": "sparse plus the step's progress toward the goal centre, (d_before - d_after) / d_start "
             "(straight-line distance; potential-based shaping)",
}


def evaluate(model: Any, env: Any, seed: int, ompl_length: float | None, deterministic: bool = True
             ) -> dict[str, Any]:
    """One frozen episode from the start: the deterministic (greedy) action every step, or with
    deterministic=False the action SB3's predict samples (PPO's distribution, DQN's epsilon-greedy)."""
    import torch

    start = time.perf_counter()
    obs, info = env.reset(seed=seed)
    total, done, terminated = 0.0, False, False
    policy = model.policy
    policy.set_training_mode(False)
    while not done:
        if deterministic:
            # model.predict(obs, deterministic=True) without its per-call checks and copies (same action)
            with torch.no_grad():
                action = int(policy._predict(torch.as_tensor(obs[None]), deterministic=True)[0])
        else:
            action = int(model.predict(obs, deterministic=False)[0])
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        done = terminated or truncated
    wall = time.perf_counter() - start
    x, y, _ = env.pose
    distance = float(env.encoder.distance(x, y))
    reached = bool(terminated)
    ratio = info["path_length"] / ompl_length if reached and ompl_length else None
    row = {"episode": 0, "copy": 0, "steps": info["steps"], "collisions": info["collisions"],
           "reached": int(reached), "path_length": info["path_length"], "final_distance": distance,
           "return": total, "wall_time_s": wall}
    return {"reached": reached, "steps": info["steps"], "collisions": info["collisions"],
            "path_length": info["path_length"], "final_distance": distance, "return": total,
            "path_over_ompl": ratio, "wall_time_s": round(wall, 3), "row": row}


def write_metrics(path: Path, episodes: list[dict[str, Any]], evaluation: dict[str, Any]) -> None:
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_FIELDS)
        for phase, row in [*(("train", e) for e in episodes), ("eval", evaluation)]:
            writer.writerow([phase, *(_cell(row[k]) for k in EPISODE_FIELDS)])


def _cell(value: Any) -> Any:
    return f"{value:.6f}" if isinstance(value, float) else value


def moving_average(values: Any, window: int) -> Any:
    import numpy as np

    values = np.asarray(values, dtype=float)
    if len(values) == 0:
        return values
    cumulative = np.concatenate([[0.0], np.cumsum(values)])
    lo = np.maximum(np.arange(1, len(values) + 1) - window, 0)
    return (cumulative[1:] - cumulative[lo]) / (np.arange(1, len(values) + 1) - lo)


def draw_curve(path: Path, episodes: list[dict[str, Any]], summary: dict[str, Any]) -> None:
    """Success per episode (dots) with its moving average; the distance left to the goal at each end."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 4.5), dpi=90, sharex=True)
    x = np.array([e["env_steps"] for e in episodes], dtype=float)
    reached = np.array([e["reached"] for e in episodes], dtype=float)
    window = max(1, min(20, len(episodes) // 5))
    top.plot(x, reached, "o", ms=3, color="tab:blue", alpha=0.5, label="reached (per episode)")
    top.plot(x, moving_average(reached, window), color="tab:blue", label=f"moving average ({window})")
    top.set_ylim(-0.05, 1.05)
    top.set_ylabel("success")
    top.legend(loc="center right", fontsize=7, framealpha=0.6)
    fraction = np.array([e["final_distance"] for e in episodes]) / summary["start_distance"]
    bottom.plot(x, fraction, ".", ms=3, color="tab:orange", alpha=0.6)
    bottom.plot(x, moving_average(fraction, window), color="tab:orange")
    bottom.set_ylabel("distance left / start")
    bottom.set_xlabel("env steps (all copies)")
    ev = summary["evaluation"]
    top.set_title(f"{summary['world']} {summary['algo'].upper()} seed {summary['seed']}, "
                  f"{summary['reward']} reward: "
                  f"{summary['train_successes']}/{summary['train_episodes']} reached; eval "
                  f"{'reached' if ev['reached'] else 'not reached'}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _cpus() -> int | None:
    import os

    return os.cpu_count()


# -- main --------------------------------------------------------------------------------------

class _Parser(argparse.ArgumentParser):
    """Usage errors as one line, exit status 2 (as the piano command's parser)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"{self.prog}: {message}", file=sys.stderr)
        sys.exit(EXIT_USAGE)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Train a stable-baselines3 baseline (PPO or DQN) on a piano "
                                            "mover world and evaluate it frozen.")
    add_arguments(parser)
    parser.set_defaults(func=cmd_baseline_rl)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
