"""The options of a run, declared once: `RunOptions`, one field per option.

Each field's metadata (an `Option`) holds its help text, its check (a whole number's range, a
name's choices), where it is given (`piano train` / `piano run` on the command line, the runs of
an experiment YAML, or both) and which nodes of the graph take it as a ROS parameter, under which
name. From it:
  - add_arguments: the command-line options of `piano train` and `piano run` (argparse);
  - experiment_keys / experiment_defaults / check_value: the keys an experiment's run may set,
    their defaults and their checks (piano_training.experiment);
  - node_parameters: the run's ROS parameters per node (piano_bringup.graph_plan.plan_graph);
  - run_config: the RunConfig of the option values (the one the trainer, the batched run and
    the graph run take; its own defaults are the declaration's). The lengths (--step-length, ...) come
    from the scenario (piano_sim.lengths: the paper's, scaled with its object, or the file's own) unless
    the command line gives them: an option given on the command line wins over the scenario.
Adding an option is one field here, plus its use.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from intermediate_agent.params import IntermediateParams
from learning_agents.params import LearnerParams
from piano_sim.lengths import (
    GIVEN,
    LENGTH_NAMES,
    PAPER_LENGTHS,
    SCALED,
    EffectiveLengths,
    Lengths,
    effective_lengths,
    refusal,
    resolve_lengths,
    scale_factor,
)
from piano_sim.params import SimParams
from training_agent.params import TrainingParams

NODES = ("sim", "corner", "training", "intermediate")  # the node kinds that take run options


@dataclass(frozen=True)
class NodeParameter:
    """A node kind that takes the option as a ROS parameter, under `name`."""

    node: str  # one of NODES
    name: str
    value: Callable[[RunConfig], Any] | None = None  # of the RunConfig; None: its field of the option's name


@dataclass(frozen=True)
class Option:
    help: str
    kind: type = int  # int, float (a positive length; None: the scenario's), str, bool (a switch), Path
    command_line: bool = True  # an option of `piano train` and `piano run`
    experiment: bool = True  # a key of an experiment's runs (and its defaults)
    flags: tuple[str, ...] = ()  # the command-line names; () = --<name with dashes>; ("name",) positional
    minimum: int | None = None
    maximum: int | None = None
    many: bool = False  # a list of values (an experiment's seeds)
    choices: tuple[str, ...] | Callable[[], Sequence[str]] | None = None  # a tuple: checked by argparse
    experiment_choices: tuple[str, ...] = ()  # choices an experiment has besides (the route agent)
    what: str = "value"  # the command line's one-line error: "unknown <what> 'x' (choose from ...)"
    parameters: tuple[NodeParameter, ...] = ()

    def parse(self, value: Any) -> Any:
        """A value of this option (a command-line string, or a YAML value), checked; ValueError says why."""
        if self.many:
            values = value if isinstance(value, list | tuple) else [value]
            return [dataclasses.replace(self, many=False).parse(v) for v in values]
        if self.kind is int:
            if isinstance(value, bool):
                raise ValueError(f"expected a whole number, got {value!r}")
            try:
                number = value if isinstance(value, int) else int(str(value))
            except ValueError:
                raise ValueError(f"expected a whole number, got {value!r}") from None
            if self.minimum is not None and number < self.minimum:
                raise ValueError(f"must be at least {self.minimum}, got {number}")
            if self.maximum is not None and number > self.maximum:
                raise ValueError(f"must be at most {self.maximum}, got {number}")
            return number
        if self.kind is float:
            return None if value is None else _positive_length(value)
        if self.kind is bool:
            if not isinstance(value, bool):
                raise ValueError(f"expected true or false, got {value!r}")
            return value
        if self.kind is Path:
            return None if value is None else Path(value)
        return value

    def choices_of(self, *, experiment: bool = False) -> tuple[str, ...] | None:
        if self.choices is None:
            return None
        names = tuple(self.choices() if callable(self.choices) else self.choices)
        return names + (self.experiment_choices if experiment else ())


def _positive_length(value: Any) -> float:
    if isinstance(value, bool):
        raise ValueError(f"expected a length, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"expected a length, got {value!r}") from None
    if not (math.isfinite(number) and number > 0):
        raise ValueError(f"must be a positive length, got {value}")
    return number


def option(default: Any, help: str, **kw: Any) -> Any:
    """A field of RunOptions: its default and its Option."""
    meta = {"option": Option(help, **kw)}
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=meta)
    return field(default=default, metadata=meta)


def _training_agents() -> Sequence[str]:
    from training_agent.registry import TRAINING_AGENTS

    return TRAINING_AGENTS


def _intermediate_agents() -> Sequence[str]:
    from intermediate_agent.registry import INTERMEDIATE_AGENTS

    return INTERMEDIATE_AGENTS


ALL_NODES = tuple(NodeParameter(node, "envs") for node in NODES)


def length_option(help: str, *parameters: NodeParameter) -> Any:
    """A length of the model (world units) on the command line; None: the scenario's (piano_sim.lengths)."""
    return option(None, help + " (world units; default: the scenario's, the paper's value scaled with its "
                  "object, docs/worlds.md)", kind=float, experiment=False, parameters=parameters)


