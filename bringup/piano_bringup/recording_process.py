"""The recorder and the viz node of a recorded run in one process, on one executor.

    ros2 run piano_bringup recorder_with_viz --ros-args --params-file recorder_params.yaml

`piano run` records a run with piano_recorder's RecorderNode and draws it with piano_sim's VizNode.
As two processes, each step message both read went out to two processes, and each of the viz node's
drawings of an observation (pose, footprint, rays, direction) crossed from one process into the other;
composed here, the drawings reach the recorder inside this process, and the graph has one process fewer
beside it (docs/BENCHMARKS.md, "Recording"). Each node reads its own section of the params file:
piano_recorder (the process's node name, or `-r __node:=...`) and piano_viz. Both take their input
messages with a timer, so the SingleThreadedExecutor, which skips their TakenByTimer groups, wakes for
their timers only. At the end (SIGINT, SIGTERM) the viz node draws what is still queued, then the
recorder takes everything and finishes the bag.

A bad parameter of either node is one line naming it and exit status 2; a bag that could not be written
is exit status 1, as recorder_node's.
"""

from __future__ import annotations

import sys

from piano_contract import names, runtime


def main(args: list[str] | None = None) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from piano_recorder.bag import BagError
    from piano_recorder.recorder_node import RecorderNode
    from piano_sim.viz_node import VizNode

    stop = runtime.StopSignals().install()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    recorder = viz = None
    status = 0
    try:
        recorder = RecorderNode()
        # A node-local remap: it takes precedence over the process's `__node` remap (the recorder's).
        viz = VizNode(cli_args=["--ros-args", "-r", f"__node:={names.VIZ_NODE}"])
        executor = SingleThreadedExecutor()
        executor.add_node(recorder)
        executor.add_node(viz)
        runtime.spin(executor, stop=stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except runtime.ParameterError as exc:
        print(f"{names.VIZ_NODE}: {exc}", file=sys.stderr)
        status = 2
    except (ValueError, BagError) as err:
        print(f"{names.RECORDER_NODE}: error: {err}", file=sys.stderr)
        status = 2
    finally:
        status = _finish(recorder, viz, status)
        rclpy.try_shutdown()
    return status


def _finish(recorder, viz, status: int) -> int:
    """The viz node's last drawings first (the recorder takes them), then the bag."""
    if viz is not None:
        try:
            viz.take()
        except Exception as err:  # noqa: BLE001 - the bag is finished whatever the drawing says
            print(f"{names.VIZ_NODE}: the observations still queued were not drawn: {err}", file=sys.stderr)
        viz.destroy_node()
    if recorder is not None:
        recorder.close()
        if recorder.failed and status == 0:
            status = 1
        recorder.destroy_node()
    return status


if __name__ == "__main__":
    sys.exit(main())
