"""`piano check` and `piano train` as a user meets them: in-process through cli.main(argv), and
through the installed executable with the environment of `. scripts/setup.sh`. A user error is
a non-zero exit with one line on stderr naming the option or file, never a traceback."""

import csv
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from piano_bringup import cli
from piano_training.results import METRIC_FIELDS

ROOT = Path(__file__).resolve().parents[1]
EXECUTABLE = "install/piano_bringup/lib/piano_bringup/piano"
TINY = ["--episodes", "1", "--max-steps", "5", "--no-progress"]


def run_main(argv: list[str], capsys) -> tuple[int, str, str]:
    """cli.main in this process; argparse's own errors leave through SystemExit, like the executable."""
    try:
        code = cli.main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    return code, out, err


def run_installed(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """The colcon-installed `piano`, in the environment `. scripts/setup.sh` exports (it builds if needed).

    Other work in the same tree may rebuild install/ at any time; setup.sh rebuilds under the lock
    .setup.lock, so the executable runs holding that lock, on a complete install.
    """
    script = f'. scripts/setup.sh >/dev/null 2>&1 && exec flock .setup.lock "$PIANO_ROOT/{EXECUTABLE}" "$@"'
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST", "COV_"))}
    return subprocess.run(["bash", "-c", script, "piano", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)


def lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


def bad_cases(tmp_path: Path) -> dict[str, tuple[list[str], str]]:
    """name -> (argv, what the one line must name)."""
    broken = tmp_path / "broken.yaml"
    broken.write_text("name: broken\nmap: [maps/open.yaml\nstart: {x: 1\n")
    missing = tmp_path / "no_such_scenario.yaml"
    missing_init = tmp_path / "no_such_tables.npz"
    out = ["-o", str(tmp_path / "out")]
    return {
        "episodes_negative": (["train", "open", "--episodes", "-1", "--no-progress", *out], "--episodes"),
        "max_steps_zero": (["train", "open", "--max-steps", "0", "--no-progress", *out], "--max-steps"),
        "episodes_not_a_number": (["train", "open", "--episodes", "abc", "--no-progress", *out],
                                  "--episodes"),
        "unknown_training_agent": (["train", "open", "--training-agent", "oracle", *TINY, *out],
                                   "--training-agent"),
        "missing_scenario": (["train", str(missing), *TINY, *out], str(missing)),
        "broken_yaml": (["train", str(broken), *TINY, *out], str(broken)),
        "missing_init": (["train", "open", "--init", str(missing_init), *TINY, *out], str(missing_init)),
        "unknown_world": (["check", "atlantis"], "atlantis"),
        "envs_zero": (["train", "open", "--envs", "0", *TINY, *out], "--envs"),
        "envs_too_many": (["train", "open", "--envs", "70000", *TINY, *out], "envs"),
    }


CASES = ["episodes_negative", "max_steps_zero", "episodes_not_a_number", "unknown_training_agent",
         "missing_scenario", "broken_yaml", "missing_init", "unknown_world", "envs_zero", "envs_too_many"]


def test_check_open(capsys):
    code, out, err = run_main(["check", "open"], capsys)
    assert code == 0, err
    assert "open" in out and "Traceback" not in out + err


@pytest.mark.parametrize("case", CASES)
def test_bad_arguments_exit_non_zero_naming_the_option(case, tmp_path, capsys):
    argv, named = bad_cases(tmp_path)[case]
    code, out, err = run_main(argv, capsys)
    assert code != 0
    assert "Traceback" not in out + err
    assert named in err
    assert not (tmp_path / "out" / "metrics.csv").exists()


@pytest.mark.parametrize("case", CASES)
def test_bad_arguments_one_line_on_stderr(case, tmp_path, capsys):
    argv, named = bad_cases(tmp_path)[case]
    code, _, err = run_main(argv, capsys)
    assert code == cli.EXIT_USAGE
    assert len(lines(err)) == 1, f"expected one line on stderr, got:\n{err}"
    assert lines(err)[0].startswith(f"piano {argv[0]}: ") and named in lines(err)[0]


def test_init_parts_all_from_another_world_suggests_corners(tmp_path, capsys):
    code, _, err = run_main(["train", "open", "--episodes", "1", "--eval-episodes", "0", "--max-steps", "20",
                             "--no-progress", "-o", str(tmp_path / "open")], capsys)
    assert code == 0, err
    tables = tmp_path / "open" / "tables.npz"
    code, _, err = run_main(["train", "room", "--init", str(tables), *TINY, "-o", str(tmp_path / "room")],
                            capsys)
    assert code == 2 and len(lines(err)) == 1
    assert str(tables) in err and "--init-parts corners" in err
    code, out, err = run_main(["train", "room", "--init", str(tables), "--init-parts", "corners", *TINY,
                               "-o", str(tmp_path / "room")], capsys)
    assert code == 0, err
    assert json.loads((tmp_path / "room" / "summary.json").read_text())["init_scenario"] == "open"


def test_tiny_training_writes_the_files(tmp_path, capsys):
    out_dir = tmp_path / "run"
    code, out, err = run_main(["train", "open", "--episodes", "2", "--max-steps", "200", "--no-progress",
                               "-o", str(out_dir)], capsys)
    assert code == 0, err
    assert "Traceback" not in err and str(out_dir) in out
    with open(out_dir / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == METRIC_FIELDS == ["phase", "copy", "episode", "steps", "collisions", "reached",
                                              "path_length", "wall_time_s", "steps_per_s"]
    assert [(r["phase"], r["episode"]) for r in rows] == [("train", "0"), ("train", "1"), ("eval", "2")]
    assert all(1 <= int(r["steps"]) <= 200 for r in rows)
    summary = json.loads((out_dir / "summary.json").read_text())
    for key in ("scenario", "seed", "episodes", "first_success_episode", "successes", "successes_last_100",
                "eval_episodes", "eval_reached", "eval_steps", "eval_path_length", "wall_time_s",
                "total_steps", "steps_per_s", "config"):
        assert key in summary, key
    assert summary["scenario"] == "open" and summary["episodes"] == 2 and summary["eval_episodes"] == 1
    assert summary["config"]["max_steps"] == 200
    assert summary["config"]["learner"]["penalty"] == pytest.approx(-1 / 200)  # r = -1 / (max steps)
    with np.load(out_dir / "tables.npz") as data:
        assert {"meta", "q0", "q1", "q2", "q3", "training_v"} <= set(data.files)
        meta = json.loads(str(data["meta"]))
    assert meta["format"] == "piano-tables" and meta["scenario"] == "open"


def test_training_a_batch_of_copies(tmp_path, capsys):
    """--envs 3: every copy trains its episodes into the same tables, copy 0 then evaluates."""
    out_dir = tmp_path / "batch"
    code, out, err = run_main(["train", "room", "--envs", "3", "--episodes", "2", "--max-steps", "100",
                               "--no-progress", "--no-pictures", "-o", str(out_dir)], capsys)
    assert code == 0, err
    with open(out_dir / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    trained = sorted((r["copy"], r["episode"]) for r in rows if r["phase"] == "train")
    assert trained == [(c, e) for c in "012" for e in "01"]
    assert [(r["copy"], r["episode"]) for r in rows if r["phase"] == "eval"] == [("0", "2")]
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["envs"] == 3 and summary["episodes"] == 6
    assert summary["total_steps"] == sum(int(r["steps"]) for r in rows)


def test_literal_switches_both_refinements_off(tmp_path, capsys):
    code, _, err = run_main(["train", "open", "--literal", *TINY, "-o", str(tmp_path)], capsys)
    assert code == 0, err
    config = json.loads((tmp_path / "summary.json").read_text())["config"]
    assert config["training"]["blocked_target_update"] is False
    assert config["intermediate"]["deadlock_rule"] is False


# -- the installed executable -------------------------------------------------------------------

def test_installed_check_open():
    result = run_installed("check", "open")
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stdout + result.stderr


def test_installed_missing_scenario(tmp_path):
    missing = tmp_path / "nowhere.yaml"
    result = run_installed("train", str(missing), *TINY, "-o", str(tmp_path / "out"))
    assert result.returncode == 2
    assert len(lines(result.stderr)) == 1 and str(missing) in result.stderr, result.stderr
    assert "Traceback" not in result.stderr


def test_installed_bad_option_one_line(tmp_path):
    result = run_installed("train", "open", "--episodes", "-1", "-o", str(tmp_path / "out"))
    assert result.returncode == 2
    assert "Traceback" not in result.stderr and "--episodes" in result.stderr
    assert len(lines(result.stderr)) == 1, result.stderr


def test_installed_tiny_training(tmp_path):
    result = run_installed("train", "open", "--episodes", "2", "--max-steps", "200", "--no-progress",
                           "-o", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert {"metrics.csv", "summary.json", "tables.npz"} <= {p.name for p in tmp_path.iterdir()}
