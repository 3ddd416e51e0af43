"""The training agent as a node: learns over the x-y grid from the observations, indicates a direction.

A thin adapter of training_agent.batch.TrainingBatch to docs/interfaces.md. Its grid is the extent of
/piano/map (transient local); on each observation it learns, copy by copy, from the step that led
there and publishes /piano/direction: each copy's indicated direction (NaN where the episode ended).
"""

from __future__ import annotations

import array
import math
import sys
from dataclasses import replace

import numpy as np
from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node

from piano_contract import codec, health, names, runtime
from piano_interfaces.msg import Direction, Observation

from .batch import TrainingBatch, warm_up
from .params import TrainingParams
from .registry import TRAINING_AGENTS
from .td import Grid

BIG = 2**31 - 1


class TrainingNode(Node):
    def __init__(self, **kwargs):
        super().__init__(kwargs.pop("node_name", names.TRAINING_NODE), **kwargs)
        d = runtime.declare
        self.mode = d(self, "mode", "paper", f"Training agent ({', '.join(TRAINING_AGENTS)}).")
        self.seed = d(self, "seed", 0, "Run seed (the same as the simulator's).", int_range=(0, BIG))
        max_steps = d(self, "max_steps", 5000, "Max steps of an episode: the blocked-step penalty is "
                      "-1 / max_steps (as piano train).", int_range=(1, BIG))
        cell_size = d(self, "cell_size", TrainingParams.cell_size, "Grid cell of the state (world units).",
                      float_range=(1e-6, 1e6))
        literal = d(self, "literal", False, "The paper as written: no update of the blocked target cell "
                    "(as piano train --literal).")
        self.envs = d(self, "envs", 1, "Copies of the world in the batch (as the simulator's envs): they all "
                      "learn into this agent's one set of tables.", int_range=(1, codec.MAX_COPIES))
        self.tables_in = d(self, "tables_in", "", "Tables (.npz of the agent's tables(), e.g. v) to start "
                           "from; empty = initial values.")
        self.tables_out = d(self, "tables_out", "", "Where to save the agent's tables (.npz) on the done "
                            "record and at shutdown; empty = do not save.")
        if self.mode not in TRAINING_AGENTS:
            raise runtime.ParameterError(f"parameter mode = {self.mode!r} refused: unknown training agent "
                                       f"(choose from {', '.join(TRAINING_AGENTS)})")
        self.params = TrainingParams(blocked_penalty=-1.0 / max_steps, cell_size=cell_size)
        if literal:
            self.params = replace(self.params, blocked_target_update=False)
        self.initial = runtime.read_tables_parameter("tables_in", self.tables_in) if self.tables_in else None
        runtime.refuse_changes(self, ["mode", "seed", "max_steps", "cell_size", "literal", "envs",
                                      "tables_in",
                                      "tables_out"])
        warm_up(self.mode, self.params, self.envs)  # before it spins: no first callback compiles
        self.agent = None  # made when the map (the grid's extent) arrives
        self.rejects = codec.Rejects(self.get_logger())
        self.health = health.Health(self, self.rejects)  # drop counts on /diagnostics (docs/faults.md)
        self.exit_code = 0
        qos = codec.STEP_QOS
        self.direction_pub = self.create_publisher(Direction, names.DIRECTION_TOPIC, qos)
        self.value_pub = self.create_publisher(OccupancyGrid, names.VALUE_TOPIC, codec.MAP_QOS)
        self.create_subscription(OccupancyGrid, names.MAP_TOPIC, self._on_map, codec.MAP_QOS)
        self.create_subscription(Observation, names.OBSERVATION_TOPIC, self._on_observation, qos, raw=True)
        self._direction = codec.DirectionWriter()
        self.pending: list[codec.ObservationBatch] = []  # observations that came before the map
        self.last_stamp = -1
        self.saved = False

    def _on_map(self, msg: OccupancyGrid) -> None:
        if self.agent is not None:
            return
        try:
            ox, oy, width, height, _ = codec.map_extent(msg)
        except codec.CodecError as exc:
            return self.rejects.reject(names.MAP_TOPIC, str(exc))
        grid = Grid(ox, oy, width, height, self.params.cell_size)
        batch = TrainingBatch(self.mode, grid, self.params, self.seed, self.envs)
        if self.initial is not None:
            try:
                batch.load_tables(self.initial)
            except ValueError as exc:
                self.get_logger().fatal(f"parameter tables_in = {self.tables_in!r} refused: {exc}")
                self.exit_code = 2
                self.context.try_shutdown()
                return
        self.batch = batch
        self.agent = batch.agent
        self.grid = grid
        for obs in self.pending:
            self._handle(obs)
        self.pending.clear()

    def _on_observation(self, msg: bytes) -> None:
        topic = names.OBSERVATION_TOPIC
        try:
            obs = codec.decode_observation_of(msg, self.envs)
        except codec.CodecError as exc:
            return self.rejects.reject(topic, str(exc))
        if obs.stamp <= self.last_stamp:
            return self.rejects.reject(topic, f"stamp {obs.stamp * 1e-9:.9f} s is not after the last "
                                       "observation's")
        self.last_stamp = obs.stamp
        if self.agent is None:
            self.pending.append(obs)
        else:
            self._handle(obs)

    def _handle(self, o: codec.ObservationBatch) -> None:
        final = o.final
        directions = self.batch.step(o.copy, o.step, o.x, o.y, o.reached, o.collided, o.moved, final,
                                     o.learning)
        self.direction_pub.publish(self._direction.encode(o.stamp, o.copy, directions))
        if final.any():
            self.publish_value(o.stamp)
        if o.done:
            self.save()

    def publish_value(self, stamp: int) -> None:
        """/piano/value: what the agent has learned, as an OccupancyGrid on its own grid (0..100)."""
        cells = value_cells(self.agent.tables())
        if cells is None:
            return
        msg = OccupancyGrid()
        msg.header.frame_id = names.MAP_FRAME
        codec.set_stamp(msg.header.stamp, stamp)
        codec.set_stamp(msg.info.map_load_time, stamp)
        msg.info.resolution = float(self.grid.cell_size)
        msg.info.height, msg.info.width = (int(n) for n in cells.shape)
        msg.info.origin.position.x, msg.info.origin.position.y = self.grid.origin_x, self.grid.origin_y
        msg.info.origin.orientation.w = 1.0
        msg.data = array.array("b", np.ascontiguousarray(cells, dtype=np.int8).tobytes())
        self.value_pub.publish(msg)

    def save(self) -> None:
        if not self.tables_out or self.agent is None:
            return
        runtime.save_tables_file(self.tables_out, self.agent.tables())
        if not self.saved:
            self.get_logger().info(f"saved the training agent's tables to {self.tables_out}")
        self.saved = True


def value_cells(tables: dict[str, np.ndarray], floor: float = 1e-12) -> np.ndarray | None:
    """Cells 0..100 (rows from the lowest y): log10 V scaled from `floor` to max V for the paper's
    agent; for the planner -1 never visited, 40 visited, 100 goal; None for other agents."""
    if "v" in tables:
        logv = np.log10(np.clip(tables["v"], floor, None))
        lo, hi = math.log10(floor), float(logv.max())
        return np.rint(100.0 * (logv - lo) / max(hi - lo, 1e-9)).astype(np.int8)
    if "visited" in tables and "goal" in tables:
        cells = np.where(tables["visited"], 40, -1)
        return np.where(tables["goal"], 100, cells).astype(np.int8)
    return None


def main(args=None) -> int:
    return runtime.run_node(TrainingNode, names.TRAINING_NODE, args)


if __name__ == "__main__":
    sys.exit(main())
