"""The intermediate agent as a node: from the four proposals and the direction, the command.

A thin adapter of the intermediate agents (intermediate_agent.registry) to docs/interfaces.md: when it
has the four corners' proposals, the training agent's direction and the step record of t_k, it
chooses the joint action and publishes /piano/command (the four corners' actions, their push
angles and force), stamped t_k. It learns of the outcome from the next record (moved).
"""

from __future__ import annotations

import sys
from dataclasses import replace

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState

from piano_contract import codec, health, names, runtime
from piano_sim.physics import joint_action_table
from piano_sim.world import ObjectSpec, WorldError, load

from .params import IntermediateParams
from .registry import INTERMEDIATE_AGENTS, make_intermediate_agent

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
        mode = d(self, "mode", "paper", f"Intermediate agent: {', '.join(INTERMEDIATE_AGENTS)} "
                 "(as piano train --intermediate-agent).")
        self.proposal_timeout = d(self, "proposal_timeout", 2.0, "Wall seconds to wait for a corner's "
                                  "proposal before deciding without it (docs/faults.md).",
                                  float_range=(0.01, 3600.0))
        self.tables_in = d(self, "tables_in", "", "Tables (.npz of the agent's tables(); mode heading learns "
                           "some) to start from; empty = nothing learned yet.")
        self.tables_out = d(self, "tables_out", "", "Where to save the agent's tables (.npz) on the done "
                            "record and at shutdown; empty = do not save.")
        if mode not in INTERMEDIATE_AGENTS:
            raise runtime.ParameterError(f"parameter mode = {mode!r} refused: must be one of "
                                       f"{', '.join(INTERMEDIATE_AGENTS)}")
        runtime.refuse_changes(self, ["seed", "force", "literal", "scenario", "mode", "proposal_timeout",
                                    "tables_in", "tables_out"])
        spec = ObjectSpec()
        if scenario:
            try:
                spec = load(scenario).object
            except WorldError as exc:
                raise runtime.ParameterError(f"parameter scenario = {scenario!r} refused: {exc}") from None
        params = IntermediateParams()
        if literal:
            params = replace(params, deadlock_rule=False)
        table = joint_action_table(spec)
        self.corner_actions = table.corner_actions
        self.agent = make_intermediate_agent(mode, table, params, self.seed)
        if self.tables_in:
            try:
                self.agent.load_tables(runtime.read_tables_parameter("tables_in", self.tables_in))
            except ValueError as exc:
                if isinstance(exc, runtime.ParameterError):
                    raise
                raise runtime.ParameterError(f"parameter tables_in = {self.tables_in!r} refused: "
                                           f"{exc}") from None
        self.saved = False
        self.rejects = codec.Rejects(self.get_logger())

        qos = codec.STEP_QOS
        self.command_pub = self.create_publisher(JointState, names.COMMAND_TOPIC, qos)
        for i in range(4):
            self.create_subscription(JointState, names.proposal_topic(i), self._proposal_callback(i), qos)
        self.create_subscription(PoseStamped, names.DIRECTION_TOPIC, self._on_direction, qos)
        self.create_subscription(JointState, names.STEP_TOPIC, self._on_step, qos)
        self._command = codec.CommandWriter(self.force)
        self.proposals: dict[int, np.ndarray] = {}  # stamp -> (4, 4), rows filled as they come
        self.heard: dict[int, int] = {}  # stamp -> bit mask of corners heard
        self.directions: dict[int, float] = {}
        self.records: list[codec.StepRecord] = []
        self.prev_joint: int | None = None
        # Faults (docs/faults.md): a corner silent for proposal_timeout is decided without, until it speaks.
        self.health = health.Health(self, self.rejects)
        self.steady = health.steady_clock()
        self.silent: set[int] = set()
        self.last_decided = -1  # stamp of the last record answered (or passed): older messages are stale
        self.waiting_since: int | None = None  # steady ns since the head record waits for proposals
        self.create_timer(0.05, self._check_timeout, clock=self.steady)

    # -- inputs ----------------------------------------------------------------------------------
    def _proposal_callback(self, corner: int):
        topic = names.proposal_topic(corner)
        bit = 1 << corner

        def callback(msg: JointState) -> None:
            try:
                ns, values = codec.decode_proposal(msg)
            except codec.CodecError as exc:
                return self.rejects.reject(topic, str(exc))
            if corner in self.silent:
                self.silent.discard(corner)
                self._report_silent()
            if ns <= self.last_decided:
                return self.rejects.reject(topic,
                                           f"stamp {ns * 1e-9:.9f} s is of an observation already decided")
            rows = self.proposals.get(ns)
            if rows is None:
                rows = self.proposals[ns] = np.zeros((4, 4))
            rows[corner] = values
            self.heard[ns] = self.heard.get(ns, 0) | bit
            self._advance()

        return callback

    def _on_direction(self, msg: PoseStamped) -> None:
        try:
            ns, _, _, yaw = codec.decode_pose(msg)
        except codec.CodecError as exc:
            return self.rejects.reject(names.DIRECTION_TOPIC, str(exc))
        if ns <= self.last_decided:
            return self.rejects.reject(names.DIRECTION_TOPIC, f"stamp {ns * 1e-9:.9f} s is of an observation "
                                       "already decided")
        self.directions[ns] = yaw
        self._advance()

    def _on_step(self, msg: JointState) -> None:
        try:
            record = codec.decode_step(msg)
        except codec.CodecError as exc:
            return self.rejects.reject(names.STEP_TOPIC, str(exc))
        self.records.append(record)
        self._advance()

    # -- one observation -------------------------------------------------------------------------
    def _advance(self) -> None:
        agent = self.agent
        while self.records:
            r = self.records[0]
            ns = r.stamp
            if ns <= self.last_decided:
                self.records.pop(0)
                self.rejects.reject(names.STEP_TOPIC,
                                    f"stamp {ns * 1e-9:.9f} s is not after the last record's")
                continue
            live = 0b1111 & ~sum(1 << c for c in self.silent)
            if not r.final and ((self.heard.get(ns, 0) & live) != live or ns not in self.directions):
                if self.waiting_since is None:
                    self.waiting_since = self.steady.now().nanoseconds
                return
            self.waiting_since = None
            self.records.pop(0)
            self.last_decided = ns
            self._forget_before(ns)
            if r.step == 0:
                agent.learning = r.learning
                agent.begin_episode()
            elif self.prev_joint is not None:
                agent.observe(self.prev_joint, r.moved)
            self.prev_joint = None
            if r.final:
                if r.done:
                    self.save()
                continue
            agent.set_pose(r.x, r.y, r.theta)
            # A silent corner's row is all zeros: every action of its equal, its push chosen by the others.
            rows = self.proposals.pop(ns, None)
            if rows is None:
                rows = np.zeros((4, 4))
            heard = self.heard.pop(ns, 0)
            for c in range(4):
                if not heard & (1 << c):
                    rows[c] = 0.0
            joint = agent.choose(rows, self.directions.pop(ns), r.theta)
            self.prev_joint = joint
            self.command_pub.publish(self._command.fill(ns, self.corner_actions[joint].tolist()))

    def _forget_before(self, ns: int) -> None:
        for table in (self.proposals, self.heard, self.directions):
            for stamp in [t for t in table if t < ns]:
                del table[stamp]

    def _check_timeout(self) -> None:
        """Wall-clock timer: the head record waited proposal_timeout s with the direction in: decide."""
        if self.waiting_since is None or not self.records:
            return
        waited = (self.steady.now().nanoseconds - self.waiting_since) * 1e-9
        r = self.records[0]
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
        runtime.save_tables_file(self.tables_out, self.agent.tables())
        self.saved = True


def main(args=None) -> int:
    return runtime.run_node(IntermediateNode, names.INTERMEDIATE_NODE, args)


if __name__ == "__main__":
    sys.exit(main())
