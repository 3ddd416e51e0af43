"""`piano experiment CONFIG.yaml`: rerun a set of trainings over several seeds, measure them
against the OMPL yardstick, and write one results table.

A config (bringup/experiments/*.yaml) holds:
  name, description
  defaults:  keys of a run, applied to every run
  baseline:  planner (rrtstar), time_budget (s), seed: the OMPL yardstick, planned once per world
             and cached in OUTPUT/baseline/<world>.json
  runs:      a list; each has a name and a world, and may set any run key:
    seeds (list), episodes, max_steps, eval_episodes, eval_every (frozen greedy evaluation every
    N training episodes; 0 = only at the end), training_agent (paper | planner | route),
    intermediate_agent (paper | tabu), literal (the paper's rules as written), init_from (the
    name of another run of the config: its tables of the same seed seed this run's corners, as
    `piano train --init-parts corners`), in_table (false: a helper run, left out of the table).

Each (run, seed) is a job, a Ray task of one CPU in a fresh worker process (a local Ray with
`--jobs` CPUs, or the cluster at `--address`; `--engine pool`: the former pool of spawned
processes), writing its run folder OUTPUT/<run>/seed<k>/ (what `piano train` writes, plus
greedy.csv and pictures) as it ends. A job whose folder already has a summary.json of the same
job is not run again, so an interrupted experiment resumes. A job that raises is reported in one
line with its name; the others carry on, and the experiment then fails naming it.
Plain Ray tasks rather than Ray Tune: the jobs are a fixed grid, not a search; some wait for
another's tables (init_from) and all for the yardstick; and resume is the job folders' own.

The frozen greedy evaluations during training (eval_every) run on a deep copy of the run
(simulator, tables and the agents' generators), so the training run continues exactly as
it would have without them; their wall time is not counted in the training's wall time.
"""

from __future__ import annotations

import copy
import csv
import json
import math
import os
import platform
import statistics
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from .options import declared, experiment_defaults, experiment_keys, run_config

# A run's keys and their defaults: the experiment's fields of the run options (options.RunOptions).
RUN_KEYS = experiment_keys()
RUN_DEFAULTS: dict[str, Any] = experiment_defaults()
BASELINE_DEFAULTS: dict[str, Any] = {"planner": "rrtstar", "time_budget": 20.0, "seed": 0}
NEAR_OMPL = 1.5  # "within 1.5x of OMPL"

TABLE_COLUMNS = ["run", "world", "training_agent", "intermediate_agent", "rules", "init_from", "episodes",
                 "max_steps", "seeds", "eval_reached", "first_success_median", "first_success_range",
                 "train_successes_median", "successes_last_100_median", "eval_path_length_median",
                 "ompl_length", "ratio_to_ompl", "collisions_per_episode_last_100",
                 "greedy_evals_reached", "episodes_to_1_5x_ompl", "wall_s_to_1_5x_ompl", "switch_back",
                 "wall_time_s_median",
                 "steps_per_s_median"]


class ExperimentError(ValueError):
    """A config that cannot be run: one line naming the file."""


# -- config ----------------------------------------------------------------------------

def load_config(path: str | Path, *, seeds: list[int] | None = None, episodes: int | None = None,
                max_steps: int | None = None, eval_every: int | None = None,
                only: list[str] | None = None) -> dict[str, Any]:
    """The config with every run complete (defaults and command-line overrides applied)."""
    import yaml

    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ExperimentError(f"{path}: file not found") from None
    except yaml.YAMLError as exc:
        raise ExperimentError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(raw, dict) or not isinstance(raw.get("runs"), list) or not raw["runs"]:
        raise ExperimentError(f"{path}: expected a mapping with a non-empty list 'runs'")
    defaults = {**RUN_DEFAULTS, **(raw.get("defaults") or {})}
    baseline = {**BASELINE_DEFAULTS, **(raw.get("baseline") or {})}
    overrides = {k: v for k, v in {"seeds": seeds, "episodes": episodes, "max_steps": max_steps,
                                   "eval_every": eval_every}.items() if v is not None}
    runs: list[dict[str, Any]] = []
    for i, entry in enumerate(raw["runs"]):
        if not isinstance(entry, dict) or "name" not in entry or "world" not in entry:
            raise ExperimentError(f"{path}: run {i + 1} needs a name and a world")
        unknown = set(entry) - RUN_KEYS
        unknown |= set(raw.get("defaults") or {}) - RUN_KEYS
        if unknown:
            raise ExperimentError(f"{path}: run {entry['name']!r}: unknown key(s) "
                                  f"{', '.join(sorted(unknown))}")
        runs.append(_checked(path, {**defaults, **entry, **overrides}))
    names = [r["name"] for r in runs]
    if len(set(names)) != len(names):
        raise ExperimentError(f"{path}: run names must be unique")
    for run in runs:
        if run["init_from"] is not None and run["init_from"] not in names:
            raise ExperimentError(f"{path}: run {run['name']!r}: init_from {run['init_from']!r} is not a run")
    if only:
        missing = set(only) - set(names)
        if missing:
            raise ExperimentError(f"{path}: no run(s) named {', '.join(sorted(missing))}")
        keep = set(only)
        by_name = {r["name"]: r for r in runs}
        for name in list(keep):  # a run's init_from comes along
            while by_name[name]["init_from"]:
                name = by_name[name]["init_from"]
                keep.add(name)
        runs = [r for r in runs if r["name"] in keep]
    return {"name": raw.get("name", path.stem), "description": raw.get("description", ""), "path": str(path),
            "baseline": baseline, "runs": runs}


