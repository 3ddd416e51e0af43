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

from .cli import UserError, _load_scenario, add_run_options, run_config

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


def add_commands(sub: argparse._SubParsersAction) -> None:
    run = sub.add_parser("run", help="run the ROS 2 node graph (separate processes, or --composed)",
                         description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_options(run)
    run.add_argument("--composed", action="store_true",
                     help="all nodes in this process on one executor (faster), instead of one process each")
    run.add_argument("--startup-timeout", type=_positive_float, default=60.0,
                     help="seconds to wait for every node and every topic match (default 60)")
    run.add_argument("--step-timeout", type=_positive_float, default=30.0,
                     help="seconds without a step record before the run is declared stuck (default 30)")
    run.add_argument("--step-period", type=_positive_float, default=None,
                     help="sim time of one step in seconds (default 0.01)")
    run.add_argument("--trace", action="store_true",
                     help="also write trace.csv: every step's pose and joint action")
    run.set_defaults(func=cmd_run)


def cmd_run(args: argparse.Namespace) -> int:
    from .graph_run import DEFAULT_STEP_PERIOD, GraphError, GraphOptions, run_graph

    scenario = _load_scenario(args.scenario)
    config = run_config(args)
    if args.init is not None and not Path(args.init).exists():
        raise UserError(f"--init: {args.init}: file not found")
    output = args.output or Path("runs") / scenario.name
    options = GraphOptions(composed=args.composed, startup_timeout=args.startup_timeout,
                           step_timeout=args.step_timeout, progress=not args.no_progress, trace=args.trace,
                           step_period=args.step_period or DEFAULT_STEP_PERIOD)
    previous = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, _on_sigterm)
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
    from .cli import _summary_line

    print(_summary_line(summary, output).replace(" steps/s;", f" steps/s ({summary['mode']});"))
    return 0


def _on_sigterm(signum, frame) -> None:
    raise _Terminated()
