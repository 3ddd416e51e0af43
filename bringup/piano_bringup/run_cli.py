"""`piano run SCENARIO`: the ROS 2 node graph on a scenario, as separate processes (or --composed).

  piano run SCENARIO [train options] [--composed] [--output DIR] [--startup-timeout S] ...

Takes the options of `piano train` (the same RunConfig) and writes the same outputs (metrics.csv,
summary.json, tables.npz, paths.npz), plus params.yaml and logs/<node>.log. Every node runs as
its own process (`ros2 run <pkg> <exe>` where the `ros2` command exists, else the executable
found through the ament index); --composed runs all the node classes in this process on one
executor instead, for speed.

ROS environment: a random free ROS_DOMAIN_ID in 1..101 unless ROS_DOMAIN_ID is set, and
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless it is set (runs never see each other).

Exit status: 0 on success; 1 when the graph fails (a node died: the message names it and its
log; the graph did not come up within --startup-timeout; it got stuck); 2 for a user error;
130 on Ctrl-C and 143 on SIGTERM, after every node was stopped.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from .cli_common import UserError, add_run_options, load_scenario, positive_int, run_config, summary_line

EXIT_GRAPH = 1


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that every `finally` (stopping the nodes) runs."""


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {value}")
    return value


def _copy_list(text: str) -> list[int] | str:
    """--record-copies: `all`, or copy indices 0..65535 separated by commas."""
    if text.strip() == "all":
        return "all"
    try:
        copies = [int(c) for c in text.split(",") if c.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected all or copy indices like 0,2, got {text!r}") from None
    if not copies or any(not 0 <= c <= 65535 for c in copies):
        raise argparse.ArgumentTypeError(f"expected all or copy indices 0..65535, got {text!r}")
    return copies


def add_commands(sub: argparse._SubParsersAction) -> None:
    run = sub.add_parser("run", help="run the ROS 2 node graph (separate processes, or --composed)",
                         description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_options(run)
    run.add_argument("--composed", action="store_true",
                     help="all nodes in this process on one executor (faster), instead of one process each")
    run.add_argument("--cpu-affinity", choices=["auto", "off"], default="auto",
                     help="auto (default): a recorded --composed run keeps one CPU for the graph and runs "
                     "the recorder and the viz node on the others (docs/recording.md); off: the "
                     "scheduler's choice")
    run.add_argument("--startup-timeout", type=_positive_float, default=180.0,
                     help="seconds to wait for every node and every topic match (default 180: a node "
                     "compiles its kernels before it joins, about a minute of CPU for the planner with "
                     "numba's cache cold)")
    run.add_argument("--step-timeout", type=_positive_float, default=30.0,
                     help="seconds without a step record before the run is declared stuck (default 30)")
    run.add_argument("--step-period", type=_positive_float, default=None,
                     help="sim time of one step in seconds (default 0.01)")
    run.add_argument("--trace", action="store_true",
                     help="also write trace.csv: every step's pose and joint action")
    record = run.add_mutually_exclusive_group()
    record.add_argument("--record", metavar="DIR", type=Path, default=None,
                        help="record the run to the rosbag2 MCAP bag folder DIR (default: <output>/bag; "
                        "docs/recording.md)")
    record.add_argument("--no-record", action="store_true", help="do not record the run")
    run.add_argument("--record-every", type=positive_int, default=1, metavar="N",
                     help="record the step-rate topics of every N-th episode only; the per-episode "
                     "statistics of every episode are kept (default 1: everything)")
    run.add_argument("--record-copies", metavar="C,C,...|all", type=_copy_list, default=None,
                     help="with --envs: the copies of the world the bag keeps in the step topics (default 0; "
                     "all: every copy)")
    run.add_argument("--respawn", action="store_true",
                     help="restart a corner learner that dies, from its last checkpoint (separate processes "
                     "only; docs/faults.md)")
    run.add_argument("--external", metavar="NODE",
                     help="do not start NODE (sim, corner0..corner3, training, intermediate): wait for an "
                     "outside process that speaks the contract; says the ROS domain and discovery range it "
                     "waits in and the ros2 run command that joins, and writes NODE's section in params.yaml "
                     "(docs/interfaces.md, Driving a real robot)")
    run.add_argument("--resume", metavar="DIR", type=Path,
                     help="continue an earlier run folder from the tables its nodes saved, running the "
                     "training episodes it had not done yet (on every copy; docs/faults.md)")
    run.add_argument("--config", help="a YAML file of option defaults (keys = long option names), or the "
                     "name of one in bringup/config (e.g. main); options given on the command line win")
    run.set_defaults(func=cmd_run, parser=run)


def cmd_run(args: argparse.Namespace) -> int:
    from .graph_plan import DEFAULT_STEP_PERIOD, GraphError
    from .graph_run import GraphOptions, run_graph

    if args.config:
        _apply_config(args, args.parser, args.config)
    scenario = load_scenario(args.scenario)
    config = run_config(args, scenario)
    if args.init is not None and not Path(args.init).exists():
        raise UserError(f"--init: {args.init}: file not found")
    output = args.output or Path("runs") / scenario.name
    from .faults import FaultError, external_node, resume_tables

    try:
        external = external_node(args.external)
        if args.respawn and args.composed:
            raise FaultError("--respawn restarts a node's process: it needs separate processes, not "
                             "--composed")
        if args.resume is not None:
            if args.init is not None:
                raise FaultError("--resume and --init exclude each other")
            from dataclasses import replace

            args.init, args.init_parts, done, notes = resume_tables(args.resume, Path(output), scenario.name)
            config = replace(config, episodes=max(0, config.episodes - done))
            each = " of each copy" if config.envs > 1 else ""
            _announce(f"resuming {args.resume} after {done} episodes{each}: {config.episodes} training "
                      f"episodes to go{each}{''.join('; ' + n for n in notes)}")
    except FaultError as exc:
        raise UserError(str(exc)) from None
    options = GraphOptions(composed=args.composed, startup_timeout=args.startup_timeout,
                           step_timeout=args.step_timeout, progress=not args.no_progress, trace=args.trace,
                           step_period=args.step_period or DEFAULT_STEP_PERIOD, announce=_announce,
                           record=None if args.no_record else (args.record or Path(output) / "bag"),
                           record_every=args.record_every, record_replace=args.record is None,
                           record_copies=args.record_copies,
                           cpu_affinity=args.cpu_affinity)
    options.respawn, options.external = args.respawn, external  # docs/faults.md
    previous = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, _on_sigterm)
    # Ctrl-C / SIGINT stop the run even when started in the background of a script, where the
    # shell hands SIGINT over ignored (and Python then installs no KeyboardInterrupt handler).
    previous_int = signal.getsignal(signal.SIGINT)
    signal.signal(signal.SIGINT, _on_sigint)
    try:
        summary = run_graph(scenario, config, output, init=args.init, init_parts=args.init_parts,
                            options=options)
    except GraphError as exc:
        print(f"piano run: {exc}", file=sys.stderr)
        return EXIT_GRAPH
    except _Terminated:
        print("piano run: terminated (SIGTERM); all nodes stopped", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("piano run: interrupted; all nodes stopped", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, previous_int)
    print(summary_line(summary, output).replace(" steps/s;", f" steps/s ({summary['mode']});"))
    if not args.no_pictures:
        from piano_training.pictures import run_pictures

        run_pictures(output, scenario)
    return 0


def config_path(name: str) -> Path:
    """A --config value: a YAML path, or the name of a file shipped in bringup/config."""
    path = Path(name)
    if path.suffix in (".yaml", ".yml") or path.exists():
        return path
    try:
        from ament_index_python.packages import get_package_share_directory

        shipped = Path(get_package_share_directory("piano_bringup")) / "config" / f"{name}.yaml"
    except (LookupError, ValueError):
        shipped = Path(__file__).resolve().parents[1] / "config" / f"{name}.yaml"
    if not shipped.exists():
        shipped = Path(__file__).resolve().parents[1] / "config" / f"{name}.yaml"
    return shipped


def _apply_config(args: argparse.Namespace, parser: argparse.ArgumentParser, name: str) -> None:
    """Option defaults from a YAML mapping; an option the user gave on the command line wins."""
    import yaml

    path = config_path(name)
    try:
        values = yaml.safe_load(path.read_text()) or {}
    except OSError as exc:
        raise UserError(f"--config: {path}: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise UserError(f"--config: {path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(values, dict):
        raise UserError(f"--config: {path}: expected a mapping of option names to values")
    actions = {a.dest: a for a in parser._actions if a.option_strings}
    for key, value in values.items():
        dest = str(key).replace("-", "_")
        action = actions.get(dest)
        if action is None or dest in ("config", "help"):
            raise UserError(f"--config: {path}: unknown option {key!r}")
        if getattr(args, dest) != action.default:
            continue  # given on the command line
        if action.type is not None and value is not None and not isinstance(value, bool):
            try:
                value = action.type(str(value))
            except (argparse.ArgumentTypeError, ValueError) as exc:
                raise UserError(f"--config: {path}: {key}: {exc}") from None
        elif action.nargs == 0 and not isinstance(value, bool):
            raise UserError(f"--config: {path}: {key}: expected true or false, got {value!r}")
        if action.choices is not None and value not in action.choices:
            raise UserError(f"--config: {path}: {key}: {value!r} is not one of {list(action.choices)}")
        setattr(args, dest, value)


def _announce(message: str) -> None:
    print(f"piano run: {message}", file=sys.stderr, flush=True)


def _on_sigterm(signum, frame) -> None:
    from .graph_run import raise_when_safe

    raise_when_safe(_Terminated())


def _on_sigint(signum, frame) -> None:
    from .graph_run import raise_when_safe

    raise_when_safe(KeyboardInterrupt())
