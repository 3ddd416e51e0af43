"""Faults of a graph run (docs/faults.md): nodes that die, nodes run from outside, resuming a run.

- A corner learner that dies does not stop the run: the intermediate agent waits `proposal_timeout`
  for its proposal once, then decides every observation without it (its bit 0, its Q rows all
  zeros) until it proposes again; the other corners need nothing from it (they learn on the
  command). The bringup says so in one line and, with --respawn, starts it again from its last
  checkpoint (nodes/corner{i}_q.checkpoint.npy), copied first to nodes/corner{i}_q.respawn{n}.npy,
  the table it resumes from.
- The simulator, the training agent or the intermediate agent dying stops the run: the others
  get SIGINT and save their tables; `interrupted.json` in the run folder says who died and how many
  training episodes every copy had completed, and `piano run --resume DIR` continues from them.
- `--external NODE`: that node is not started; the bringup waits for an outside process that speaks
  the contract (docs/interfaces.md, "Driving a real robot").
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from piano_contract import names

from .launcher import Launcher, LaunchError

# --external values -> node names of the plan
EXTERNAL_NODES = {"sim": names.SIM_NODE, **{f"corner{i}": names.corner_node(i) for i in range(4)},
                  "training": names.TRAINING_NODE, "intermediate": names.INTERMEDIATE_NODE}
CORNERS = {names.corner_node(i): i for i in range(4)}
VITAL = (names.SIM_NODE, names.TRAINING_NODE, names.INTERMEDIATE_NODE)
INTERRUPTED = "interrupted.json"


class FaultError(ValueError):
    """A user's fault option that cannot be used (--external, --resume): one line."""


def external_node(value: str | None) -> str | None:
    if value is None:
        return None
    if value not in EXTERNAL_NODES:
        raise FaultError(f"--external: unknown node {value!r} (choose from {', '.join(EXTERNAL_NODES)})")
    return EXTERNAL_NODES[value]


def checkpoint_path(tables_out: str | Path) -> Path:
    """Where a corner with this tables_out saves its periodic checkpoints."""
    path = Path(tables_out)
    return path.with_name(path.stem + ".checkpoint.npy")


class Supervisor:
    """Watches the launched nodes: a dead corner is reported (and respawned), any other death raises."""

    def __init__(self, launch: Launcher, *, respawn: bool, announce: Callable[[str], None] | None):
        self.launch = launch
        self.respawn = respawn
        self.announce = announce or (lambda message: None)
        self.events: list[dict] = []
        self.dead: set[str] = set()  # corners gone for good (no respawn)
        self.respawns: dict[str, int] = {}

    def check(self) -> None:
        while True:
            death = self.launch.poll()
            if death is None:
                return
            if death.name not in CORNERS:
                raise LaunchError(death.message())
            event = {"node": death.name, "returncode": death.returncode}
            if self.respawn:
                n = self.respawns[death.name] = self.respawns.get(death.name, 0) + 1
                spec = next(c.spec for c in self.launch.children if c.spec.name == death.name)
                start = self._resume_table(spec, n)
                self.launch.respawn(death.name, {"tables_in": str(start) if start else
                                                 spec.parameters.get("tables_in", "")})
                how = f"from its checkpoint {start}" if start else "from its first table (no checkpoint yet)"
                self.announce(f"{death.message()}; respawned {death.name} {how}")
                event.update(respawned=n, tables_in=str(start) if start else None)
            else:
                self.launch.detach(death.name)
                self.dead.add(death.name)
                self.announce(f"{death.message()}; the run goes on without it (the intermediate agent "
                              "decides without it: its bit 0, its Q-values all zeros)")
            self.events.append(event)

    @staticmethod
    def _resume_table(spec, n: int) -> Path | None:
        checkpoint = checkpoint_path(spec.parameters["tables_out"])
        if not checkpoint.exists():
            return None
        copy = checkpoint.with_name(checkpoint.name.replace(".checkpoint.npy", f".respawn{n}.npy"))
        shutil.copyfile(checkpoint, copy)
        return copy


def fallback_corner_table(tables_out: Path, tables_in: str) -> np.ndarray | None:
    """A corner that saved nothing at the end: its last checkpoint, else the table it started from."""
    for path in (checkpoint_path(tables_out), Path(tables_in) if tables_in else None):
        if path is not None and path.exists():
            try:
                return np.load(path, allow_pickle=False)
            except (OSError, ValueError, EOFError):
                continue
    return None


def episodes_complete(results, copies: int) -> int:
    """The training episodes every copy has completed (a copy's episodes end in order)."""
    done = [0] * max(1, copies)
    for result in results:
        if result.phase == "train" and 0 <= result.copy < len(done):
            done[result.copy] += 1
    return min(done)


