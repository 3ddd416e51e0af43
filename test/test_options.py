"""The run options are declared once (piano_training.options.RunOptions): the command line of
`piano train` / `piano run`, the keys of an experiment's runs and the nodes' ROS parameters are all
generated from it, so an option added there shows up everywhere it is declared for.
"""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from piano_bringup import cli
from piano_bringup.graph_plan import plan_graph
from piano_sim.world import load
from piano_training import experiment, options
from piano_training.options import (
    NodeParameter,
    Option,
    RunConfig,
    RunOptions,
    add_arguments,
    experiment_defaults,
    experiment_keys,
    node_parameters,
)


def _subparser(name: str) -> argparse.ArgumentParser:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))  # noqa: SLF001
    return sub.choices[name]


def _dests(parser: argparse.ArgumentParser) -> set[str]:
    return {a.dest for a in parser._actions if a.dest != "help"}  # noqa: SLF001


def test_piano_train_options_are_the_declarations_command_line_fields():
    assert _dests(_subparser("train")) == set(options.command_line_names())


def test_piano_run_has_every_run_option():
    assert set(options.command_line_names()) <= _dests(_subparser("run"))


def test_experiment_keys_are_the_declarations_experiment_fields():
    fields = {f.name for f in dataclasses.fields(RunOptions) if f.metadata["option"].experiment}
    assert experiment.RUN_KEYS == fields == experiment_keys()
    # the keys and defaults of before the declaration (old experiment folders resume by them)
    assert experiment.RUN_KEYS == {"name", "world", "seeds", "episodes", "max_steps", "eval_episodes",
                                   "eval_every", "training_agent", "intermediate_agent", "literal",
                                   "init_from", "in_table", "pictures"}
    assert experiment.RUN_DEFAULTS == {"seeds": [0], "episodes": 1000, "max_steps": 5000, "eval_episodes": 1,
                                       "eval_every": 0, "training_agent": "paper",
                                       "intermediate_agent": "paper", "literal": False, "init_from": None,
                                       "in_table": True, "pictures": True}


def test_defaults_are_the_declarations():
    args = _subparser("train").parse_args(["open"])
    config = cli.run_config(args)
    assert config == RunConfig(learner=config.learner, training=config.training,
                               intermediate=config.intermediate)
    for f in dataclasses.fields(RunOptions):
        if f.metadata["option"].command_line and f.name != "scenario":
            assert getattr(args, f.name) == options.default_of(f), f.name


def test_node_parameters_as_plan_graph_sets_them(tmp_path):
    args = _subparser("train").parse_args(["open", "--episodes", "3", "--max-steps", "40", "--seed", "2",
                                           "--envs", "2", "--literal", "--training-agent", "planner"])
    plan = plan_graph(load("open"), cli.run_config(args), tmp_path)
    by_name = {spec.name: spec.parameters for spec in plan.nodes}
    sim, corner = by_name["piano_sim"], by_name["corner0"]
    training, intermediate = by_name["training_agent"], by_name["intermediate_agent"]
    assert (sim["episodes"], sim["eval_episodes"], sim["max_steps"], sim["seed"], sim["envs"]) == \
        (3, 1, 40, 2, 2)
    assert (corner["max_steps"], corner["envs"]) == (40, 2)
    assert (training["mode"], training["seed"], training["max_steps"], training["literal"]) == \
        ("planner", 2, 40, True)
    assert (intermediate["mode"], intermediate["seed"], intermediate["literal"]) == ("paper", 2, True)


def test_an_added_option_shows_up_on_the_command_line_in_experiments_and_as_a_node_parameter():
    """One edit of the declaration: a new field is an argparse option, an experiment key with its
    default and check, and the ROS parameter of the nodes it names."""
    extended = dataclasses.make_dataclass(
        "Extended", [("frobnicate", int, options.option(7, "how hard to frobnicate (default 7)", minimum=1,
                                                         parameters=(NodeParameter("sim", "frob"),)))],
        bases=(RunOptions,))
    parser = argparse.ArgumentParser()
    add_arguments(parser, extended)
    assert "frobnicate" in _dests(parser)
    assert parser.parse_args(["open"]).frobnicate == 7
    assert parser.parse_args(["open", "--frobnicate", "3"]).frobnicate == 3
    with pytest.raises(SystemExit):
        parser.parse_args(["open", "--frobnicate", "0"])
    assert "frobnicate" in experiment_keys(extended)
    assert experiment_defaults(extended)["frobnicate"] == 7
    config = RunConfig()
    config.frobnicate = 5  # its use: here, the RunConfig field of the same name
    assert node_parameters(config, extended)["sim"]["frob"] == 5


def test_the_checks_are_the_same_on_both_surfaces(tmp_path, capsys):
    """--episodes -1 on the command line, episodes: -1 in an experiment's job: the same check."""
    with pytest.raises(SystemExit) as info:
        cli.main(["train", "open", "--episodes", "-1"])
    assert info.value.code == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.strip() == "piano train: argument --episodes: must be at least 0, got -1"
    bad = tmp_path / "bad.yaml"
    bad.write_text("runs:\n  - {name: a, world: open, episodes: -1}\n")
    run = experiment.load_config(bad)["runs"][0]
    with pytest.raises(ValueError) as info:  # the job fails (reported with its name; the others carry on)
        experiment.job_config({**run, "seed": 0}).validate()
    assert str(info.value) == "episodes: must be at least 0, got -1"
    bad.write_text("runs:\n  - {name: a, world: open, episodes: two}\n")
    run = experiment.load_config(bad)["runs"][0]
    with pytest.raises(TypeError, match="episodes: expected a whole number, got 'two'"):
        experiment.job_config({**run, "seed": 0}).validate()


def test_every_field_has_an_option_with_help():
    for f in dataclasses.fields(RunOptions):
        assert isinstance(f.metadata.get("option"), Option) and f.metadata["option"].help, f.name
        for p in f.metadata["option"].parameters:
            assert p.node in options.NODES, (f.name, p.node)