def _checked(path: Path, run: dict[str, Any]) -> dict[str, Any]:
    """A run's seeds as a list of whole numbers, and its names among the declaration's choices: one line
    naming the file and the run. The numbers' ranges are the RunConfig's checks, in the job (a job that
    raises is reported with its name, the others carry on)."""
    seeds = run["seeds"] if isinstance(run["seeds"], list) else [run["seeds"]]
    try:
        run["seeds"] = [int(s) for s in seeds]
    except (TypeError, ValueError):
        raise ExperimentError(f"{path}: run {run['name']!r}: seeds: expected whole numbers, got {seeds!r}") \
            from None
    for f, o in declared():
        if not o.experiment:
            continue
        choices = o.choices_of(experiment=True)
        if choices is not None and run[f.name] not in choices:
            raise ExperimentError(f"{path}: run {run['name']!r}: unknown {f.name.replace('_', ' ')} "
                                  f"{run[f.name]!r}")
    return run


# -- the OMPL yardstick ----------------------------------------------------------------

def plan_world(world: str, planner: str, time_budget: float, seed: int, out: str) -> dict[str, Any]:
    """Plan once and cache (length, path) in out; a cached plan of the same request is reused."""
    out_path = Path(out)
    request = {"world": world, "planner": planner, "time_budget": time_budget, "seed": seed}
    if out_path.exists():
        cached = json.loads(out_path.read_text())
        if cached.get("request") == request:
            return cached
    from piano_sim.world import load

    from .baseline import plan

    result = plan(load(world), planner=planner, time_budget=time_budget, seed=seed)
    data = {"request": request, "solved": result.solved,
            "length": result.length if result.solved else None, "planner": result.planner,
            "planning_time_s": round(result.planning_time, 3), "path": result.path.tolist()}
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(data) + "\n")
    return data


# -- one job -----------------------------------------------------------------------------

def job_config(job: dict[str, Any], scenario=None):
    """The RunConfig of a job on its scenario (its lengths), built as `piano train` builds it
    (options.run_config); the route agent replaces the paper's training agent after it is built (make_run)."""
    agent = job["training_agent"]
    return run_config({**job, "training_agent": "paper" if agent == "route" else agent}, scenario)


def make_run(scenario, job: dict[str, Any]):
    """An InProcessRun for the job; the route-given training agent replaces the built one."""
    from .trainer import InProcessRun

    config = job_config(job, scenario)
    run = InProcessRun(scenario, config)
    if job["training_agent"] == "route":
        from .route_agent import RouteTrainingAgent

        if not job.get("route"):
            raise ExperimentError(f"{job['name']}: the route agent needs a planned route")
        run.agents.training = RouteTrainingAgent(np.array(job["route"]), (scenario.goal.x, scenario.goal.y),
                                                 spacing=config.training.cell_size,
                                                 reach=config.training.cell_size)
        config.training_agent = "route"
    return run


def greedy_episode(run, episode: int):
    """A frozen greedy episode on a copy of the run: the run itself (its tables, generators and
    simulator) is left exactly as it was."""
    twin = copy.deepcopy(run)
    return twin.run_episode(episode, learning=False, keep_path=True)