def write_interrupted(out: Path, message: str, episodes_done: int, config, results=None) -> Path:
    """interrupted.json: the error, the training episodes complete on every copy (from `results`,
    the run's EpisodeResults, when given; else `episodes_done`), the episodes finished in all, the
    run's configuration."""
    path = Path(out) / INTERRUPTED
    finished = episodes_done
    if results is not None:
        episodes_done, finished = episodes_complete(results, config.envs), len(results)
    record = {"error": message, "episodes_done": episodes_done, "episodes_finished": finished,
              "envs": config.envs, "config": config.to_dict()}
    path.write_text(json.dumps(record, indent=2) + "\n")
    return path


def resume_tables(run_dir: str | Path, into: Path, scenario_name: str) -> tuple[Path, str, int, list[str]]:
    """The tables an interrupted run's nodes saved, as one tables.npz in `into`.

    -> (tables path, init_parts "all" or "corners", training episodes complete on every copy, notes).
    A corner without a saved table resumes from its checkpoint, else from initial values; without the
    training agent's tables only the corners are resumed.
    """
    from piano_training.tables import save_tables

    run = Path(run_dir)
    nodes = run / "nodes"
    if not run.is_dir():
        raise FaultError(f"--resume: {run}: no such run folder")
    record_path = run / INTERRUPTED
    episodes_done = 0
    if record_path.exists():
        try:
            episodes_done = int(json.loads(record_path.read_text())["episodes_done"])
        except (ValueError, KeyError, TypeError) as exc:
            raise FaultError(f"--resume: {record_path}: unreadable ({type(exc).__name__})") from None
    elif (run / "summary.json").exists():
        try:
            summary = json.loads((run / "summary.json").read_text())
            episodes_done = int(summary["episodes"]) // max(1, int(summary.get("envs") or 1))  # per copy
        except (ValueError, KeyError, TypeError) as exc:
            raise FaultError(f"--resume: {run / 'summary.json'}: unreadable ({type(exc).__name__})") from None
    else:
        raise FaultError(f"--resume: {run}: neither {INTERRUPTED} nor summary.json (not a run folder)")
    notes = []
    q_tables = []
    for i in range(4):
        out = nodes / f"corner{i}_q.npy"
        table = None
        for path in (out, checkpoint_path(out)):
            if path.exists():
                try:
                    table = np.load(path, allow_pickle=False)
                    break
                except (OSError, ValueError, EOFError) as exc:
                    raise FaultError(f"--resume: {path}: not a readable .npy ({exc})") from None
        if table is None:
            from learning_agents.params import LearnerParams
            from learning_agents.qlearning import CornerLearner

            table = CornerLearner(i, LearnerParams()).q.copy()
            notes.append(f"corner{i} had saved nothing: it starts from initial values")
        q_tables.append(np.asarray(table, dtype=np.float64))
    training: dict[str, np.ndarray] = {}
    parts = "corners"
    training_path = nodes / "training_tables.npz"
    if training_path.exists():
        try:
            with np.load(training_path, allow_pickle=False) as data:
                training = {k: np.array(data[k]) for k in data.files}
            parts = "all"
        except (OSError, ValueError, EOFError) as exc:
            raise FaultError(f"--resume: {training_path}: not a readable .npz ({exc})") from None
    else:
        notes.append("the training agent had saved nothing: it starts from initial values")
    intermediate: dict[str, np.ndarray] = {}
    intermediate_path = nodes / "intermediate_tables.npz"
    if intermediate_path.exists():
        try:
            with np.load(intermediate_path, allow_pickle=False) as data:
                intermediate = {k: np.array(data[k]) for k in data.files}
        except (OSError, ValueError, EOFError) as exc:
            raise FaultError(f"--resume: {intermediate_path}: not a readable .npz ({exc})") from None
    into.mkdir(parents=True, exist_ok=True)
    path = save_tables(into / "resume_tables.npz", q_tables, training,
                       {"scenario": scenario_name, "resumed_from": str(run),
                        "episodes_before": episodes_done}, intermediate)
    return path, parts, episodes_done, notes


def gone_tables(plan, gone: set[str]) -> dict[Path, object]:
    """Stand-ins for the tables that nodes in `gone` (dead corners, the external node) cannot save.

    -> {the path the node would have saved: its table}: a corner's last checkpoint, else the table it
    started from, else initial values; an external training agent: no tables (empty)."""
    out: dict[Path, object] = {}
    for name in gone:
        if name in CORNERS:
            i = CORNERS[name]
            tables_out = plan.corner_tables[i]
            init = tables_out.with_name(f"init_corner{i}_q.npy")
            table = fallback_corner_table(tables_out, str(init) if init.exists() else "")
            if table is None:
                from learning_agents.params import LearnerParams
                from learning_agents.qlearning import CornerLearner

                table = CornerLearner(i, LearnerParams()).q.copy()
            out[tables_out] = table
        elif name == names.TRAINING_NODE:
            out[plan.training_tables] = {}
        elif name == names.INTERMEDIATE_NODE:
            out[plan.intermediate_tables] = {}
    return out
