"""`piano`: the project's command line.

  piano check SCENARIO        what a scenario holds, and whether it can be used
  piano train SCENARIO        train and evaluate in one process, write metrics and tables

SCENARIO is a scenario YAML or the name of a shipped world (open, room, mouse, pteranodon,
rooms). A user error prints one line naming the file or option and exits with status 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import bag_cli, experiment_cli, plan_cli, plot_cli, run_cli
from .cli_common import EXIT_USAGE, UserError, add_run_options, load_scenario, run_config, summary_line

SUBCOMMANDS = (run_cli, plan_cli, plot_cli, experiment_cli, bag_cli)  # each adds its commands


# -- check ---------------------------------------------------------------------------------

def cmd_check(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    try:
        from piano_sim.check import check_scenario, format_report
    except ImportError:  # check.py is optional: the loader's validation already passed
        print(f"{scenario.path}: ok")
        return 0
    report = check_scenario(scenario)
    print(format_report(report))
    return 0 if getattr(report, "ok", True) else 1


# -- train ---------------------------------------------------------------------------------

def cmd_train(args: argparse.Namespace) -> int:
    from piano_training.tables import TablesError
    from piano_training.trainer import train

    scenario = load_scenario(args.scenario)
    config = run_config(args, scenario)
    output = args.output or Path("runs") / scenario.name
    try:
        summary = train(scenario, config, output, init=args.init, init_parts=args.init_parts,
                        progress=not args.no_progress)
    except TablesError as exc:
        raise UserError(str(exc)) from None
    print(summary_line(summary, output))
    if not args.no_pictures:
        from piano_training.pictures import run_pictures

        run_pictures(output, scenario)
    return 0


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
    for module in SUBCOMMANDS:
        module.add_commands(sub)
    # Listed here, parsed by piano_gym.baseline_rl (main hands it the arguments): importing the
    # Gymnasium environments costs about 1 s, which no other command should pay.
    sub.add_parser(BASELINE_RL, help="train a deep-RL baseline (stable-baselines3 PPO or DQN) on a world, "
                                     "through the Gymnasium environment (docs/gym.md)")
    return parser


BASELINE_RL = "baseline-rl"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == [BASELINE_RL]:
        from piano_gym.baseline_rl import main as baseline_rl

        return baseline_rl(argv[1:])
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
    sys.exit(main())
