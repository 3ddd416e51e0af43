"""A corner learning agent as a node (one per corner, parameter `corner`).

A thin adapter of learning_agents.batch.CornerBatch to docs/interfaces.md: on each observation (every
copy of the world at once) it publishes its proposal: its bit and the Q-values of its four pushes in
both states it can be in; on the command that answers it (each corner's push and every corner's bit)
it knows its state, learns from the previous step, and takes the next observation.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from rclpy.node import Node

from piano_contract import codec, health, names, runtime
from piano_contract.encoding import SENSOR_RANGE
from piano_interfaces.msg import Command, Observation, Proposal

from .batch import CornerBatch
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
        sensor_range = d(self, "sensor_range", 0.0, "Range (world units) the five levels divide "
                         "(docs/worlds.md#lengths); 0 = each observation's range_max, the simulator's.",
                         float_range=(0.0, 1e6))
        self.envs = d(self, "envs", 1, "Copies of the world in the batch (as the simulator's envs): they all "
                      "learn into this corner's one Q table.", int_range=(1, codec.MAX_COPIES))
        self.tables_in = d(self, "tables_in", "", "Q table (.npy, shape (15552, 4)) to start from; empty = "
                           "initial values.")
        self.tables_out = d(self, "tables_out", "", "Where to save the Q table (.npy) on the run's last "
                            "command and at shutdown; empty = do not save.")
        self.checkpoint_every = d(self, "checkpoint_every", 10, "Save the Q table to tables_out every this "
                                  "many episodes of copy 0 (0 = only at the end of the run and at shutdown).",
                                  int_range=(0, BIG))
        self.command_timeout = d(self, "command_timeout", 1.0, "Wall seconds to wait for the command of an "
                                 "observation once a later one is in, or for the run's last command, before "
                                 "not learning from that step (docs/faults.md).", float_range=(0.01, 3600.0))
        runtime.refuse_changes(self, ["corner", "max_steps", "sensor_range", "envs", "tables_in",
                                      "tables_out", "checkpoint_every", "command_timeout"])
        self.sensor_range = sensor_range  # 0: the observation's range_max
        self.learner = CornerLearner(self.corner, LearnerParams(penalty=-1.0 / max_steps,
                                                                sensor_range=sensor_range or SENSOR_RANGE))
        if self.tables_in:
            _load_q(self.learner, self.tables_in)
            self.get_logger().info(f"corner {self.corner} starts from the Q table {self.tables_in}")
        self.batch = CornerBatch(self.learner, self.envs)
        self.rejects = codec.Rejects(self.get_logger())
        self.health = health.Health(self, self.rejects)

        qos = codec.STEP_QOS
        self.proposal_pub = self.create_publisher(Proposal, names.proposal_topic(self.corner), qos)
        self.create_subscription(Observation, names.OBSERVATION_TOPIC, self._on_observation, qos, raw=True)
        self.create_subscription(Command, names.COMMAND_TOPIC, self._on_command, qos, raw=True)
        self._proposal = codec.ProposalWriter(self.corner)

        self.queue: list[codec.ObservationBatch] = []  # observations not yet proposed on, in stamp order
        self.proposed: codec.ObservationBatch | None = None  # the observation whose command is awaited
        self.last_stamp = -1  # of the last observation proposed on: older messages are stale
        self.decided = -1  # stamp of the latest command seen: observations up to it need no proposal
        self.saved = False
        self.steady = health.steady_clock()  # the timer's; waits are read with time.monotonic_ns, its clock
        self.waiting_since: int | None = None
        self.create_timer(0.05, self._check_timeout, clock=self.steady)

    # -- inputs ----------------------------------------------------------------------------------
    def _on_observation(self, msg: bytes) -> None:
        topic = names.OBSERVATION_TOPIC
        try:
            obs = codec.decode_observation_of(msg, self.envs)
        except codec.CodecError as exc:
            return self.rejects.reject(topic, str(exc))
        if obs.stamp <= self.decided:
            return  # decided without this corner already (it is catching up): nothing to answer
        if obs.stamp <= self.last_stamp or (self.queue and obs.stamp <= self.queue[-1].stamp):
            return self.rejects.reject(topic, f"stamp {obs.stamp * 1e-9:.9f} s is of an observation "
                                       "already handled")
        self.queue.append(obs)
        self._advance()

    def _on_command(self, msg: bytes) -> None:
        try:
            command = codec.decode_command(msg)
        except codec.CodecError as exc:
            return self.rejects.reject(names.COMMAND_TOPIC, str(exc))
        obs = self.proposed
        if obs is None or command.stamp != obs.stamp:
            if command.stamp > self.decided:  # of an observation decided without this corner: catch up
                self.decided = command.stamp
                self._skip_decided()
            return  # of an observation this corner did not propose on (it joined late, or gave up)
        if not codec.same_copies(command.copy, obs.copy):
            return self.rejects.reject(names.COMMAND_TOPIC, f"copies {command.copy.tolist()[:8]} are not "
                                       f"the observation's {obs.copy.tolist()[:8]}")
        self.batch.command(command.push, command.obstacle_near, obs.learning, obs.final)
        self.proposed, self.waiting_since = None, None
        self._after(obs)
        self._advance()

    def _skip_decided(self) -> None:
        """A command of an observation this corner has not answered yet: the intermediate agent decided
        it without this corner (it joined late, or fell behind). Drop the awaited and the queued
        observations decided so far (their commands are gone), learn nothing across the gap, go on
        with the first observation not decided yet."""
        obs = self.proposed
        skipped = [o for o in self.queue if o.stamp <= self.decided]
        if obs is not None and obs.stamp <= self.decided:
            skipped.insert(0, obs)
            self.proposed, self.waiting_since = None, None
        if not skipped:
            return
        self.queue = [o for o in self.queue if o.stamp > self.decided]
        self.batch.forget()
        self.get_logger().warning(f"{len(skipped)} observation(s) up to {self.decided * 1e-9:.9f} s were "
                                  "decided without this corner: skipped, not learning across the gap",
                                  throttle_duration_sec=5.0)
        self._advance()

    # -- one observation -------------------------------------------------------------------------
    def _advance(self) -> None:
        if self.proposed is not None or not self.queue:
            return
        obs = self.queue.pop(0)
        self.batch.observe(obs.copy, obs.ranges, self.sensor_range or obs.range_max, obs.step, obs.collided,
                           obs.moved, out=self._proposal.fields(len(obs.copy)))
        self.proposal_pub.publish(self._proposal.encode_fields(obs.stamp, obs.copy))
        self.proposed, self.last_stamp = obs, obs.stamp
        self.waiting_since = time.monotonic_ns()

    def _after(self, obs: codec.ObservationBatch) -> None:
        """Saves: at the end of the run, and every checkpoint_every episodes of copy 0."""
        if obs.done:
            self.save()
            return
        # Copy 0, when the batch holds it, is its first row (copies ascend).
        if not (self.checkpoint_every and obs.copy[0] == 0 and obs.learning[0] and obs.final[0]):
            return
        episode = int(obs.episode[0])
        if (episode + 1) % self.checkpoint_every == 0:
            self.save(checkpoint=episode)

    def _check_timeout(self) -> None:
        """Wall-clock timer: the awaited command is lost when a later observation is in (a node that joined
        late missed it) or, after the run's last observation, when it never comes: learn nothing from it."""
        obs = self.proposed
        if obs is None or self.waiting_since is None:
            return
        waited = (time.monotonic_ns() - self.waiting_since) * 1e-9
        if waited < self.command_timeout or not (self.queue or obs.done):
            return
        self.get_logger().warning(f"no {names.COMMAND_TOPIC} for the observation at {obs.stamp * 1e-9:.9f} s "
                                  f"for {waited:.1f} s: not learning from that step")
        self.batch.forget()
        self.proposed, self.waiting_since = None, None
        if obs.done:
            self.save()
        self._advance()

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
