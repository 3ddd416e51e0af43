"""piano experiment on Ray, in a network namespace whose only interface is loopback (Ray
advertises the machine's interface address otherwise, even when told 127.0.0.1).

- a cluster of two nodes (`ray start --head` plus a second `ray start --address`), the experiment
  joins it with --address: the table, both nodes on 127.0.0.1, and resume (a rerun after a job's
  summary is lost keeps the other job and runs that one again);
- the local default (a Ray started by the experiment): a job that raises (one line naming it, exit
  status 2, the other job's folder kept), Ctrl-C (the finished job's folder kept, exit 130).

Each scenario is one bash script run under `unshare --net --pid --fork --mount-proc --kill-child`:
the namespace's processes (Ray's included) all end with it, whatever happens, and `ray stop` (on
exit) sees only them. Needs root, unshare and `. scripts/setup.sh` (skipped with the reason).
"""

from __future__ import annotations

import csv
import json
import os
import secrets
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

from piano_bringup import launcher

TINY = """name: tiny
description: The paper's agents on open, two seeds, two short episodes each.
defaults: {{seeds: [0, 1], episodes: 2, max_steps: 300, eval_every: 1, pictures: false}}
baseline: {{planner: rrtconnect, time_budget: 2}}
runs:
{runs}
"""
NS = ["unshare", "--net", "--pid", "--fork", "--mount-proc", "--kill-child"]


def _piano() -> Path | None:
    try:
        return Path(launcher.executable_path("piano_bringup", "piano"))
    except Exception:  # noqa: BLE001 - not installed: the tests are skipped
        return None


def _why_not() -> str | None:
    if os.geteuid() != 0:
        return "needs root for unshare --net"
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "needs unshare and ip"
    if shutil.which("ray") is None:
        return "the ray command is missing: . scripts/setup.sh"
    if _piano() is None or not _piano().exists():
        return "piano not installed: . scripts/setup.sh"
    probe = subprocess.run([*NS, "ip", "link", "set", "lo", "up"], capture_output=True, text=True)
    if probe.returncode != 0:
        return f"unshare does not work here: {probe.stderr.strip()}"
    return None


pytestmark = pytest.mark.skipif(_why_not() is not None, reason=str(_why_not()))


@pytest.fixture
def ray_tmp():
    """Ray's temp folder: short (its socket paths must fit 107 bytes), removed afterwards."""
    path = Path(tempfile.mkdtemp(prefix="pray"))
    yield path
    shutil.rmtree(path, ignore_errors=True)


def _in_netns(script: str, cwd: Path, temp: Path, timeout: float) -> subprocess.CompletedProcess:
    """Run a bash script in a fresh loopback-only namespace; a random token of this run for Ray."""
    env = {**os.environ, "PIANO": str(_piano()), "RAY_TMP": str(temp),
           "RAY_AUTH_TOKEN": secrets.token_hex(32), "RAY_USAGE_STATS_ENABLED": "0"}
    head = "set -eu\nip link set lo up\ntrap 'ray stop --force >/dev/null 2>&1 || true' EXIT\n"
    return subprocess.run([*NS, "bash", "-c", head + script], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)


def _logs(folder: Path) -> dict[str, str]:
    """What the script's commands wrote, for the assertion messages."""
    return {p.name: p.read_text()[-3000:] for p in sorted(folder.iterdir())
            if p.suffix in (".txt", ".err", ".rc", ".log", ".json")}


def _write_config(path: Path, runs: list[str]) -> Path:
    path.write_text(TINY.format(runs="\n".join(f"  - {r}" for r in runs)))
    return path


def _table(out: Path) -> list[dict[str, str]]:
    with open(out / "results.csv", newline="") as f:
        return list(csv.DictReader(f))


def _check_table(out: Path, runs: list[str]) -> None:
    table = _table(out)
    assert [r["run"] for r in table] == runs
    for row in table:
        assert row["seeds"] == "2" and row["episodes"] == "2" and row["max_steps"] == "300"
        assert float(row["ompl_length"]) > 0
        assert float(row["steps_per_s_median"]) > 0
        assert float(row["train_successes_median"]) >= 0
        reached, seeds = row["eval_reached"].split("/")
        assert 0 <= int(reached) <= int(seeds) == 2
    assert "| run | world |" in (out / "results.md").read_text()
    assert (out / "pictures" / "open_curves.png").stat().st_size > 0


