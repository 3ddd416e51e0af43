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


# Parameters rclpy's Node declares itself that are fixed all the same: use_sim_time is read when a node
# starts (its timers, the recorder's receive stamps, the bringup's checks); flipped at run time it would
# change the clock under a running node. rclpy's TimeSource applies it in an on-set callback of its own,
# registered before ours; rclpy calls the callbacks last-added first, so ours refuses before it acts.
FIXED_RCLPY_PARAMETERS = ("use_sim_time",)


def refuse_changes(node, owned: list[str]):
    """on-set-parameters callback: every parameter in owned, and use_sim_time, is fixed once the node
    runs (`ros2 param set` gets successful = false and the reason)."""
    owned_set = set(owned) | set(FIXED_RCLPY_PARAMETERS)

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


class StopSignals:
    """SIGINT and SIGTERM as a request to stop spinning, not as an exception.

    rclpy's own handlers shut the context down at once and let Python raise KeyboardInterrupt wherever
    the main thread is, most often inside a callback: the EventsExecutor then logs an empty FATAL line
    (`Exception in 'timers' callback: `) and the node's last words (the save at shutdown) are logged on
    a context already invalid (`Failed to publish log message to rosout`). Here a signal only sets
    `signum`; the spin loop sees it within its timeout and the node saves and shuts down in order, with
    the context still valid. Installed on the main thread only (elsewhere a no-op); `restore()` puts
    back the handlers it replaced, `ignore()` ignores both signals from then on.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self._saved: dict[int, Any] = {}

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def __call__(self, signum, frame) -> None:
        if self.signum is None:
            self.signum = signum

    def install(self) -> StopSignals:
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._saved[sig] = signal.signal(sig, self)
        return self

    def ignore(self) -> None:
        """SIG_IGN for both, where installed: run_node's end. The process is about to exit; a second
        signal (Ctrl-C again, or the bringup's SIGINT after the terminal's) must not end it by the signal
        (status -2 instead of the node's): Python's finalization puts SIG_DFL back for a signal it handles,
        but leaves an ignored one ignored."""
        import signal

        for sig in self._saved:
            signal.signal(sig, signal.SIG_IGN)

    def restore(self) -> None:
        import signal

        for sig, handler in self._saved.items():
            signal.signal(sig, handler)
        self._saved.clear()


def spin_slice(executor, seconds: float) -> None:
    """Run every callback that comes within `seconds` without returning to Python between them: a step
    brings a node several messages, and spin_once's return for each cost the composed graph 10-30% of its
    speed (docs/BENCHMARKS.md). spin_until_future_complete of a future nothing completes, a new one each
    slice (rclpy's Python executors add a done callback to the future at every call)."""
    from rclpy.task import Future

    executor.spin_until_future_complete(Future(), timeout_sec=seconds)


def spin(executor, context=None, stop: StopSignals | None = None) -> None:
    """Spin until the context shuts down (or `stop` is requested), in slices of 0.2 s (spin_slice). Not
    spin(): on this machine's Jazzy wheels EventsExecutor.spin() busy-waits (~50% of a core when idle)
    and ignores SIGINT/SIGTERM, while a slice sleeps when idle and returns within its timeout.

    A context shut down while the executor builds its wait set (rclpy's own signal handler, in a process
    without `stop`, between the check above and the wait) makes rclpy raise RCLError ("the given
    context is not valid"): that is the ExternalShutdownException it is, and the caller's shutdown path
    runs (the recorder, on SIGTERM, once exited 1 with that traceback instead of finishing its bag)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.impl.implementation_singleton import rclpy_implementation

    while rclpy.ok(context=context) and not (stop is not None and stop.requested):
        try:
            spin_slice(executor, 0.2)
        except rclpy_implementation.RCLError:
            if rclpy.ok(context=context):
                raise
            raise ExternalShutdownException() from None


SHUTDOWN_DEADLINE = 2.0  # s from the end of the spin (tables saved) to the process's exit, at most


def _bounded_exit(name: str, deadline: float, code_of):
    """Arm two watchdogs for the teardown of a node (destroying it, the executor, the context; then the
    interpreter's own exit), which must not hang: once, on SIGINT, the training node spun at 100% of a
    core inside destroy_node (the EventsExecutor's event handling), never exiting. After `deadline` s a
    Python thread says so in one line and ends the process with the status it was to exit with; should
    that thread not get to run (the hang holding the GIL), faulthandler's C thread ends it 1 s later
    (status 1, with the stacks of the threads: a hang worth reporting). Returns the Python timer."""
    import faulthandler
    import os
    import sys
    import threading

    def expire() -> None:
        print(f"[{name}] shutdown took more than {deadline:g} s: exiting without finishing it",
              file=sys.stderr, flush=True)
        try:
            sys.stdout.flush()
        finally:
            os._exit(code_of())

    timer = threading.Timer(deadline, expire)
    timer.daemon = True
    timer.start()
    faulthandler.dump_traceback_later(deadline + 1.0, exit=True)
    return timer


def run_node(factory, name: str, args=None, executor_factory=None, *,
             shutdown_deadline: float = SHUTDOWN_DEADLINE, exit_process: bool = True) -> int:
    """The body of every node executable's main(): init, build the node, spin, save, shut down.

    A ParameterError is one fatal line and exit status 2; SIGINT, SIGTERM and an external shutdown end
    quietly (no FATAL line, no traceback). A node may offer `save()` (called when the spin ends, with the
    context still valid, before the node is destroyed: tables are saved at shutdown) and `exit_code` (the
    status it wants, e.g. after refusing a tables file). From the end of the spin the process exits
    within `shutdown_deadline` s, whatever the teardown does (_bounded_exit). With `exit_process` (the
    node executables) the process then ends at once with os._exit(status), stdio flushed: once the
    context is shut down (rclpy's logging finished with it) nothing is left to do, and the interpreter's
    own finalization (about half a second here, and a place where an executor's destructor could hang
    beyond any watchdog) is skipped. Otherwise the status is returned.
    `executor_factory`: the executor to spin it on (default make_executor(): the EventsExecutor).
    """
    import traceback

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    stop = StopSignals().install()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = executor = None
    code = 0
    try:
        node = factory()
        if not stop.requested:  # a signal during start-up: no spin, the same orderly end
            executor = (executor_factory or make_executor)()
            executor.add_node(node)
            spin(executor, stop=stop)
    except ParameterError as exc:
        rclpy.logging.get_logger(name).fatal(str(exc))
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok() and not stop.requested:  # a real error; when stopped during start-up, exit quietly
            code = 1
            if not exit_process:
                raise
            traceback.print_exc()  # as Python would, before the os._exit below
    finally:
        code = code or getattr(node, "exit_code", 0)
        try:
            if node is not None and hasattr(node, "save"):
                node.save()
        finally:
            watchdog = _bounded_exit(name, shutdown_deadline, lambda: code)
            _teardown(executor, node)
            if exit_process:
                stop.ignore()
                _exit_now(code)
            _disarm(watchdog)
            stop.restore()
    return code


def _disarm(timer) -> None:
    """The teardown is over and this process goes on (exit_process false): no watchdog may end it."""
    import faulthandler

    timer.cancel()
    faulthandler.cancel_dump_traceback_later()


def _exit_now(code: int) -> None:
    import os
    import sys

    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # closed or gone: nothing more to say
            pass
    os._exit(code)


def _teardown(executor, node) -> None:
    """The executor first (it lets go of the node's entities), then the node, then the context."""
    import rclpy

    if executor is not None:
        try:
            executor.shutdown(timeout_sec=1.0)
        except Exception:  # noqa: BLE001 - an executor that cannot shut down is dropped all the same
            pass
    if node is not None:
        node.destroy_node()
    rclpy.try_shutdown()
