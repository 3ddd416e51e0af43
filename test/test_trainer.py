"""The in-process trainer: a short training on `open` reaches the goal, the same seed gives the
same files bit for bit (but for wall time), tables round-trip and bad tables files are refused
in one line naming the file, and `--init-parts corners` carries the corners to another world."""

import csv
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from piano_sim.world import load
from piano_training.results import METRIC_FIELDS
from piano_training.tables import FORMAT, VERSION, TablesError, load_tables, save_tables
from piano_training.trainer import InProcessRun, RunConfig, train

TIME_COLUMNS = {"wall_time_s", "steps_per_s"}
# Seed 0 on `open` reaches the goal in training episode 1 (948 steps) with this budget, in seconds.
SHORT = {"episodes": 3, "eval_episodes": 1, "max_steps": 2000}


@pytest.fixture(scope="module")
def open_world():
    return load("open")


@pytest.fixture(scope="module")
def runs(open_world, tmp_path_factory):
    """The same short training twice with seed 0 and once with seed 1."""
    out = {}
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        folder = tmp_path_factory.mktemp(f"run_{name}")
        summary = train(open_world, RunConfig(seed=seed, **SHORT), folder, progress=False)
        out[name] = (folder, summary)
    return out


def read_metrics(folder: Path) -> list[dict[str, str]]:
    with open(folder / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def timeless(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in row.items() if k not in TIME_COLUMNS} for row in rows]


def test_short_training_on_open_reaches_the_goal(runs):
    folder, summary = runs["a"]
    rows = read_metrics(folder)
    assert list(rows[0]) == METRIC_FIELDS
    train_rows = [r for r in rows if r["phase"] == "train"]
    eval_rows = [r for r in rows if r["phase"] == "eval"]
    assert len(train_rows) == SHORT["episodes"] and len(eval_rows) == SHORT["eval_episodes"]
    reached = [int(r["episode"]) for r in train_rows if r["reached"] == "1"]
    assert reached, "no training episode reached the goal"
    assert summary["first_success_episode"] == reached[0]
    assert summary["successes"] == len(reached)
    for r in train_rows:
        steps = int(r["steps"])
        assert 1 <= steps <= SHORT["max_steps"]
        if r["reached"] == "0":
            assert steps == SHORT["max_steps"]  # only the goal ends an episode early
        assert 0 <= int(r["collisions"]) <= steps
        assert 0 < float(r["path_length"]) <= 4.0 * steps + 1e-6
    assert summary["total_steps"] == sum(int(r["steps"]) for r in rows)
    written = json.loads((folder / "summary.json").read_text())
    assert written["first_success_episode"] == reached[0]
    assert written["successes"] == len(reached)
    assert written["episodes"] == SHORT["episodes"] and written["scenario"] == "open"
    assert written["eval_episodes"] == 1 and written["eval_reached"] == int(eval_rows[0]["reached"])
    assert written["config"]["max_steps"] == SHORT["max_steps"]


def test_same_seed_same_files(runs):
    (a, _), (b, _) = runs["a"], runs["b"]
    assert timeless(read_metrics(a)) == timeless(read_metrics(b))
    qa, ta, ma = load_tables(a / "tables.npz")
    qb, tb, mb = load_tables(b / "tables.npz")
    for x, y in zip(qa, qb, strict=True):
        assert np.array_equal(x, y)
    assert ta.keys() == tb.keys() == {"v"}
    assert np.array_equal(ta["v"], tb["v"])
    assert ma == mb
    with np.load(a / "paths.npz") as pa, np.load(b / "paths.npz") as pb:
        assert sorted(pa.files) == sorted(pb.files)
        for key in pa.files:
            assert np.array_equal(pa[key], pb[key]), key


def test_tables_learned_something(runs):
    q, training, meta = load_tables(runs["a"][0] / "tables.npz")
    assert meta["format"] == FORMAT and meta["version"] == VERSION and meta["scenario"] == "open"
    assert all(t.shape == (15_552, 4) for t in q)
    assert any((t != 2.0).any() for t in q)
    assert training["v"].shape == (20, 20) and (training["v"] != 2.0).any()


def test_other_seed_other_trajectory(runs):
    (a, _), (c, _) = runs["a"], runs["c"]
    with np.load(a / "paths.npz") as pa, np.load(c / "paths.npz") as pc:
        assert not np.array_equal(pa["train_0"], pc["train_0"])