def run_job(job: dict[str, Any]) -> dict[str, Any]:
    """Train one (run, seed), with frozen greedy evaluations every eval_every episodes, then the
    final evaluation; write the run folder; return the summary (JSON-able)."""
    from piano_sim.world import load

    from .pictures import _switch_back
    from .results import summarise, write_outputs

    out = Path(job["output"])
    out.mkdir(parents=True, exist_ok=True)
    scenario = load(job["world"])
    run = make_run(scenario, job)
    config = run.config
    init_meta = run.agents.load(job["init"], parts="corners") if job.get("init") else None
    results = []
    greedy: list[dict[str, Any]] = []
    train_wall = 0.0
    every = int(job.get("eval_every") or 0)
    for episode in range(config.episodes):
        keep = episode % max(1, config.path_every) == 0 or episode == config.episodes - 1
        t0 = time.perf_counter()
        result = run.run_episode(episode, learning=True, keep_path=keep)
        train_wall += time.perf_counter() - t0
        results.append(result)
        done = episode + 1
        if every and done % every == 0 and done < config.episodes:
            g = greedy_episode(run, config.episodes)
            greedy.append({"after_episodes": done, "reached": int(g.reached), "steps": g.steps,
                           "path_length": round(g.path_length, 3), "train_wall_s": round(train_wall, 3)})
    train_steps = run.total_steps
    for k in range(config.eval_episodes):
        results.append(run.run_episode(config.episodes + k, learning=False, keep_path=True))
    evals = [r for r in results if r.phase == "eval"]
    if evals:
        greedy.append({"after_episodes": config.episodes, "reached": int(evals[0].reached),
                       "steps": evals[0].steps, "path_length": round(evals[0].path_length, 3),
                       "train_wall_s": round(train_wall, 3)})
    summary = {"scenario": scenario.name, "scenario_path": scenario.path, "seed": config.seed,
               "mode": "in-process", "training_agent": config.training_agent,
               "intermediate_agent": config.intermediate_agent,
               **summarise(results, train_wall, train_steps), "config": config.to_dict(),
               "init": job.get("init"), "init_scenario": (init_meta or {}).get("scenario")}
    ompl = job.get("ompl_length")
    near = next((g for g in greedy if g["reached"] and ompl and g["path_length"] <= NEAR_OMPL * ompl), None)
    shown = evals[0].path if evals else None
    summary["experiment"] = {
        "job": {k: v for k, v in job.items() if k not in ("route", "output")},
        "ompl_length": ompl,
        "eval_ratio_to_ompl": (round(evals[0].path_length / ompl, 3)
                               if evals and evals[0].reached and ompl else None),
        "episodes_to_1_5x_ompl": near["after_episodes"] if near else None,
        "wall_s_to_1_5x_ompl": near["train_wall_s"] if near else None,
        "switch_back": bool(shown is not None and evals[0].reached and _switch_back(shown) is not None),
        "greedy": greedy,
    }
    with open(out / "greedy.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["after_episodes", "reached", "steps", "path_length",
                                               "train_wall_s"])
        writer.writeheader()
        writer.writerows(greedy)
    # summary.json last of the job's data (write_outputs): a job killed before it is rerun on resume
    write_outputs(out, run.scenario, run.config, run.agents.q_tables(), run.agents.training.tables(), results,
                  summary, None, run.agents.intermediate.tables())
    if job.get("pictures", True):
        from .pictures import run_pictures

        run_pictures(out, scenario)
    return json.loads((out / "summary.json").read_text())


# -- the experiment ----------------------------------------------------------------------

def _jobs(config: dict[str, Any], out: Path) -> list[dict[str, Any]]:
    jobs = []
    by_name = {r["name"]: r for r in config["runs"]}
    for run in config["runs"]:
        for seed in run["seeds"]:
            job = {k: run[k] for k in RUN_KEYS if k not in ("seeds",)}
            job["seed"] = seed
            job["output"] = str(out / run["name"] / f"seed{seed}")
            if run["init_from"]:
                source = by_name[run["init_from"]]
                s = seed if seed in source["seeds"] else source["seeds"][0]
                job["depends"] = f"{source['name']}/seed{s}"
                job["init"] = str(out / source["name"] / f"seed{s}" / "tables.npz")
            jobs.append(job)
    return jobs


