"""A corner learning agent as a node (one per corner, parameter `corner`).

A thin adapter of learning_agents.qlearning.CornerLearner to docs/interfaces.md: on its scan of
observation t_k it publishes its bit; with the three peers' bits and the step record of t_k it
forms its state, learns from the previous step (its own action from /piano/command of t_{k-1}),
and, unless the record ends the episode, publishes its proposal (the Q-values of its 4 actions).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState, LaserScan

from piano_contract import codec, health, names, runtime

from .params import LearnerParams
from .qlearning import CornerLearner

BIG = 2**31 - 1


class CornerNode(Node):
    def __init__(self, corner: int | None = None, **kwargs):
        # The node name carries the corner, so read it before naming: from kwargs' overrides or args.
        super().__init__(kwargs.pop("node_name", None) or _default_name(corner, kwargs), **kwargs)
        d = runtime.declare
        self.corner = d(self, "corner", 0 if corner is None else corner, "Index of this corner, 0..3 "
                        "(counter-clockwise from (+a, +b)).", int_range=(0, 3))
        max_steps = d(self, "max_steps", 5000, "Max steps of an episode: the collision penalty is "
                      "-1 / max_steps (as piano train).", int_range=(1, BIG))
        self.tables_in = d(self, "tables_in", "", "Q table (.npy, shape (15552, 4)) to start from; empty = "
                           "initial values.")
        self.tables_out = d(self, "tables_out", "", "Where to save the Q table (.npy) on the done record "
                            "and at shutdown; empty = do not save.")
        self.checkpoint_every = d(self, "checkpoint_every", 10, "Save the Q table to tables_out every this "
                                  "many episodes (0 = only on the done record and at shutdown).",
                                  int_range=(0, BIG))
        self.bit_timeout = d(self, "bit_timeout", 1.0, "Wall seconds to wait for a peer's bit before "
                             "taking it as 0, or for a missed command before not learning from that step "
                             "(docs/faults.md; below the intermediate's proposal_timeout).",
                             float_range=(0.01, 3600.0))
        runtime.refuse_changes(self, ["corner", "max_steps", "tables_in", "tables_out", "checkpoint_every",
                                    "bit_timeout"])
        self.learner = CornerLearner(self.corner, LearnerParams(penalty=-1.0 / max_steps))
        if self.tables_in:
            _load_q(self.learner, self.tables_in)
            self.get_logger().info(f"corner {self.corner} starts from the Q table {self.tables_in}")
        self.rejects = codec.Rejects(self.get_logger())
        self.peers = [j for j in range(4) if j != self.corner]
        self.peer_mask = sum(1 << j for j in self.peers)

        qos = codec.STEP_QOS
        self.bit_pub = self.create_publisher(JointState, names.bit_topic(self.corner), qos)
        self.proposal_pub = self.create_publisher(JointState, names.proposal_topic(self.corner), qos)
        self.create_subscription(LaserScan, names.scan_topic(self.corner), self._on_scan, qos)
        for j in self.peers:
            self.create_subscription(JointState, names.bit_topic(j), self._bit_callback(j), qos)
        self.create_subscription(JointState, names.STEP_TOPIC, self._on_step, qos)
        self.create_subscription(JointState, names.COMMAND_TOPIC, self._on_command, qos)
        self._bit = codec.bit_writer(self.corner)
        self._proposal = codec.proposal_writer(self.corner)

        self.levels: dict[int, np.ndarray] = {}  # stamp -> own levels
        self.heard: dict[int, int] = {}  # stamp -> bit mask of the peers heard
        self.peer_or: dict[int, int] = {}  # stamp -> OR of peers' bits heard
        self.actions: dict[int, int] = {}  # stamp -> own executed action
        self.records: list[codec.StepRecord] = []  # pending, in arrival (= stamp) order
        self.prev: codec.StepRecord | None = None
        self.prev_state = -1
        self.saved = False
        # Faults (docs/faults.md): a peer silent for bit_timeout counts as bit 0 until it speaks again.
        self.health = health.Health(self, self.rejects)
        self.steady = health.steady_clock()
        self.silent: set[int] = set()
        self.last_done = -1  # stamp of the last record handled: older messages are stale
        self.waiting_since: int | None = None
        self.command_given_up = -1  # stamp of the command waited for bit_timeout s (docs/faults.md)
        self.create_timer(0.05, self._check_timeout, clock=self.steady)

    # -- inputs ----------------------------------------------------------------------------------
    def _on_scan(self, msg: LaserScan) -> None:
        try:
            ns, ranges = codec.decode_scan(msg)
        except codec.CodecError as exc:
            return self.rejects.reject(names.scan_topic(self.corner), str(exc))
        if ns <= self.last_done:
            return self.rejects.reject(names.scan_topic(self.corner),
                                       f"stamp {ns * 1e-9:.9f} s is of an observation already handled")
        levels = self.learner.levels(ranges)
        self.levels[ns] = levels
        self.bit_pub.publish(self._bit.fill(ns, (float(self.learner.own_bit(levels)),)))
        self._advance()

    def _bit_callback(self, peer: int):
        topic = names.bit_topic(peer)

        def callback(msg: JointState) -> None:
            try:
                ns, bit = codec.decode_bit(msg)
            except codec.CodecError as exc:
                return self.rejects.reject(topic, str(exc))
            if peer in self.silent:
                self.silent.discard(peer)
                self._report_silent()
            if ns <= self.last_done:
                return self.rejects.reject(topic,
                                           f"stamp {ns * 1e-9:.9f} s is of an observation already handled")
            self.heard[ns] = self.heard.get(ns, 0) | (1 << peer)
            self.peer_or[ns] = self.peer_or.get(ns, 0) | bit
            self._advance()

        return callback

    def _on_step(self, msg: JointState) -> None:
        try:
            record = codec.decode_step(msg)
        except codec.CodecError as exc:
            return self.rejects.reject(names.STEP_TOPIC, str(exc))
        self.records.append(record)
        self._advance()

    def _on_command(self, msg: JointState) -> None:
        try:
            ns, actions = codec.decode_command(msg)
        except codec.CodecError as exc:
            return self.rejects.reject(names.COMMAND_TOPIC, str(exc))
        self.actions[ns] = actions[self.corner]
        self._advance()

    # -- one observation -------------------------------------------------------------------------
    def _advance(self) -> None:
        while self.records:
            record = self.records[0]
            ns = record.stamp
            if ns <= self.last_done:
                self.records.pop(0)
                self.rejects.reject(names.STEP_TOPIC,
                                    f"stamp {ns * 1e-9:.9f} s is not after the last record's")
                continue
            if ns not in self.levels:
                if any(t > ns for t in self.levels):  # its scan was lost (joined late): skip the record
                    self.records.pop(0)
                    self.prev = None  # no learning across the gap
                    continue
                return
            live = self.peer_mask & ~sum(1 << c for c in self.silent)
            prev = self.prev
            learn = record.step > 0 and prev is not None and prev.learning
            if learn and prev.stamp not in self.actions and self._command_lost(prev.stamp):
                learn = False  # no learning across the gap
            if (self.heard.get(ns, 0) & live) != live or (learn and prev.stamp not in self.actions):
                if self.waiting_since is None:
                    self.waiting_since = self.steady.now().nanoseconds
                return
            self.waiting_since = None
            self.records.pop(0)
            self.last_done = ns
            learner = self.learner
            state = learner.state(self.levels.pop(ns), self.peer_or.pop(ns, 0))
            self.heard.pop(ns, None)
            self._forget_before(ns)
            if learn:
                learner.update(self.prev_state, self.actions[prev.stamp], state, collided=record.collided,
                               moved=record.moved)
            if prev is not None:
                self.actions.pop(prev.stamp, None)
            self.prev, self.prev_state = record, state
            if not record.final:
                self.proposal_pub.publish(self._proposal.fill(ns, learner.q[state]))
            if record.done:
                self.save()
            elif record.final and self.checkpoint_every and (record.episode + 1) % self.checkpoint_every == 0:
                self.save(checkpoint=record.episode)

    def _command_lost(self, stamp: int) -> bool:
        """The command of the observation at stamp will not come: a later one came (one topic,
        reliable, in order: a node that joined late missed it), or it was given up on in
        _check_timeout (the run's last record has no later command)."""
        return stamp == self.command_given_up or any(t > stamp for t in self.actions)

    def _forget_before(self, ns: int) -> None:
        for table in (self.levels, self.heard, self.peer_or):
            for stamp in [t for t in table if t < ns]:
                del table[stamp]
        prev = self.prev.stamp if self.prev is not None else ns
        for stamp in [t for t in self.actions if t < prev]:
            del self.actions[stamp]

    def _check_timeout(self) -> None:
        """Wall-clock timer: the head record waited bit_timeout s for peers' bits: count them as 0."""
        if self.waiting_since is None or not self.records:
            return
        waited = (self.steady.now().nanoseconds - self.waiting_since) * 1e-9
        r = self.records[0]
        if waited < self.bit_timeout or r.stamp not in self.levels:
            return
        heard = self.heard.get(r.stamp, 0)
        missing = [c for c in self.peers if not heard & (1 << c) and c not in self.silent]
        if missing:
            self.silent.update(missing)
            self.get_logger().warning(f"no bit from {', '.join(names.corner_node(c) for c in missing)} "
                                      f"for {waited:.1f} s: counted as 0 until it speaks again")
            self._report_silent()
        elif self.prev is not None and self.prev.stamp not in self.actions:
            self.command_given_up = self.prev.stamp
            self.get_logger().warning(f"no {names.COMMAND_TOPIC} for the observation at "
                                      f"{self.prev.stamp * 1e-9:.9f} s for {waited:.1f} s: "
                                      "not learning from that step")
        else:
            return
        self._advance()

    def _report_silent(self) -> None:
        who = ", ".join(names.corner_node(c) for c in sorted(self.silent))
        if who:
            self.health.set("bits", health.WARN, f"silent peer(s): {who}; their bits count as 0",
                            {"silent": who, "bit_timeout_s": f"{self.bit_timeout:g}"})
        else:
            self.health.set("bits", health.OK, "all three peers' bits heard", {"silent": ""})

    def save(self, checkpoint: int | None = None) -> None:
        if not self.tables_out:
            return
        path = Path(self.tables_out)
        if checkpoint is not None:  # periodic: beside tables_out, which holds only the final table
            path = path.with_name(path.stem + ".checkpoint.npy")
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npy")
        np.save(tmp, self.learner.q)
        tmp.replace(path)
        if checkpoint is not None:
            self.get_logger().info(f"checkpoint of corner {self.corner}'s Q table after episode "
                                   f"{checkpoint}: {path}", throttle_duration_sec=30.0)
            return
        if not self.saved:
            self.get_logger().info(f"saved the Q table of corner {self.corner} to {path}")
        self.saved = True


def _default_name(corner: int | None, kwargs) -> str:
    if corner is None:
        for p in kwargs.get("parameter_overrides", []) or []:
            if p.name == "corner" and isinstance(p.value, int):
                corner = p.value
    return names.corner_node(corner) if corner is not None else "corner_node"


def _load_q(learner: CornerLearner, path: str) -> None:
    try:
        table = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise runtime.ParameterError(f"parameter tables_in = {path!r} refused: cannot read a .npy table "
                                   f"({type(exc).__name__}: {exc})") from None
    try:
        learner.load_table(np.asarray(table, dtype=np.float64))
    except ValueError as exc:
        raise runtime.ParameterError(f"parameter tables_in = {path!r} refused: {exc}") from None


def main(args=None) -> int:
    return runtime.run_node(CornerNode, "corner_node", args)


if __name__ == "__main__":
    sys.exit(main())