@dataclass
class RunOptions:
    """The options of a run (the order is the command line's --help order)."""

    scenario: str | None = option(None, "scenario YAML, or a shipped world name", kind=str,
                                  flags=("scenario",), experiment=False)
    name: str | None = option(None, "the run's name, unique in the experiment", kind=str, command_line=False)
    world: str | None = option(None, "the scenario YAML or shipped world the run trains on", kind=str,
                               command_line=False)
    seeds: list[int] = option([0], "the seeds, one job each", minimum=0, many=True, command_line=False)
    episodes: int = option(1000, "training episodes (default 1000)", minimum=0,
                           parameters=(NodeParameter("sim", "episodes"),))
    eval_episodes: int = option(1, "greedy evaluation episodes with learning off (default 1)", minimum=0,
                                parameters=(NodeParameter("sim", "eval_episodes"),))
    max_steps: int = option(5000, "steps per episode (default 5000)", minimum=1,
                            parameters=(NodeParameter("sim", "max_steps"),
                                        NodeParameter("corner", "max_steps"),
                                        NodeParameter("training", "max_steps")))
    eval_every: int = option(0, "a frozen greedy evaluation every N training episodes (0: only at the end)",
                             minimum=0, command_line=False)
    seed: int = option(0, "seed of the tie-breaking generators", minimum=0, experiment=False,
                       parameters=(NodeParameter("sim", "seed"), NodeParameter("training", "seed"),
                                   NodeParameter("intermediate", "seed")))
    envs: int = option(1, "copies of the world stepped together, all learning into the same tables; each "
                          "trains --episodes episodes, copy 0 then evaluates (default 1: the paper's piano); "
                          "on two threads with NUMBA_NUM_THREADS=2 in the environment",
                       minimum=1, maximum=65535, experiment=False, parameters=ALL_NODES)
    output: Path | None = option(None, "output folder (default runs/<scenario>)", kind=Path,
                                 flags=("--output", "-o"), experiment=False)
    training_agent: str = option("paper", "training agent: paper, planner (default paper)", kind=str,
                                 choices=_training_agents, experiment_choices=("route",), what="agent",
                                 parameters=(NodeParameter("training", "mode"),))
    intermediate_agent: str = option("paper", "intermediate agent: paper, tabu, heading (default paper)",
                                     kind=str, choices=_intermediate_agents, what="agent",
                                     parameters=(NodeParameter("intermediate", "mode"),))
    literal: bool = option(False, "the paper's rules as written: no blocked-target update, no deadlock rule",
                           kind=bool, parameters=(
                               NodeParameter("training", "literal",
                                             lambda c: not c.training.blocked_target_update),
                               NodeParameter("intermediate", "literal",
                                             lambda c: not c.intermediate.deadlock_rule)))
    step_length: float | None = length_option(
        "centre translation of a unanimous push (the paper's 4)",
        NodeParameter("sim", "step_length", lambda c: c.step_length),
        NodeParameter("intermediate", "step_length", lambda c: c.step_length))
    sensor_range: float | None = length_option(
        "range of the corners' sensors, quantised in 6 levels (the paper's 30)",
        NodeParameter("sim", "sensor_range", lambda c: c.learner.sensor_range),
        NodeParameter("corner", "sensor_range", lambda c: c.learner.sensor_range))
    cell_size: float | None = length_option(
        "the training agent's grid cell (the paper's 10)",
        NodeParameter("training", "cell_size", lambda c: c.training.cell_size))
    heading_cell: float | None = length_option(
        "the heading intermediate agent's grid cell (10)",
        NodeParameter("intermediate", "heading_cell", lambda c: c.intermediate.heading_cell))
    init: Path | None = option(None, "start from a tables file (tables.npz of an earlier run)", kind=Path,
                               experiment=False)
    init_parts: str = option("all", "what to load with --init: all tables, or only the four corners' Q "
                             "tables", kind=str, choices=("all", "corners"), experiment=False)
    init_from: str | None = option(None, "another run of the experiment: its tables of the same seed seed "
                                   "this run's corners (as --init-parts corners)", kind=str,
                                   command_line=False)
    in_table: bool = option(True, "false: a helper run, left out of the results table", kind=bool,
                            command_line=False)
    pictures: bool = option(True, "draw the run's pictures", kind=bool, command_line=False)
    no_progress: bool = option(False, "no progress bar", kind=bool, experiment=False)
    no_pictures: bool = option(False, "do not draw the run's pictures", kind=bool, experiment=False)