# -- tables files ----------------------------------------------------------------------------

def q_tables(shape=(15_552, 4), seed=0):
    rng = np.random.default_rng(seed)
    return [rng.random(shape) for _ in range(4)]


def test_tables_round_trip(tmp_path):
    q = q_tables()
    v = np.random.default_rng(1).random((20, 20))
    path = save_tables(tmp_path / "sub" / "t.npz", q, {"v": v}, {"scenario": "open", "seed": 3})
    q2, training, meta = load_tables(path)
    for x, y in zip(q, q2, strict=True):
        assert np.array_equal(x, y) and y.dtype == np.float64
    assert np.array_equal(training["v"], v)
    assert meta == {"format": FORMAT, "version": VERSION, "scenario": "open", "seed": 3}
    assert not list(tmp_path.glob("**/*.tmp.npz"))
    # and the run's agents take them
    run = InProcessRun(load("open"), RunConfig(max_steps=10))
    run.agents.load(path)
    for learner, x in zip(run.agents.learners, q, strict=True):
        assert np.array_equal(learner.q, x)
    assert np.array_equal(run.agents.training.v, v)


def bad_file(kind: str, tmp_path: Path) -> Path:
    path = tmp_path / f"{kind}.npz"
    if kind == "wrong_shape":
        save_tables(path, q_tables((100, 4)), {"v": np.full((20, 20), 2.0)}, {"scenario": "open"})
    elif kind == "wrong_version":
        save_tables(path, q_tables(), {"v": np.full((20, 20), 2.0)}, {"version": VERSION + 1})
    elif kind == "wrong_format":
        save_tables(path, q_tables(), {"v": np.full((20, 20), 2.0)}, {"format": "something-else"})
    elif kind == "no_meta":
        np.savez(path, q0=np.zeros((15_552, 4)))
    elif kind == "missing_q":
        np.savez(path, meta=np.array(json.dumps({"format": FORMAT, "version": VERSION})), q0=np.zeros(3))
    elif kind == "meta_not_json":
        np.savez(path, meta=np.array("{not json"))
    elif kind == "meta_not_object":
        np.savez(path, meta=np.array(json.dumps([FORMAT, VERSION])))
    elif kind == "text":
        path.write_text("this is not a tables file\n")
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "npy":
        path = tmp_path / "plain.npy"
        np.save(path, np.zeros((15_552, 4)))
    elif kind == "truncated":
        save_tables(path, q_tables(), {"v": np.full((20, 20), 2.0)}, {})
        path.write_bytes(path.read_bytes()[:1000])
    elif kind == "missing":
        pass
    else:
        raise AssertionError(kind)
    return path


@pytest.mark.parametrize("kind", ["wrong_shape", "wrong_version", "wrong_format", "no_meta", "missing_q",
                                  "meta_not_json", "meta_not_object", "text", "empty", "npy", "truncated",
                                  "missing"])
def test_bad_tables_refused_in_one_line(kind, tmp_path):
    path = bad_file(kind, tmp_path)
    run = InProcessRun(load("open"), RunConfig(max_steps=10))
    with pytest.raises(TablesError) as info:
        run.agents.load(path)  # load_tables, then the shapes
    message = str(info.value)
    assert "\n" not in message
    assert str(path) in message
    expected = {"wrong_shape": "(100, 4)", "wrong_version": "version", "wrong_format": "format",
                "missing": "not found", "missing_q": "q1"}
    if kind in expected:
        assert expected[kind] in message


def test_bad_tables_refused_by_train(tmp_path, open_world):
    path = bad_file("wrong_shape", tmp_path)
    with pytest.raises(TablesError, match="wrong_shape.npz"):
        train(open_world, RunConfig(episodes=1, max_steps=10), tmp_path / "out", init=path, progress=False)


# -- starting from tables of another world ------------------------------------------------------

@pytest.fixture(scope="module")
def open_tables(open_world, tmp_path_factory):
    folder = tmp_path_factory.mktemp("open_tables")
    train(open_world, RunConfig(episodes=1, eval_episodes=0, max_steps=300), folder, progress=False)
    return folder / "tables.npz"


