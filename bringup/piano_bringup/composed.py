"""The composed mode: every node class of the graph in this process, on one executor.

rclpy has no intra-process transport, so the messages still go through the middleware, but
with no process switch per message: the graph's lockstep runs several times faster. The
executor is rclpy's EventsExecutor (falling back to the SingleThreadedExecutor); never the
MultiThreadedExecutor (about 100x slower here, docs/BENCHMARKS.md).

Each node object is built as `Cls(context=..., parameter_overrides=[...], cli_args=[--ros-args -r
__node:=<name>])`: the very parameters the separate processes read from the params file.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .graph_plan import GraphPlan


def make_executor(context):
    """One EventsExecutor for every node of the run (SingleThreadedExecutor if unavailable)."""
    try:
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    except (ImportError, AttributeError):
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor(context=context)


def node_class(module: str, cls: str):
    return getattr(importlib.import_module(module), cls)


def compose(plan: GraphPlan, context) -> list:
    """Every node of the plan as an object of its class in this process (same parameters)."""
    from rclpy.parameter import Parameter

    from .graph_plan import GraphError

    nodes = []
    for spec in plan.nodes:
        kind = plan.kinds[spec.name]
        cls = node_class(kind.module, kind.cls)
        overrides = [Parameter(k, value=v) for k, v in {**plan.common, **spec.parameters}.items()]
        try:
            nodes.append(cls(context=context, parameter_overrides=overrides,
                             cli_args=["--ros-args", "-r", f"__node:={spec.name}"]))
        except Exception as exc:
            for node in nodes:
                node.destroy_node()
            raise GraphError(f"node {spec.name} ({kind.cls}) refused to start: {exc}") from None
    return nodes