def declared(declaration: type = RunOptions) -> list[tuple[dataclasses.Field, Option]]:
    return [(f, f.metadata["option"]) for f in dataclasses.fields(declaration)]


def default_of(f: dataclasses.Field) -> Any:
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


def declared_option(name: str, declaration: type = RunOptions) -> Option:
    return next(o for f, o in declared(declaration) if f.name == name)


def flag_of(name: str, declaration: type = RunOptions) -> str:
    """The option's command-line name (--training-agent)."""
    flags = declared_option(name, declaration).flags
    return flags[0] if flags else "--" + name.replace("_", "-")


# -- the command line ----------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser, declaration: type = RunOptions) -> None:
    """The command-line options of a run, in the declaration's order."""
    for f, o in declared(declaration):
        if not o.command_line:
            continue
        flags = o.flags or ("--" + f.name.replace("_", "-"),)
        kw: dict[str, Any] = {"help": o.help}
        if o.kind is bool:
            if default_of(f) is not False:
                raise ValueError(f"{f.name}: a command-line switch is off by default (name it no_...)")
            kw["action"] = "store_true"
        else:
            if flags[0].startswith("-"):
                kw["default"] = default_of(f)
            if o.kind in (int, float, Path):
                kw["type"] = _argument_type(o, f.name)
            if isinstance(o.choices, tuple):
                kw["choices"] = o.choices
        parser.add_argument(*flags, **kw)


def _argument_type(o: Option, name: str) -> Callable[[str], Any]:
    def parse(text: str) -> Any:
        try:
            return o.parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = name  # argparse names the type in a few of its own messages
    return parse


def argument_type(name: str, declaration: type = RunOptions) -> Callable[[str], Any]:
    """The argparse type of one value of the option (an override of experiments, for one)."""
    return _argument_type(dataclasses.replace(declared_option(name, declaration), many=False), name)


def command_line_names(declaration: type = RunOptions) -> list[str]:
    return [f.name for f, o in declared(declaration) if o.command_line]


def unknown_choice(values: Mapping[str, Any], *, experiment: bool = False,
                   declaration: type = RunOptions) -> tuple[str, Option, Any, tuple[str, ...]] | None:
    """The first option value not among its (named, not argparse-checked) choices: (name, option, value,
    choices), or None."""
    for f, o in declared(declaration):
        if callable(o.choices) and f.name in values and (o.experiment if experiment else o.command_line):
            choices = o.choices_of(experiment=experiment)
            if values[f.name] not in choices:
                return f.name, o, values[f.name], choices
    return None


# -- experiments ---------------------------------------------------------------------------------

def experiment_keys(declaration: type = RunOptions) -> set[str]:
    return {f.name for f, o in declared(declaration) if o.experiment}


def experiment_defaults(declaration: type = RunOptions) -> dict[str, Any]:
    """The defaults of an experiment's run keys (name and world have none: a run must give them)."""
    return {f.name: default_of(f) for f, o in declared(declaration)
            if o.experiment and f.name not in ("name", "world")}


# -- the node graph ------------------------------------------------------------------------------

def node_parameters(config: RunConfig, declaration: type = RunOptions) -> dict[str, dict[str, Any]]:
    """node kind -> {ROS parameter: value} of the run's options (each node adds its own, e.g. its files)."""
    params: dict[str, dict[str, Any]] = {node: {} for node in NODES}
    for f, o in declared(declaration):
        for p in o.parameters:
            params[p.node][p.name] = p.value(config) if p.value is not None else getattr(config, f.name)
    return params


# -- the run's configuration ---------------------------------------------------------------------

def _default(name: str) -> Any:
    return default_of(next(f for f, _ in declared() if f.name == name))