def _done(job: dict[str, Any]) -> bool:
    path = Path(job["output"]) / "summary.json"
    if not path.exists():
        return False
    try:
        old = json.loads(path.read_text()).get("experiment", {}).get("job")
    except json.JSONDecodeError:
        return False
    mine = {k: v for k, v in job.items() if k not in ("route", "output")}
    return old == json.loads(json.dumps(mine))


class _PoolEngine:
    """The hand-made pool: a spawned process per job (--engine pool)."""

    def __init__(self, jobs: int) -> None:
        self.pool = ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn"),
                                        max_tasks_per_child=1)
        self.describe = f"process pool, {jobs} at a time"

    def submit(self, fn, *args) -> Any:
        return self.pool.submit(fn, *args)

    def wait(self, handles: list[Any]) -> list[Any]:
        done, _ = wait(handles, return_when=FIRST_COMPLETED)
        return list(done)

    def result(self, handle: Any) -> Any:
        return handle.result()

    def close(self, handles: list[Any], cancel: bool = False) -> None:
        self.pool.shutdown(wait=not cancel, cancel_futures=cancel)


def _call_in(cwd: str, fn, *args) -> Any:
    """A task on a Ray worker: in the driver's folder, so the job's relative paths mean the same."""
    os.chdir(cwd)
    return fn(*args)


class _RayEngine:
    """Ray tasks, one CPU each, a fresh worker process per task (as the pool's one job per process).
    Local (a Ray started here with `jobs` CPUs, stopped at the end) or a running cluster (address)."""

    def __init__(self, jobs: int | None, address: str | None) -> None:
        import ray

        self.ray = ray
        # A throwaway local cluster gets a token of this run, rather than one Ray would save in ~/.ray.
        self.own_token = not address and not os.environ.get("RAY_AUTH_TOKEN")
        if self.own_token:
            import secrets

            os.environ["RAY_AUTH_TOKEN"] = secrets.token_hex(32)
        if address:
            ray.init(address=address, logging_level="warning")
        else:
            ray.init(num_cpus=jobs or 1, include_dashboard=False, logging_level="warning")
        # max_retries: a worker that dies (not a job that raises) is run again.
        self.task = ray.remote(num_cpus=1, max_calls=1, max_retries=2)(_call_in)
        nodes = [n for n in ray.nodes() if n.get("Alive")]
        where = ", ".join(sorted(n["NodeManagerAddress"] for n in nodes))
        cpus = int(ray.cluster_resources().get("CPU", 0))
        self.describe = (f"ray {'at ' + address if address else '(local)'}: {len(nodes)} node(s) "
                         f"[{where}], {cpus} CPUs")

    def submit(self, fn, *args) -> Any:
        return self.task.remote(os.getcwd(), fn, *args)

    def wait(self, handles: list[Any]) -> list[Any]:
        ready, _ = self.ray.wait(handles, num_returns=1)
        return ready

    def result(self, handle: Any) -> Any:
        return self.ray.get(handle)

    def close(self, handles: list[Any], cancel: bool = False) -> None:
        if cancel:
            for handle in handles:
                self.ray.cancel(handle, force=True)
        self.ray.shutdown()
        if self.own_token:
            os.environ.pop("RAY_AUTH_TOKEN", None)


ENGINES = ("ray", "pool")


def _engine(engine: str, jobs: int | None, address: str | None):
    if engine == "pool":
        if address:
            raise ExperimentError("--address needs the ray engine")
        return _PoolEngine(jobs or 1)
    if engine == "ray":
        try:
            return _RayEngine(jobs, address)
        except ImportError:
            raise ExperimentError("the ray engine needs Ray (pip install -r requirements.txt)") from None
        except ConnectionError as exc:
            raise ExperimentError(f"ray at {address}: {_reason(exc)}") from None
    raise ExperimentError(f"unknown engine {engine!r} (one of {', '.join(ENGINES)})")


def _reason(exc: BaseException) -> str:
    """One line: the exception's type and first line (a Ray task error carries the job's own)."""
    cause = getattr(exc, "cause", None) or exc
    lines = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {lines[0] if lines else ''}".rstrip(": ")


