"""What every node of the graph does the same way, apart from messages: validated read-only
parameters, tables files, the executor and the body of main() (docs/interfaces.md, "Nodes").
"""

from __future__ import annotations

from typing import Any

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult


# -- parameters --------------------------------------------------------------------------------------
class ParameterError(ValueError):
    """A node parameter that cannot be used; str() is one line naming it and the reason."""


def read_tables_parameter(name: str, path: str) -> dict[str, np.ndarray]:
    """The arrays of the .npz a node's tables parameter names; a ParameterError naming it if unreadable."""
    try:
        data = np.load(path, allow_pickle=False)
        if not hasattr(data, "files"):
            raise ValueError("not an .npz archive")
        with data:
            return {k: np.array(data[k]) for k in data.files}
    except (OSError, ValueError) as exc:
        raise ParameterError(f"parameter {name} = {path!r} refused: cannot read an .npz of tables "
                             f"({type(exc).__name__}: {exc})") from None


def save_tables_file(path: str, tables: dict[str, np.ndarray]) -> None:
    """Write a node's tables to an .npz at path, whole or not at all (a temporary file, renamed)."""
    from pathlib import Path

    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(target.name + ".tmp.npz")
    np.savez(tmp, **tables)
    tmp.replace(target)


def declare(node, name: str, default: Any, description: str, *, int_range: tuple[int, int] | None = None,
            float_range: tuple[float, float] | None = None) -> Any:
    """Declare a read-only-at-run-time parameter with a description (and range); return its value.

    A value of the wrong type or outside the range raises ParameterError naming the parameter.
    """
    descriptor = ParameterDescriptor(description=description)
    if int_range is not None:
        descriptor.integer_range = [IntegerRange(from_value=int_range[0], to_value=int_range[1], step=1)]
    if float_range is not None:
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(float_range[0]),
                                                              to_value=float(float_range[1]), step=0.0)]
    try:
        value = node.declare_parameter(name, default, descriptor).value
    except Exception as exc:  # noqa: BLE001 - rclpy raises several types; all mean "refused"
        given = node._parameter_overrides.get(name)  # noqa: SLF001 - to name the refused value
        shown = f" = {given.value!r}" if given is not None else ""
        expected = (f"an integer in {int_range[0]}..{int_range[1]}" if int_range else
                    f"a number in [{float_range[0]:g}, {float_range[1]:g}]" if float_range else
                    f"of type {type(default).__name__}")
        raise ParameterError(f"parameter {name}{shown} refused: must be {expected} "
                             f"({type(exc).__name__})") from None
    return value


def refuse_changes(node, owned: list[str]):
    """on-set-parameters callback: every parameter in owned is fixed once the node runs."""
    owned_set = set(owned)

    def callback(params) -> SetParametersResult:
        for p in params:
            if p.name in owned_set:
                return SetParametersResult(successful=False, reason=f"parameter {p.name} is fixed at start "
                                           "(restart the node to change it)")
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(callback)
    return callback


# -- executor ----------------------------------------------------------------------------------------
def make_executor():
    """rclpy's EventsExecutor, or the SingleThreadedExecutor when it cannot be made."""
    try:
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    except Exception:  # noqa: BLE001 - any failure: the standard executor works everywhere
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor()


def spin(executor, context=None) -> None:
    """Spin until the context shuts down. spin_once in a loop, not spin(): on this machine's Jazzy
    wheels EventsExecutor.spin() busy-waits (~50% of a core when idle) and ignores SIGINT/SIGTERM,
    while spin_once(timeout) sleeps when idle and returns once rclpy's signal handler shut down."""
    import rclpy

    while rclpy.ok(context=context):
        executor.spin_once(timeout_sec=0.2)


def run_node(factory, name: str, args=None, executor_factory=None) -> int:
    """The body of every node executable's main(): init, build the node, spin, shut down.

    A ParameterError is one fatal line and exit status 2; Ctrl-C and an external shutdown end
    quietly. A node may offer `save()` (called before it is destroyed: tables are saved at
    shutdown) and `exit_code` (the status it wants, e.g. after refusing a tables file).
    `executor_factory`: the executor to spin it on (default make_executor(): the EventsExecutor).
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = factory()
        executor = (executor_factory or make_executor)()
        executor.add_node(node)
        spin(executor)
    except ParameterError as exc:
        rclpy.logging.get_logger(name).fatal(str(exc))
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise  # a real error; when shut down by a signal during start-up, exit quietly
    finally:
        if node is not None:
            code = code or getattr(node, "exit_code", 0)
            if hasattr(node, "save"):
                node.save()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