@dataclass
class RunConfig:
    """A run as the trainer, the batched run and the node graph take it (defaults: RunOptions')."""

    episodes: int = _default("episodes")
    eval_episodes: int = _default("eval_episodes")
    max_steps: int = _default("max_steps")
    seed: int = _default("seed")
    training_agent: str = _default("training_agent")
    intermediate_agent: str = _default("intermediate_agent")
    learner: LearnerParams = field(default_factory=LearnerParams)
    training: TrainingParams = field(default_factory=TrainingParams)
    intermediate: IntermediateParams = field(default_factory=IntermediateParams)
    step_length: float = PAPER_LENGTHS.step_length  # the other lengths are in learner, training, intermediate
    path_every: int = 50  # keep the path of every n-th training episode (for pictures)
    envs: int = _default("envs")  # copies of the world stepped together, learning into the same tables

    def validate(self) -> None:
        """The declaration's ranges of the whole-number options a RunConfig holds: ValueError naming the
        option (TypeError for a value that is not a whole number)."""
        for f, o in declared():
            if hasattr(self, f.name) and o.kind is int:
                value = getattr(self, f.name)
                if isinstance(value, bool) or not isinstance(value, int):
                    raise TypeError(f"{f.name}: expected a whole number, got {value!r}")
                try:
                    o.parse(value)
                except ValueError as exc:
                    raise ValueError(f"{f.name}: {exc}") from None

    def sim_params(self) -> SimParams:
        return SimParams(step_length=self.step_length, max_steps=self.max_steps,
                         sensor_range=self.learner.sensor_range, sensor_levels=self.learner.sensor_levels)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


LENGTH_OPTIONS = ("step_length", "sensor_range", "cell_size", "heading_cell")  # command line's


def given_lengths(values: Mapping[str, Any]) -> dict[str, float]:
    """The lengths the options give explicitly (the command line's, not None)."""
    return {name: float(values[name]) for name in LENGTH_OPTIONS if values.get(name) is not None}


def run_lengths(values: Mapping[str, Any], scenario=None) -> Lengths:
    """The run's lengths: those the options give, else the scenario's effective ones (piano_sim.lengths:
    set by the file or scaled with its object), else the paper's. The command line wins over the scenario."""
    return effective_lengths(scenario, **given_lengths(values))


def length_problem(values: Mapping[str, Any], scenario) -> str | None:
    """A command-line length that cannot work with the scenario (piano_sim.lengths.refusal), as one line
    naming the option, or None. The scenario's own lengths were checked by its loader."""
    options = given_lengths(values)
    if not options:
        return None
    values_now = resolve_lengths(scenario.object, {**dict(scenario.lengths_given), **options}).values
    # blame the options: only they count as given (the file's own lengths passed its loader's check)
    sources = {name: GIVEN if name in options else SCALED for name in LENGTH_NAMES}
    lengths = EffectiveLengths(values_now, sources, scale_factor(scenario.object))
    world = scenario.map
    refused = refusal(lengths, scenario.object, (world.width, world.height))
    if refused is None:
        return None
    name, reason = refused
    return f"{flag_of(name)}: {reason}" if name in options else f"{scenario.path}: {reason}"


def run_config(values: Mapping[str, Any], scenario=None) -> RunConfig:
    """The RunConfig of option values (argparse's, or an experiment job's; a missing one: its default) on a
    scenario (piano_sim.world.Scenario; None: the paper's lengths). The paper's penalty r = -1 / (max step
    number); literal: no blocked-target update, no deadlock rule."""
    given = {f.name: values.get(f.name, default_of(f)) for f, _ in declared()}
    lengths = run_lengths(given, scenario)
    penalty = -1.0 / given["max_steps"]
    training = TrainingParams(blocked_penalty=penalty, cell_size=lengths.cell_size)
    intermediate = IntermediateParams(heading_cell=lengths.heading_cell)
    if given["literal"]:
        training = dataclasses.replace(training, blocked_target_update=False)
        intermediate = dataclasses.replace(intermediate, deadlock_rule=False)
    return RunConfig(episodes=given["episodes"], eval_episodes=given["eval_episodes"],
                     max_steps=given["max_steps"], seed=given["seed"], envs=given["envs"],
                     training_agent=given["training_agent"], intermediate_agent=given["intermediate_agent"],
                     learner=LearnerParams(penalty=penalty, sensor_range=lengths.sensor_range),
                     training=training, intermediate=intermediate, step_length=lengths.step_length)
