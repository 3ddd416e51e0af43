"""The recorder and the viz node of a recorded run in one process (`recording_sidecar`).

    recording_sidecar --ros-args --params-file recorder_params.yaml

The params file has a section per node (`/piano_recorder`, `/piano_viz`); the nodes keep their
own names. One process is one DDS participant: the graph's publishers deliver the scans and the
step record, which both nodes read, once instead of twice (docs/BENCHMARKS.md "Recording").
Exit status as the recorder's: 2 for a bad parameter, 1 when the bag could not be written.
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException

from piano_interfaces import codec, names
from piano_recorder.bag import BagError
from piano_recorder.recorder_node import RecorderNode
from piano_sim.viz_node import VizNode


def main(args: list[str] | None = None) -> int:
    rclpy.init(args=args)
    recorder = viz = None
    status = 0
    try:
        recorder = RecorderNode()
        viz = VizNode()
        executor = codec.make_executor()
        executor.add_node(recorder)
        executor.add_node(viz)
        codec.spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except codec.ParameterError as exc:
        rclpy.logging.get_logger(names.VIZ_NODE).fatal(str(exc))
        status = 2
    except (ValueError, BagError) as exc:
        print(f"recording_sidecar: error: {exc}", file=sys.stderr)
        status = 2
    finally:
        if recorder is not None:
            recorder.close()  # the bag is finished whatever stopped the process
            if recorder.failed and not status:
                status = 1
            recorder.destroy_node()
        if viz is not None:
            viz.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
