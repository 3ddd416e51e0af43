"""The intermediate agent as a node: from the four proposals and the direction, the command.

A thin adapter of intermediate_agent.batch.IntermediateBatch to docs/interfaces.md: when it has the
observation of t_k, the four corners' proposals and the training agent's direction of t_k, it takes
each corner's Q-values of the state it is in (its levels and the OR of its peers' bits), chooses the
joint action of every copy and publishes /piano/command (each corner's push and the bits it heard),
stamped t_k. It learns of the outcome from the next observation (moved).
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace

from rclpy.node import Node

from piano_contract import codec, health, names, runtime
from piano_interfaces.msg import Command, Direction, Observation, Proposal
from piano_sim.lengths import effective_lengths
from piano_sim.physics import joint_action_table
from piano_sim.world import ObjectSpec, WorldError, load

from .batch import IntermediateBatch
from .params import IntermediateParams
from .registry import INTERMEDIATE_AGENTS

BIG = 2**31 - 1


class IntermediateNode(Node):
    def __init__(self, **kwargs):
        super().__init__(kwargs.pop("node_name", names.INTERMEDIATE_NODE), **kwargs)
        d = runtime.declare
        self.seed = d(self, "seed", 0, "Run seed (the same as the simulator's).", int_range=(0, BIG))
        self.force = d(self, "force", 1.0, "Force magnitude f of each corner's push (effort of the command).",
                       float_range=(1e-9, 1e9))
        literal = d(self, "literal", False, "The paper as written: no deadlock rule "
                    "(as piano train --literal).")
        scenario = d(self, "scenario", "", "Scenario whose object (size) defines the joint actions; empty = "
                     "the paper's 40 x 20 rectangle.")
        step_length = d(self, "step_length", 0.0, "Centre translation of a unanimous push (world units), "
                        "which scales the joint actions; 0 = the scenario's (docs/worlds.md#lengths).",
                        float_range=(0.0, 1e6))
        heading_cell = d(self, "heading_cell", 0.0, "Cell (world units) of mode heading's learned crossings; "
                         "0 = the scenario's (the paper's object: 10).", float_range=(0.0, 1e6))
        mode = d(self, "mode", "paper", f"Intermediate agent: {', '.join(INTERMEDIATE_AGENTS)} "
                 "(as piano train --intermediate-agent).")
        self.proposal_timeout = d(self, "proposal_timeout", 2.0, "Wall seconds to wait for a corner's "
                                  "proposal before deciding without it (docs/faults.md).",
                                  float_range=(0.01, 3600.0))
        self.envs = d(self, "envs", 1, "Copies of the world in the batch (as the simulator's envs).",
                      int_range=(1, codec.MAX_COPIES))
        self.tables_in = d(self, "tables_in", "", "Tables (.npz of the agent's tables(); mode heading learns "
                           "some) to start from; empty = nothing learned yet.")
        self.tables_out = d(self, "tables_out", "", "Where to save the agent's tables (.npz) on the done "
                            "record and at shutdown; empty = do not save.")
        if mode not in INTERMEDIATE_AGENTS:
            raise runtime.ParameterError(f"parameter mode = {mode!r} refused: must be one of "
                                       f"{', '.join(INTERMEDIATE_AGENTS)}")
        runtime.refuse_changes(self, ["seed", "force", "literal", "scenario", "step_length", "heading_cell",
                                      "mode", "proposal_timeout", "envs", "tables_in", "tables_out"])
        world = None
        if scenario:
            try:
                world = load(scenario)
            except WorldError as exc:
                raise runtime.ParameterError(f"parameter scenario = {scenario!r} refused: {exc}") from None
        lengths = effective_lengths(world, step_length=step_length, heading_cell=heading_cell)
        params = replace(IntermediateParams(), heading_cell=lengths.heading_cell)
        if literal:
            params = replace(params, deadlock_rule=False)
        table = joint_action_table(world.object if world else ObjectSpec(), lengths.step_length)
        self.batch = IntermediateBatch(mode, table, params, self.seed, self.envs)
        self.agent = self.batch.agent
        if self.tables_in:
            try:
                self.batch.load_tables(runtime.read_tables_parameter("tables_in", self.tables_in))
            except ValueError as exc:
                if isinstance(exc, runtime.ParameterError):
                    raise
                raise runtime.ParameterError(f"parameter tables_in = {self.tables_in!r} refused: "
                                           f"{exc}") from None
        self.saved = False
        self.rejects = codec.Rejects(self.get_logger())

        qos = codec.STEP_QOS
        self.command_pub = self.create_publisher(Command, names.COMMAND_TOPIC, qos)
        for i in range(4):
            self.create_subscription(Proposal, names.proposal_topic(i), self._proposal_callback(i), qos,
                                     raw=True)
        self.create_subscription(Direction, names.DIRECTION_TOPIC, self._on_direction, qos, raw=True)
        self.create_subscription(Observation, names.OBSERVATION_TOPIC, self._on_observation, qos, raw=True)
        self._command = codec.CommandWriter(self.force)
        self.proposals: dict[int, list] = {}  # stamp -> [ProposalBatch or None] * 4
        self.heard: dict[int, int] = {}  # stamp -> bit mask of corners heard
        self.directions: dict[int, codec.DirectionBatch] = {}
        self.observations: list[codec.ObservationBatch] = []
        # Faults (docs/faults.md): a corner silent for proposal_timeout is decided without, until it speaks.
        self.health = health.Health(self, self.rejects)
        self.steady = health.steady_clock()  # the timer's; waits are read with time.monotonic_ns, its clock
        self.silent: set[int] = set()
        self.last_decided = -1  # stamp of the last observation answered: older messages are stale
        self.waiting_since: int | None = None  # steady ns since the head observation waits for proposals
        self.create_timer(0.05, self._check_timeout, clock=self.steady)

    # -- inputs ----------------------------------------------------------------------------------
    def _proposal_callback(self, corner: int):
        topic = names.proposal_topic(corner)
        bit = 1 << corner

        def callback(msg: bytes) -> None:
            try:
                proposal = codec.decode_proposal(msg)
            except codec.CodecError as exc:
                return self.rejects.reject(topic, str(exc))
            if proposal.corner != corner:
                return self.rejects.reject(topic, f"corner {proposal.corner} on corner {corner}'s topic")
            if corner in self.silent:
                self.silent.discard(corner)
                self._report_silent()
            ns = proposal.stamp
            if ns <= self.last_decided:
                return self.rejects.reject(topic,
                                           f"stamp {ns * 1e-9:.9f} s is of an observation already decided")
            self.proposals.setdefault(ns, [None] * 4)[corner] = proposal
            self.heard[ns] = self.heard.get(ns, 0) | bit
            self._advance()

        return callback

    def _on_direction(self, msg: bytes) -> None:
        try:
            direction = codec.decode_direction(msg)
        except codec.CodecError as exc:
            return self.rejects.reject(names.DIRECTION_TOPIC, str(exc))
        if direction.stamp <= self.last_decided:
            return self.rejects.reject(names.DIRECTION_TOPIC,
                                       f"stamp {direction.stamp * 1e-9:.9f} s is of an "
                                       "observation already decided")
        self.directions[direction.stamp] = direction
        self._advance()

    def _on_observation(self, msg: bytes) -> None:
        topic = names.OBSERVATION_TOPIC
        try:
            obs = codec.decode_observation_of(msg, self.envs)
        except codec.CodecError as exc:
            return self.rejects.reject(topic, str(exc))
        self.observations.append(obs)
        self._advance()

    # -- one observation -------------------------------------------------------------------------
    def _advance(self) -> None:
        while self.observations:
            o = self.observations[0]
            ns = o.stamp
            if ns <= self.last_decided:
                self.observations.pop(0)
                self.rejects.reject(names.OBSERVATION_TOPIC,
                                    f"stamp {ns * 1e-9:.9f} s is not after the last observation's")
                continue
            live = 0b1111 & ~sum(1 << c for c in self.silent)
            if (self.heard.get(ns, 0) & live) != live or ns not in self.directions:
                if self.waiting_since is None:
                    self.waiting_since = time.monotonic_ns()
                return
            direction = self.directions.pop(ns)
            proposals = self.proposals.pop(ns, [None] * 4)
            self.heard.pop(ns, None)
            if not all(codec.same_copies(x.copy, o.copy) for x in [direction, *proposals] if x is not None):
                self.rejects.reject(names.DIRECTION_TOPIC,
                                    f"the answers to the observation at {ns * 1e-9:.9f} s "
                                    "do not hold its copies")
                return
            self.waiting_since = None
            self.observations.pop(0)
            self.last_decided = ns
            self._forget_before(ns)
            self._decide(o, direction, proposals)

    def _decide(self, o: codec.ObservationBatch, direction: codec.DirectionBatch, proposals: list) -> None:
        # A silent corner: bit 0 and all-equal Q-values, its push chosen by the others.
        near, _, pushes = self.batch.decide(o.copy, o.step, o.moved, o.x, o.y, o.theta, o.final, o.learning,
                                            [None if p is None else (p.obstacle_near, p.q_clear, p.q_near)
                                             for p in proposals], direction.direction)
        self.command_pub.publish(self._command.encode(o.stamp, o.copy, pushes, near))
        if o.done:
            self.save()

    def _forget_before(self, ns: int) -> None:
        for table in (self.proposals, self.heard, self.directions):
            for stamp in [t for t in table if t < ns]:
                del table[stamp]

    def _check_timeout(self) -> None:
        """Wall-clock timer: the head observation waited proposal_timeout s with the direction in: decide."""
        if self.waiting_since is None or not self.observations:
            return
        waited = (time.monotonic_ns() - self.waiting_since) * 1e-9
        r = self.observations[0]
        if waited < self.proposal_timeout or r.stamp not in self.directions:
            return
        heard = self.heard.get(r.stamp, 0)
        missing = [c for c in range(4) if not heard & (1 << c) and c not in self.silent]
        if not missing:
            return
        self.silent.update(missing)
        self.get_logger().warning(f"no proposal from {', '.join(names.corner_node(c) for c in missing)} for "
                                  f"{waited:.1f} s (observation at {r.stamp * 1e-9:.9f} s): deciding without "
                                  "it until it speaks again")
        self._report_silent(r.stamp)
        self._advance()

    def _report_silent(self, stamp: int | None = None) -> None:
        if self.silent:
            who = ", ".join(names.corner_node(c) for c in sorted(self.silent))
            values = {"silent": who, "proposal_timeout_s": f"{self.proposal_timeout:g}"}
            if stamp is not None:
                values["since_stamp_ns"] = str(stamp)
            self.health.set("proposals", health.ERROR, f"silent corner(s): {who}; decided with all-equal "
                            "Q-values for them", values)
        else:
            self.health.set("proposals", health.OK, "all four corners propose", {"silent": ""})

    def save(self) -> None:
        """The agent's tables to tables_out (on the done record, and again at shutdown)."""
        if not self.tables_out:
            return
        if not self.saved:  # logged first: the bringup stops the node once the file is there
            self.get_logger().info(f"saving the intermediate agent's tables to {self.tables_out}")
        runtime.save_tables_file(self.tables_out, self.batch.tables())
        self.saved = True


def main(args=None) -> int:
    return runtime.run_node(IntermediateNode, names.INTERMEDIATE_NODE, args)


if __name__ == "__main__":
    sys.exit(main())