def test_experiment_on_a_two_node_cluster(tmp_path, ray_tmp):
    config = _write_config(tmp_path / "tiny.yaml", ["{name: paper, world: open}"])
    out = tmp_path / "out"
    script = f"""
ray start --head --port=6379 --num-cpus=1 --temp-dir="$RAY_TMP" --include-dashboard=false >head.log 2>&1
ray start --address=127.0.0.1:6379 --num-cpus=1 --temp-dir="$RAY_TMP" >worker.log 2>&1
python -c 'import json, ray
ray.init(address="127.0.0.1:6379", logging_level="warning")
print(json.dumps([[n["NodeManagerAddress"], n["Alive"]] for n in ray.nodes()]))' >nodes.json
"$PIANO" experiment {config} --address 127.0.0.1:6379 -o {out} >run1.txt 2>run1.err
rm {out}/paper/seed1/summary.json   # as if the experiment had been stopped before paper/seed1 ended
"$PIANO" experiment {config} --address 127.0.0.1:6379 -o {out} >run2.txt 2>run2.err
"""
    result = _in_netns(script, tmp_path, ray_tmp, timeout=240)
    logs = _logs(tmp_path)
    assert result.returncode == 0, (result.stderr, logs)
    nodes = json.loads((tmp_path / "nodes.json").read_text())
    assert len(nodes) == 2 and all(alive for _, alive in nodes), nodes
    assert {address for address, _ in nodes} == {"127.0.0.1"}, nodes
    run1 = (tmp_path / "run1.txt").read_text()
    assert "2 node(s) [127.0.0.1, 127.0.0.1], 2 CPUs" in run1, run1
    assert "paper/seed0: first success" in run1 and "paper/seed1: first success" in run1
    run2 = (tmp_path / "run2.txt").read_text()
    assert "paper/seed0: done earlier" in run2 and "paper/seed1: first success" in run2, run2
    _check_table(out, ["paper"])


def test_local_ray_failing_job_and_interrupt(tmp_path, ray_tmp):
    bad = _write_config(tmp_path / "bad.yaml", ["{name: fine, world: open, seeds: [0]}",
                                                "{name: broken, world: open, seeds: [0], episodes: two}"])
    slow = _write_config(tmp_path / "slow.yaml", ["{name: quick, world: open, seeds: [0], episodes: 1}",
                                                  "{name: long, world: open, seeds: [0], episodes: 400, "
                                                  "max_steps: 5000}"])
    out_bad, out_slow = tmp_path / "bad", tmp_path / "slow"
    script = f"""
export RAY_TMPDIR="$RAY_TMP"
set +e
"$PIANO" experiment {bad} --jobs 2 -o {out_bad} >bad.txt 2>bad.err
echo $? >bad.rc
set -m   # job control: the background experiment takes SIGINT like a terminal's Ctrl-C
"$PIANO" experiment {slow} --jobs 2 -o {out_slow} >slow.txt 2>slow.err &
pid=$!
for _ in $(seq 600); do [ -f {out_slow}/quick/seed0/summary.json ] && break; sleep 0.2; done
sleep 1
kill -INT $pid
wait $pid
echo $? >slow.rc
"""
    result = _in_netns(script, tmp_path, ray_tmp, timeout=240)
    logs = _logs(tmp_path)
    assert result.returncode == 0, (result.stderr, logs)
    # a local Ray of --jobs CPUs, on loopback
    assert "ray (local): 1 node(s) [127.0.0.1], 2 CPUs" in (tmp_path / "bad.txt").read_text(), logs
    # a job that raises: one line naming it, exit status 2, the other job done and kept, no table
    assert (tmp_path / "bad.rc").read_text().strip() == "2", logs
    errors = [line for line in (tmp_path / "bad.err").read_text().splitlines()
              if line.startswith("piano experiment:")]
    assert len(errors) == 1 and "broken/seed0" in errors[0] and "TypeError" in errors[0], logs
    assert "broken/seed0: failed: TypeError" in (tmp_path / "bad.txt").read_text()
    assert (out_bad / "fine" / "seed0" / "summary.json").exists()
    assert not (out_bad / "results.csv").exists()
    # Ctrl-C: exit 130, the finished job's folder kept, the long one not finished
    assert (tmp_path / "slow.rc").read_text().strip() == "130", logs
    assert "interrupted" in (tmp_path / "slow.err").read_text()
    assert (out_slow / "quick" / "seed0" / "summary.json").exists()
    assert not (out_slow / "long" / "seed0" / "summary.json").exists()
