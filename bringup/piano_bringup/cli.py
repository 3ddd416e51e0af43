"""`piano`: the project's command line.

  piano check SCENARIO        what a scenario holds, and whether it can be used
  piano train SCENARIO        train and evaluate in one process, write metrics and tables

SCENARIO is a scenario YAML or the name of a shipped world (open, room, mouse, pteranodon,
rooms). A user error prints one line naming the file or option and exits with status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

EXIT_USAGE = 2


class UserError(Exception):
    """A mistake of the user's: reported as one line, exit status 2."""


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _copies(text: str) -> int:
    """--envs: 1..65535 (copy indices travel as uint16)."""
    value = _positive_int(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"must be at most 65535, got {value}")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be at least 0, got {value}")
    return value


def _load_scenario(name: str):
    from piano_sim.world import WorldError, load

    try:
        return load(name)
    except WorldError as exc:
        raise UserError(str(exc)) from None


# -- check ---------------------------------------------------------------------------------

def cmd_check(args: argparse.Namespace) -> int:
    scenario = _load_scenario(args.scenario)
    try:
        from piano_sim.check import check_scenario, format_report
    except ImportError:  # check.py is optional: the loader's validation already passed
        print(f"{scenario.path}: ok")
        return 0
    report = check_scenario(scenario)
    print(format_report(report))
    return 0 if getattr(report, "ok", True) else 1


# -- train ---------------------------------------------------------------------------------

def add_run_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="scenario YAML, or a shipped world name")
    parser.add_argument("--episodes", type=_count, default=1000, help="training episodes (default 1000)")
    parser.add_argument("--eval-episodes", type=_count, default=1,
                        help="greedy evaluation episodes with learning off (default 1)")
    parser.add_argument("--max-steps", type=_positive_int, default=5000,
                        help="steps per episode (default 5000)")
    parser.add_argument("--seed", type=_count, default=0, help="seed of the tie-breaking generators")
    parser.add_argument("--envs", type=_copies, default=1,
                        help="copies of the world stepped together, all learning into the same tables; each "
                             "trains --episodes episodes, copy 0 then evaluates (default 1: the paper's "
                             "piano)")
    parser.add_argument("--output", "-o", type=Path, help="output folder (default runs/<scenario>)")
    parser.add_argument("--training-agent", default="paper",
                        help="training agent: paper, planner (default paper)")
    parser.add_argument("--intermediate-agent", default="paper",
                        help="intermediate agent: paper, tabu, heading (default paper)")
    parser.add_argument("--literal", action="store_true",
                        help="the paper's rules as written: no blocked-target update, no deadlock rule")
    parser.add_argument("--init", type=Path, help="start from a tables file (tables.npz of an earlier run)")
    parser.add_argument("--init-parts", choices=("all", "corners"), default="all",
                        help="what to load with --init: all tables, or only the four corners' Q tables")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-pictures", action="store_true", help="do not draw the run's pictures")


def run_config(args: argparse.Namespace):
    from dataclasses import replace

    from intermediate_agent.params import IntermediateParams
    from learning_agents.params import LearnerParams
    from piano_training.trainer import RunConfig
    from training_agent.params import TrainingParams
    from training_agent.registry import TRAINING_AGENTS

    if args.training_agent not in TRAINING_AGENTS:
        raise UserError(f"--training-agent: unknown agent {args.training_agent!r} "
                        f"(choose from {', '.join(TRAINING_AGENTS)})")
    from intermediate_agent.registry import INTERMEDIATE_AGENTS

    if args.intermediate_agent not in INTERMEDIATE_AGENTS:
        raise UserError(f"--intermediate-agent: unknown agent {args.intermediate_agent!r} "
                        f"(choose from {', '.join(INTERMEDIATE_AGENTS)})")
    penalty = -1.0 / args.max_steps  # the paper: r = -1 / (max step number)
    training = TrainingParams(blocked_penalty=penalty)
    intermediate = IntermediateParams()
    if args.literal:
        training = replace(training, blocked_target_update=False)
        intermediate = replace(intermediate, deadlock_rule=False)
    return RunConfig(episodes=args.episodes, eval_episodes=args.eval_episodes, max_steps=args.max_steps,
                     seed=args.seed, envs=args.envs, training_agent=args.training_agent,
                     intermediate_agent=args.intermediate_agent,
                     learner=LearnerParams(penalty=penalty), training=training, intermediate=intermediate)


def cmd_train(args: argparse.Namespace) -> int:
    from piano_training.tables import TablesError
    from piano_training.trainer import train

    scenario = _load_scenario(args.scenario)
    config = run_config(args)
    output = args.output or Path("runs") / scenario.name
    try:
        summary = train(scenario, config, output, init=args.init, init_parts=args.init_parts,
                        progress=not args.no_progress)
    except TablesError as exc:
        raise UserError(str(exc)) from None
    print(_summary_line(summary, output))
    if not args.no_pictures:
        from piano_training.pictures import run_pictures

        run_pictures(output, scenario)
    return 0


def _summary_line(summary: dict, output: Path) -> str:
    first = summary["first_success_episode"]
    lengths = summary["eval_path_length"]
    return (f"{summary['scenario']}: {summary['successes']}/{summary['episodes']} training episodes reached "
            f"the goal (first: {first if first is not None else 'never'}); evaluation reached "
            f"{summary['eval_reached']}/{summary['eval_episodes']}"
            f"{f', path {lengths[0]:.0f}' if lengths else ''}; {summary['steps_per_s']} steps/s; "
            f"wrote {output}/")


# -- main ----------------------------------------------------------------------------------

class _Parser(argparse.ArgumentParser):
    """Usage errors as one line (`piano train: argument --episodes: ...`), exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"{self.prog}: {message}", file=sys.stderr)
        sys.exit(EXIT_USAGE)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="piano",
                                     description="The piano mover: hierarchical multi-agent RL.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    check = sub.add_parser("check", help="check a scenario and print what it holds")
    check.add_argument("scenario", help="scenario YAML, or a shipped world name")
    check.set_defaults(func=cmd_check)
    train = sub.add_parser("train", help="train and evaluate in one process")
    add_run_options(train)
    train.set_defaults(func=cmd_train)
    for extra in _extra_commands():
        extra(sub)
    return parser


def _extra_commands() -> list[Callable[[argparse._SubParsersAction], None]]:
    """Subcommands contributed by other modules (run, plan, plot, ...), when they exist."""
    adders = []
    for module_name in ("piano_bringup.run_cli", "piano_bringup.plan_cli", "piano_bringup.plot_cli",
                        "piano_bringup.experiment_cli", "piano_bringup.bag_cli"):
        try:
            module = __import__(module_name, fromlist=["add_commands"])
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue
        adders.append(module.add_commands)
    return adders


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"piano {args.command}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"piano {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    # Run through the package's module, so subcommand modules share this module's UserError.
    from piano_bringup.cli import main as package_main

    sys.exit(package_main())
