"""What the `piano` command and its subcommand modules share: the user error and its exit status,
argument types, loading a scenario, and the options of a run (generated from
piano_training.options.RunOptions, the one declaration of them).
"""

from __future__ import annotations

import argparse
from pathlib import Path

EXIT_USAGE = 2


class UserError(Exception):
    """A mistake of the user's: reported as one line, exit status 2."""


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be at least 0, got {value}")
    return value


def load_scenario(name: str):
    from piano_sim.world import WorldError, load

    try:
        return load(name)
    except WorldError as exc:
        raise UserError(str(exc)) from None


def add_run_options(parser: argparse.ArgumentParser) -> None:
    """The options of `piano train` and `piano run`: RunOptions' command-line fields."""
    from piano_training.options import add_arguments

    add_arguments(parser)


def run_config(args: argparse.Namespace, scenario=None):
    """The RunConfig of the parsed options on the scenario (its lengths, unless the command line gives
    them: the command line wins); an agent that does not exist, or a length that cannot work with the
    scenario's object, is a one-line UserError."""
    from piano_training.options import flag_of, length_problem, run_config, unknown_choice

    values = vars(args)
    unknown = unknown_choice(values)
    if unknown is not None:
        name, option, value, choices = unknown
        raise UserError(f"{flag_of(name)}: unknown {option.what} {value!r} "
                        f"(choose from {', '.join(choices)})")
    problem = length_problem(values, scenario) if scenario is not None else None
    if problem is not None:
        raise UserError(problem)
    return run_config(values, scenario)


def summary_line(summary: dict, output: Path) -> str:
    first = summary["first_success_episode"]
    lengths = summary["eval_path_length"]
    return (f"{summary['scenario']}: {summary['successes']}/{summary['episodes']} training episodes reached "
            f"the goal (first: {first if first is not None else 'never'}); evaluation reached "
            f"{summary['eval_reached']}/{summary['eval_episodes']}"
            f"{f', path {lengths[0]:.2f}' if lengths else ''}; {summary['steps_per_s']} steps/s; "
            f"wrote {output}/")
