"""The deep-RL baselines: `piano baseline-rl` / `python -m piano_gym.baseline_rl`.

Always run: bad input is one line with exit status 2, checked before stable_baselines3 or torch is
imported (so also without the deep-RL extra: a subprocess with both imports blocked); the vector env's
immediate per-copy reset the SB3 adapter uses. With the extra (requirements-rl.txt) present: the SB3
VecEnv adapter's autoreset and episode records, and tiny PPO and DQN runs on `open` that train and
write metrics.csv (training episodes and the frozen evaluation row), summary.json and the learning
curve. Without the extra those tests skip with the reason.
"""

import argparse
import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from piano_gym import PianoMoverVectorEnv, baseline_grid
from piano_gym.baseline_rl import (
    CSV_FIELDS,
    EPISODE_FIELDS,
    OMPL_LENGTHS,
    _Parser,
    add_commands,
    hyperparameters,
    main,
    settings_from,
)

EXTRA = "the deep-RL extra is not installed (.venv/bin/pip install -r requirements-rl.txt)"


def _sb3():
    return pytest.importorskip("stable_baselines3", reason=EXTRA)


@pytest.mark.parametrize("argv, message", [
    (["nowhere"], "nowhere: no such scenario file, and not a shipped world"),
    (["open", "--algo", "a2c"], "argument --algo: invalid choice: 'a2c'"),
    (["open", "--steps", "-5"], "argument --steps: must be at least 1, got -5"),
    (["open", "--steps", "many"], "argument --steps: expected a whole number, got 'many'"),
    (["open", "--envs", "0"], "argument --envs: must be at least 1, got 0"),
    (["open", "--reward", "shaped"], "argument --reward: invalid choice: 'shaped'"),
    (["open", "--ompl-length", "-1"], "argument --ompl-length: must be a positive length, got -1"),
])
def test_bad_input_is_one_line_exit_2(argv, message, capsys):
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse's errors
        status = exc.code
    err = capsys.readouterr().err
    assert status == 2
    assert err.count("\n") == 1 and err.startswith("piano baseline-rl: ") and message in err


def test_output_that_is_a_file_is_refused(tmp_path, capsys):
    target = tmp_path / "file"
    target.write_text("")
    assert main(["open", "-o", str(target)]) == 2
    err = capsys.readouterr().err
    assert err == f"piano baseline-rl: --output: {target} exists and is not a folder\n"


def test_bad_input_needs_no_extra(tmp_path):
    """Parsing and validation import neither stable_baselines3 nor torch: blocked, still exit 2."""
    script = ("import sys\n"
              "sys.modules['stable_baselines3'] = None\nsys.modules['torch'] = None\n"
              "from piano_gym.baseline_rl import main\n"
              "sys.exit(main(sys.argv[1:]))\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    for argv, needle in [(["nowhere"], "not a shipped world"), (["open", "--steps", "-1"], "at least 1"),
                         (["open", "--algo", "sac"], "invalid choice")]:
        result = subprocess.run([sys.executable, "-c", script, *argv], capture_output=True, text=True,
                                env=env, cwd=tmp_path, timeout=120, check=False)
        assert result.returncode == 2, result.stderr
        assert result.stderr.count("\n") == 1 and needle in result.stderr
    # a good input without the extra: one line naming the missing library and the command, exit 2
    result = subprocess.run([sys.executable, "-c", script, "open", "--steps", "10"], capture_output=True,
                            text=True, env=env, cwd=tmp_path, timeout=120, check=False)
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "pip install -r requirements-rl.txt" in result.stderr
    assert not (tmp_path / "runs").exists()


def test_registers_on_a_parent_parser():
    parser = argparse.ArgumentParser(prog="piano")
    add_commands(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["baseline-rl", "room", "--algo", "dqn", "--seed", "2", "--steps", "100"])
    assert (args.command, args.world, args.algo, args.seed, args.steps, args.reward) == \
        ("baseline-rl", "room", "dqn", 2, 100, "dense")
    assert callable(args.func)


def test_ompl_table_matches_results_md():
    text = (Path(__file__).resolve().parents[1] / "docs" / "RESULTS.md").read_text()
    for world, length in OMPL_LENGTHS.items():
        assert f"| {world}-planner | {world} |" in text and f"| {length} |" in text