def run_experiment(config: dict[str, Any], out: str | Path, *, jobs: int | None = None, engine: str = "ray",
                   address: str | None = None, log=print) -> list[dict[str, Any]]:
    """Plan the yardsticks, run every job (on Ray, local with `jobs` CPUs or the cluster at address;
    or a pool of `jobs` spawned processes), write results.csv and results.md in out; return the
    table's rows. Each job writes its own folder as it ends, so an interruption keeps them."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    runner = _engine(engine, jobs, address)
    log(runner.describe)
    # With a cluster, --jobs caps the jobs in flight; otherwise the engine's size does.
    limit = jobs if (jobs and address) else 10**9
    running: dict[Any, tuple[str, str]] = {}
    try:
        plans, failures = _run_all(config, out, runner, running, limit, log, started)
    except BaseException as exc:
        runner.close(list(running), cancel=True)
        if isinstance(exc, KeyboardInterrupt):
            log(f"interrupted: the finished jobs are kept in {out}/; the same command resumes")
        raise
    runner.close([])
    if failures:
        raise ExperimentError(f"{len(failures)} job(s) did not finish: " + "; ".join(failures))
    rows = table_rows(config, out, plans)
    write_table(config, out, rows, time.perf_counter() - started)
    comparison_pictures(config, out)
    return rows


def _run_all(config: dict[str, Any], out: Path, runner, running: dict[Any, tuple[str, str]], limit: int,
             log, started: float) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """Submit the yardsticks, then each job once what it needs is there; gather results as they
    end. A failed job is reported and the rest carry on; returns (plans, what did not finish)."""
    base = config["baseline"]
    todo = _jobs(config, out)
    plans: dict[str, dict[str, Any]] = {}
    finished: set[str] = set()
    failed: dict[str, str] = {}
    for world in sorted({r["world"] for r in config["runs"]}):
        handle = runner.submit(plan_world, world, base["planner"], float(base["time_budget"]),
                               int(base["seed"]), str(out / "baseline" / f"{world}.json"))
        running[handle] = ("plan", world)
    while running or todo:
        _drop_blocked(todo, failed, log)
        for job in list(todo):
            if len(running) >= limit:
                break
            key = f"{job['name']}/seed{job['seed']}"
            if job.get("depends") and job["depends"] not in finished:
                continue
            if job["world"] not in plans:
                continue  # the yardstick's length (and the route agent's route) first
            plan = plans[job["world"]]
            job["ompl_length"] = plan["length"]
            if job["training_agent"] == "route":
                job["route"] = plan["path"]
            todo.remove(job)
            if _done(job):
                log(f"{key}: done earlier, kept ({job['output']})")
                finished.add(key)
                continue
            running[runner.submit(run_job, job)] = ("job", key)
        if not running:
            if todo:
                waiting = sorted({j["depends"] for j in todo if j.get("depends")})
                raise ExperimentError("jobs wait for runs that cannot finish: " + ", ".join(waiting))
            break
        for handle in runner.wait(list(running)):
            kind, key = running.pop(handle)
            try:
                value = runner.result(handle)
            except Exception as exc:  # noqa: BLE001 - any job's error: reported with its name, the rest go on
                name = key if kind == "job" else f"baseline {key}"
                failed[name] = _reason(exc)
                log(f"{name}: failed: {failed[name]}")
                continue
            _log_result(kind, key, value, plans, finished, log, started)
    return plans, [f"{name} ({why})" for name, why in failed.items()]


def _drop_blocked(todo: list[dict[str, Any]], failed: dict[str, str], log) -> None:
    """Jobs that need a failed job's tables or a failed yardstick cannot run: drop them, saying why."""
    for job in list(todo):
        need = job.get("depends") if job.get("depends") in failed else None
        if f"baseline {job['world']}" in failed:
            need = f"baseline {job['world']}"
        if need:
            key = f"{job['name']}/seed{job['seed']}"
            todo.remove(job)
            failed[key] = f"not run: needs {need}"
            log(f"{key}: not run, needs {need}")


def _log_result(kind: str, key: str, value: dict[str, Any], plans: dict[str, dict[str, Any]],
                finished: set[str], log, started: float) -> None:
    if kind == "plan":
        plans[key] = value
        log(f"baseline {key}: {value['planner']} length "
            f"{value['length'] if value['length'] is None else round(value['length'], 1)} "
            f"({value['planning_time_s']} s)")
        return
    finished.add(key)
    x = value["experiment"]
    log(f"{key}: first success {value['first_success_episode']}, eval reached "
        f"{value['eval_reached']}/{value['eval_episodes']}, ratio {x['eval_ratio_to_ompl']}, "
        f"{value['wall_time_s']:.0f} s [{time.perf_counter() - started:.0f} s]")