def test_init_corners_from_another_world(open_tables, tmp_path):
    room = load("room")
    summary = train(room, RunConfig(episodes=0, eval_episodes=0, max_steps=10), tmp_path, init=open_tables,
                    init_parts="corners", progress=False)
    assert summary["init_scenario"] == "open"
    q_open, v_open, _ = load_tables(open_tables)
    q_room, v_room, meta = load_tables(tmp_path / "tables.npz")
    assert meta["scenario"] == "room"
    for x, y in zip(q_open, q_room, strict=True):
        assert np.array_equal(x, y)
    assert v_room["v"].shape != v_open["v"].shape
    assert (v_room["v"] == 2.0).all()  # the room's own, untouched V grid


def test_init_all_from_another_world_refused(open_tables, tmp_path):
    room = load("room")
    with pytest.raises(TablesError) as info:
        train(room, RunConfig(episodes=1, max_steps=10), tmp_path, init=open_tables, init_parts="all",
              progress=False)
    message = str(info.value)
    assert "\n" not in message and str(open_tables) in message
    assert "--init-parts corners" in message and "'open'" in message


def test_init_all_same_world_continues(open_tables, open_world, tmp_path):
    train(open_world, RunConfig(episodes=0, eval_episodes=0, max_steps=10), tmp_path, init=open_tables,
          progress=False)
    q0, t0, _ = load_tables(open_tables)
    q1, t1, _ = load_tables(tmp_path / "tables.npz")
    assert all(np.array_equal(x, y) for x, y in zip(q0, q1, strict=True))
    assert np.array_equal(t0["v"], t1["v"])


def test_tables_file_is_an_npz_with_meta(open_tables):
    with zipfile.ZipFile(open_tables) as z:
        names = set(z.namelist())
    assert {"meta.npy", "q0.npy", "q1.npy", "q2.npy", "q3.npy", "training_v.npy"} <= names


# -- docs/parameters.md cannot drift from the dataclasses ---------------------------------------

def documented_defaults() -> dict[str, dict[str, str]]:
    """section name -> {parameter name: default cell}, from the tables of docs/parameters.md."""
    doc = (Path(__file__).resolve().parents[1] / "docs" / "parameters.md").read_text()
    sections: dict[str, dict[str, str]] = {}
    current = None
    for line in doc.splitlines():
        if line.startswith("## "):
            current = sections.setdefault(line[3:].strip(), {})
        elif current is not None and line.startswith("|") and not line.startswith("|---"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if cells[:2] != ["name", "default"]:
                current[cells[0]] = cells[1]
    return sections


def test_parameters_doc():
    import dataclasses
    import math

    from intermediate_agent.params import IntermediateParams
    from learning_agents.params import LearnerParams
    from piano_sim.params import SimParams
    from training_agent.params import TrainingParams
    from training_agent.planner import PlannerParams

    classes = [LearnerParams, TrainingParams, PlannerParams, IntermediateParams, SimParams, RunConfig]
    namespace = {"__builtins__": {}, "pi": math.pi, "True": True, "False": False,
                 **{c.__name__: c for c in classes}}
    sections = documented_defaults()
    for cls in classes:
        rows = sections.get(cls.__name__)
        assert rows is not None, f"docs/parameters.md: no section '## {cls.__name__}'"
        fields = dataclasses.fields(cls)
        assert set(rows) == {f.name for f in fields}, cls.__name__
        for f in fields:
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            span = rows[f.name].split("`")
            assert len(span) >= 3, f"{cls.__name__}.{f.name}: no code span in {rows[f.name]!r}"
            value = eval(span[1], namespace)  # noqa: S307 - our own doc, builtins removed
            if isinstance(default, float):
                assert isinstance(value, (int, float)) and not isinstance(value, bool)
                assert math.isclose(value, default, rel_tol=1e-12), f"{cls.__name__}.{f.name}"
            else:
                assert type(value) is type(default) and value == default, f"{cls.__name__}.{f.name}"


def test_summary_is_written_last_and_whole(tmp_path):
    """A run folder with a summary.json is complete: experiments resume by it."""
    from piano_sim.world import load
    from piano_training.trainer import RunConfig, train

    train(load("open"), RunConfig(episodes=1, eval_episodes=1, max_steps=30), tmp_path, progress=False)
    summary = (tmp_path / "summary.json").stat().st_mtime_ns
    others = [p for p in tmp_path.iterdir() if p.name != "summary.json"]
    assert {p.name for p in others} >= {"metrics.csv", "tables.npz", "paths.npz"}
    assert all(p.stat().st_mtime_ns <= summary for p in others)
    assert not list(tmp_path.glob("*.partial"))