def test_reset_copies_resets_only_the_masked_copies():
    vec = PianoMoverVectorEnv("room", 3, max_episode_steps=50)
    start, _ = vec.reset(seed=0)
    for _ in range(5):
        obs, *_ = vec.step(np.array([0, 0, 0]))  # all four corners push the same way: the object moves
    assert not np.array_equal(obs, start)
    again = vec.reset_copies(np.array([False, True, False]))
    assert np.array_equal(again[1], start[1]) and np.array_equal(again[[0, 2]], obs[[0, 2]])
    assert vec.stats[1].tolist() == [0, 0, 0] and vec.stats[0, 0] == 5
    with pytest.raises(ValueError, match="mask must have shape"):
        vec.reset_copies(np.array([True]))


def test_sb3_adapter_resets_ended_copies_at_once():
    _sb3()
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv

    from piano_gym.sb3_vec import PianoVecEnv

    vec = PianoVecEnv("open", 2, max_episode_steps=3)
    assert isinstance(vec, VecEnv) and vec.num_envs == 2 and vec.get_attr("render_mode") == [None, None]
    start = vec.reset()
    for k in range(3):
        obs, rewards, dones, infos = vec.step(np.array([0, 5]))
        assert rewards.shape == (2,) and dones.tolist() == [k == 2] * 2
    assert np.array_equal(obs, start)  # reset in the same step
    for c in range(2):
        assert infos[c]["TimeLimit.truncated"] is True and infos[c]["episode"]["l"] == 3
    assert not np.array_equal(infos[0]["terminal_observation"], start[0])  # the final pose, not the start
    assert [e["copy"] for e in vec.episodes] == [0, 1] and [e["episode"] for e in vec.episodes] == [0, 1]
    assert set(vec.episodes[0]) == set(EPISODE_FIELDS) and vec.episodes[0]["env_steps"] == 6
    obs, _, dones, _ = vec.step(np.array([0, 0]))  # an ordinary step from the start
    assert not dones.any() and vec.venv.stats[:, 0].tolist() == [1, 1]


def _read(folder: Path):
    with (folder / "metrics.csv").open() as handle:
        reader = csv.DictReader(handle)
        rows = list(reader)
    return tuple(reader.fieldnames), rows, json.loads((folder / "summary.json").read_text())


def _settings(*argv: str):
    parser = _Parser(prog="baseline_rl")
    add_commands(parser.add_subparsers(dest="command"))
    return settings_from(parser.parse_args(["baseline-rl", *argv]))


def test_dqn_keeps_one_gradient_step_per_four_env_steps_at_any_copies():
    """SB3 counts train_freq in steps of the vector env: N copies need N gradient steps a round."""
    for envs in (1, 2, 8):
        params = hyperparameters(_settings("room", "--algo", "dqn", "--envs", str(envs)))
        assert params["train_freq"] == 4 and params["gradient_steps"] == envs
    assert _settings("room", "--algo", "dqn").envs == 1 and _settings("room").envs == 8  # the defaults


def test_grid_passes_the_copies_and_keeps_only_runs_that_match(tmp_path, monkeypatch):
    def summary(folder: Path, **fields) -> None:
        folder.mkdir(parents=True)
        (folder / "summary.json").write_text(json.dumps({"steps_budget": 1000, "reward": "dense", **fields}))

    summary(tmp_path / "open-dqn-s0", envs=8)  # finished with these copies: kept
    summary(tmp_path / "room-dqn-s0", envs=1)  # finished with other copies: run again
    assert baseline_grid.done(tmp_path / "open-dqn-s0", 1000, "dense", 8)
    assert not baseline_grid.done(tmp_path / "room-dqn-s0", 1000, "dense", 8)
    assert baseline_grid.done(tmp_path / "room-dqn-s0", 1000, "dense")  # copies not asked: any
    assert not baseline_grid.done(tmp_path / "open-dqn-s0", 2000, "dense", 8)
    commands = []

    def run(command, check):
        commands.append(command)
        return subprocess.CompletedProcess(command, 0)

    monkeypatch.setattr(baseline_grid.subprocess, "run", run)
    args = argparse.Namespace(seeds=[0], worlds=["open", "room"], algos=["dqn"], steps=1000, reward="dense",
                              envs=8, root=tmp_path)
    assert baseline_grid.run_grid(args) == 0
    assert len(commands) == 1 and commands[0][commands[0].index("-m") + 2] == "room"
    assert commands[0][-2:] == ["--envs", "8"] and "room-dqn-s0" in commands[0][commands[0].index("-o") + 1]
    commands.clear()
    assert baseline_grid.run_grid(argparse.Namespace(**{**vars(args), "envs": None})) == 0
    assert commands == []  # both finished, copies not asked