def _median(values: list[float]) -> float | None:
    return statistics.median(values) if values else None


def _fmt(value: Any, digits: int = 1) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}" if math.isfinite(value) else str(value)
    return str(value)


def table_rows(config: dict[str, Any], out: Path, plans: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for run in config["runs"]:
        if not run["in_table"]:
            continue
        summaries = [json.loads((out / run["name"] / f"seed{s}" / "summary.json").read_text())
                     for s in run["seeds"]]
        n = len(summaries)
        firsts = [s["first_success_episode"] for s in summaries if s["first_success_episode"] is not None]
        reached = [s for s in summaries if s["eval_reached"] > 0]
        lengths = [s["eval_path_length"][0] for s in reached]
        ompl = plans.get(run["world"], {}).get("length")
        med_len = _median(lengths)
        greedy = [g for s in summaries for g in s["experiment"]["greedy"]]
        near = [s["experiment"]["episodes_to_1_5x_ompl"] for s in summaries
                if s["experiment"]["episodes_to_1_5x_ompl"] is not None]
        near_wall = [s["experiment"]["wall_s_to_1_5x_ompl"] for s in summaries
                     if s["experiment"]["wall_s_to_1_5x_ompl"] is not None]
        first_range = f"{min(firsts)}-{max(firsts)}" if firsts else "-"
        if firsts and len(firsts) < n:
            first_range += f" ({n - len(firsts)} never)"
        rows.append({
            "run": run["name"], "world": run["world"], "training_agent": run["training_agent"],
            "intermediate_agent": run["intermediate_agent"],
            "rules": "as written" if run["literal"] else "refined", "init_from": run["init_from"] or "-",
            "episodes": run["episodes"], "max_steps": run["max_steps"], "seeds": n,
            "eval_reached": f"{len(reached)}/{n}",
            "first_success_median": _fmt(_median(firsts), 0) if firsts else "never",
            "first_success_range": first_range,
            "train_successes_median": _fmt(_median([s["successes"] for s in summaries]), 0),
            "successes_last_100_median": _fmt(_median([s["successes_last_100"] for s in summaries]), 0),
            "eval_path_length_median": _fmt(med_len, 0),
            "ompl_length": _fmt(ompl, 1),
            "ratio_to_ompl": _fmt(med_len / ompl, 2) if med_len and ompl else "-",
            "collisions_per_episode_last_100": _fmt(_median(
                [s["collisions_per_episode_last_100"] for s in summaries
                 if s["collisions_per_episode_last_100"] is not None]), 0),
            "episodes_to_1_5x_ompl": (f"{_fmt(_median(near), 0)} ({len(near)}/{n})" if near
                                      else f"never (0/{n})"),
            "wall_s_to_1_5x_ompl": _fmt(_median(near_wall), 1),
            "greedy_evals_reached": f"{sum(g['reached'] for g in greedy)}/{len(greedy)}",
            "switch_back": f"{sum(s['experiment']['switch_back'] for s in summaries)}/{n}",
            "wall_time_s_median": _fmt(_median([s["wall_time_s"] for s in summaries]), 0),
            "steps_per_s_median": _fmt(_median([s["steps_per_s"] or 0.0 for s in summaries]), 0),
        })
    return rows


MD_HEADERS = {"run": "run", "world": "world", "training_agent": "training",
              "intermediate_agent": "intermediate", "rules": "rules", "init_from": "init corners",
              "episodes": "episodes", "max_steps": "max steps", "seeds": "seeds",
              "eval_reached": "eval reached",
              "first_success_median": "first success (median)",
              "first_success_range": "first success (range)", "train_successes_median": "train successes",
              "successes_last_100_median": "successes last 100",
              "eval_path_length_median": "eval path (median)", "ompl_length": "OMPL",
              "ratio_to_ompl": "ratio", "collisions_per_episode_last_100": "collisions/ep last 100",
              "greedy_evals_reached": "greedy evals reached",
              "episodes_to_1_5x_ompl": "episodes to <=1.5x OMPL", "wall_s_to_1_5x_ompl": "wall s to <=1.5x",
              "switch_back": "switch-back", "wall_time_s_median": "wall s", "steps_per_s_median": "steps/s"}


def markdown_table(rows: list[dict[str, Any]], columns: list[str] | None = None) -> str:
    columns = columns or TABLE_COLUMNS
    lines = ["| " + " | ".join(MD_HEADERS[c] for c in columns) + " |",
             "|" + "|".join("---" for _ in columns) + "|"]
    lines += ["| " + " | ".join(str(r[c]) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def machine() -> str:
    try:
        load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        load = "?"
    return (f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"load average {load}")


def write_table(config: dict[str, Any], out: Path, rows: list[dict[str, Any]], wall: float) -> None:
    with open(out / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=TABLE_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    base = config["baseline"]
    command = "piano experiment " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["experiment"] else ""
    text = [f"# {config['name']}", "", config["description"].strip(), "",
            f"- command: `{command or 'run_experiment(' + config['path'] + ')'}`",
            f"- date: {time.strftime('%Y-%m-%d %H:%M')}; machine: {machine()}; "
            f"experiment wall time {wall:.0f} s",
            f"- yardstick: OMPL {base['planner']}, {base['time_budget']} s, seed {base['seed']} (cached in "
            f"{out / 'baseline'})", "", markdown_table(rows), ""]
    (out / "results.md").write_text("\n".join(text))


# -- pictures of the experiment ----------------------------------------------------------

def comparison_pictures(config: dict[str, Any], out: Path) -> list[Path]:
    """Per world: the steps per training episode of every run on that world (each seed faint,
    the median bold; log scale), and the frozen greedy path length / OMPL over training."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .pictures import read_metrics

    pictures = out / "pictures"
    pictures.mkdir(exist_ok=True)
    written = []
    worlds: dict[str, list[dict[str, Any]]] = {}
    for run in config["runs"]:
        if run["in_table"]:
            worlds.setdefault(run["world"], []).append(run)
    colours = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown"]
    for world, runs in worlds.items():
        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 7), dpi=110, sharex=True,
                                       gridspec_kw={"height_ratios": [3, 2]})
        ompl = None
        for colour, run in zip(colours * 3, runs, strict=False):
            label = f"{run['name']} ({run['training_agent']} + {run['intermediate_agent']})"
            curves = []
            for seed in run["seeds"]:
                folder = out / run["name"] / f"seed{seed}"
                rows = [r for r in read_metrics(folder / "metrics.csv") if r["phase"] == "train"]
                steps = np.array([int(r["steps"]) for r in rows])
                curves.append(steps)
                ax1.plot(np.arange(1, len(steps) + 1), steps, color=colour, alpha=0.25, linewidth=0.6)
                summary = json.loads((folder / "summary.json").read_text())
                ompl = summary["experiment"]["ompl_length"] or ompl
                greedy = summary["experiment"]["greedy"]
                if ompl:
                    xs = [g["after_episodes"] for g in greedy if g["reached"]]
                    ys = [g["path_length"] / ompl for g in greedy if g["reached"]]
                    ax2.plot(xs, ys, color=colour, alpha=0.6, marker="o", markersize=3, linewidth=0.8,
                             label=label if seed == run["seeds"][0] else None)
                    fails = [g["after_episodes"] for g in greedy if not g["reached"]]
                    ax2.plot(fails, [0.9] * len(fails), color=colour, marker="x", linestyle="none",
                             markersize=4)
            length = min(len(c) for c in curves)
            median = np.median(np.stack([c[:length] for c in curves]), axis=0)
            ax1.plot(np.arange(1, length + 1), median, color=colour, linewidth=1.8,
                     label=f"{label}, median of {len(curves)} seeds")
        ax1.set_yscale("log")
        ax1.set_ylabel("steps per training episode")
        ax1.set_title(f"{world}: learning curves (faint: each seed; max steps = no success)", fontsize=10)
        ax1.legend(fontsize=8, loc="best")
        ax2.axhline(NEAR_OMPL, color="grey", linestyle="--", linewidth=0.8)
        ax2.axhline(1.0, color="grey", linestyle=":", linewidth=0.8)
        ax2.set_yscale("log")
        ax2.set_ylabel("greedy path / OMPL")
        ax2.set_xlabel("training episodes")
        ax2.set_title("frozen greedy evaluation (x at the bottom: did not reach the goal; dashed: 1.5x)",
                      fontsize=9)
        ax2.set_ylim(0.85, max(3.0, ax2.get_ylim()[1]))
        ax2.legend(fontsize=7, loc="best")
        fig.tight_layout()
        path = pictures / f"{world}_curves.png"
        fig.savefig(path)
        plt.close(fig)
        written.append(path)
    return written