@pytest.mark.parametrize("algo, envs", [("ppo", 2), ("dqn", 1), ("dqn", 2)])
def test_tiny_run_trains_and_writes_its_outputs(algo, envs, tmp_path, capsys):
    _sb3()
    out = tmp_path / f"open-{algo}"
    status = main(["open", "--algo", algo, "--envs", str(envs), "--steps", "1024", "--max-steps", "200",
                   "--seed", "1", "-o", str(out)])
    stdout = capsys.readouterr().out
    assert status == 0 and "open " + algo + " seed 1 (dense reward)" in stdout
    fields, rows, summary = _read(out)
    assert fields == CSV_FIELDS
    train = [r for r in rows if r["phase"] == "train"]
    evaluation = [r for r in rows if r["phase"] == "eval"]
    assert len(evaluation) == 1 and rows[-1] is evaluation[0]
    assert len(train) == 1024 // 200 // envs * envs  # every copy's ended 200-step episodes, no more
    assert all(int(r["steps"]) == 200 and r["reached"] == "0" for r in train)  # open's goal is far
    assert [int(r["episode"]) for r in train] == list(range(len(train)))
    assert sorted({int(r["copy"]) for r in train}) == list(range(envs))
    ev = evaluation[0]
    assert 1 <= int(ev["steps"]) <= 200 and int(ev["env_steps"]) == summary["env_steps"] >= 1024
    assert float(ev["final_distance"]) == pytest.approx(summary["evaluation"]["final_distance"], abs=1e-5)
    # the summary: training, the frozen evaluation against OMPL, speed, reward, versions
    assert (summary["world"], summary["algo"], summary["seed"]) == ("open", algo, 1)
    assert summary["reward"] == "dense"
    assert summary["train_episodes"] == len(train) and summary["train_successes"] == 0
    assert summary["train_success_rate"] == 0.0 and summary["first_success_episode"] is None
    assert set(summary["evaluation"]) >= {"reached", "steps", "path_length", "path_over_ompl",
                                          "final_distance"}
    assert summary["evaluation"]["reached"] is False and summary["evaluation"]["path_over_ompl"] is None
    assert summary["ompl_length"] == OMPL_LENGTHS["open"] and "RESULTS.md" in summary["ompl_source"]
    assert summary["wall_time_s"] > 0 and summary["steps_per_s"] > 0
    assert summary["envs"] == envs and summary["max_episode_steps"] == 200
    assert "progress" in summary["reward_meaning"]
    assert set(summary["versions"]) >= {"stable_baselines3", "torch", "gymnasium"}
    assert summary["hyperparameters"]["policy"] == "MlpPolicy"
    if algo == "dqn":  # one gradient step per 4 env steps after learning_starts, with any copies
        learned = summary["env_steps"] - summary["hyperparameters"]["learning_starts"]
        assert abs(summary["gradient_updates"] - learned / 4) <= envs
    assert set(summary["evaluation_sampled"]) == set(summary["evaluation"])
    assert (out / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "model.zip").stat().st_size > 0


def test_the_piano_command_hands_baseline_rl_its_arguments(capsys):
    from piano_bringup.cli import build_parser, main

    assert main(["baseline-rl", "nowhere", "--algo", "ppo"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("piano baseline-rl: nowhere:") and len(err.splitlines()) == 1
    assert "baseline-rl" in build_parser().format_help()


def test_an_interrupted_run_resumes_from_its_checkpoint(tmp_path, capsys, monkeypatch):
    """Killed right after its first checkpoint, the same command resumes there: the episodes recorded
    before are kept, the step count goes on to the budget, the summary says where it resumed, and the
    checkpoint is gone once the outputs are written. A new checkpoint left whole beside a removed old one (an
    interruption inside save) is the one resumed from. A checkpoint of another run is refused."""
    _sb3()
    from piano_gym import baseline_rl

    out = tmp_path / "open-ppo"
    argv = ["open", "--algo", "ppo", "--envs", "2", "--steps", "2048", "--max-steps", "100", "--seed", "3",
            "--checkpoint-every", "600", "-o", str(out)]
    save = baseline_rl.Checkpoint.save

    def save_then_die(self, *args):
        save(self, *args)
        raise KeyboardInterrupt

    monkeypatch.setattr(baseline_rl.Checkpoint, "save", save_then_die)
    assert main(argv) == 130
    progress = json.loads((out / "checkpoint" / "progress.json").read_text())
    assert progress["env_steps"] == 1024  # the first rollout start past 600 (rollouts of 2 x 256)
    assert len(progress["episodes"]) == 1024 // 100 // 2 * 2 and not (out / "summary.json").exists()
    monkeypatch.setattr(baseline_rl.Checkpoint, "save", save)
    other = [*argv]
    other[other.index("--seed") + 1] = "4"
    assert main(other) == 2
    assert "the checkpoint is of seed = 3, this run has 4" in capsys.readouterr().err
    # interrupted between save()'s two moves: the old checkpoint removed, the new one whole beside it
    (out / "checkpoint").rename(out / "checkpoint.partial")
    assert main(argv) == 0
    assert f"resuming {out} from its checkpoint at 1024 env steps" in capsys.readouterr().err
    assert not (out / "checkpoint.partial").exists()
    fields, rows, summary = _read(out)
    train = [r for r in rows if r["phase"] == "train"]
    kept = [{k: str(v) if not isinstance(v, float) else f"{v:.6f}" for k, v in e.items()}
            for e in progress["episodes"]]
    assert [{k: r[k] for k in EPISODE_FIELDS} for r in train[:len(kept)]] == kept
    assert [int(r["episode"]) for r in train] == list(range(len(train))) and len(train) > len(kept)
    assert summary["resumed_at_env_steps"] == [1024] and summary["env_steps"] == 2048
    assert not (out / "checkpoint").exists() and (out / "model.zip").exists()


def test_kept_grid_redraws_the_same_table_and_figure(tmp_path, capsys):
    """--keep copies summary.json and a gzipped metrics.csv per run; the grid's table and figure come
    again from the kept folder alone, and keeping twice writes the same bytes."""
    root, kept = tmp_path / "runs", tmp_path / "kept"
    for world, algo, seed, reached in [("open", "dqn", 2, "1"), ("room", "ppo", 0, "0")]:
        folder = baseline_grid.run_folder(root, world, algo, seed)
        folder.mkdir(parents=True)
        (folder / "summary.json").write_text(json.dumps({
            "seed": seed, "reward": "dense", "env_steps": 3000, "steps_budget": 3000, "train_episodes": 2,
            "train_successes": int(reached), "first_success_episode": 1 if reached == "1" else None,
            "best_final_distance": 30.0, "start_distance": 120.0, "wall_time_s": 5.0, "steps_per_s": 600.0,
            "evaluation": {"reached": False, "path_over_ompl": None, "final_distance": 60.0}}))
        with (folder / "metrics.csv").open("w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(["phase", "episode", "env_steps", "final_distance", "reached"])
            writer.writerows([["train", 0, 1000, 90.0, "0"], ["train", 1, 2000, 30.0, reached],
                              ["eval", 0, 3000, 60.0, "0"]])
    argv = ["--worlds", "open", "room", "--seeds", "0", "2", "--table-only"]
    assert baseline_grid.main(argv + ["--root", str(root), "--keep", str(kept)]) == 0
    assert sorted(p.name for p in kept.iterdir()) == ["open-dqn-s2", "room-ppo-s0"]
    assert not (kept / "open-dqn-s2" / "metrics.csv").exists()
    packed = (kept / "open-dqn-s2" / "metrics.csv.gz").read_bytes()
    assert baseline_grid.main(argv + ["--root", str(root), "--keep", str(kept)]) == 0
    assert (kept / "open-dqn-s2" / "metrics.csv.gz").read_bytes() == packed
    assert baseline_grid.main(argv + ["--root", str(kept)]) == 0
    assert (kept / "results.md").read_text() == (root / "results.md").read_text()
    assert "| open | dqn | dense | 1 | 3,000 | 1/2 (50%) | 1 (1-1) |" in (kept / "results.md").read_text()
    assert (kept / "curves.png").stat().st_size > 0
    rows = baseline_grid.training_rows(kept / "open-dqn-s2")
    assert [r["reached"] for r in rows] == ["0", "1"]  # the training rows, not the evaluation's
    capsys.readouterr()
