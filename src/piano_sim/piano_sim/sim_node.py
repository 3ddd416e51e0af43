"""The simulator node: owns sim time, publishes observations, steps in lockstep with /piano/command.

A thin adapter of piano_sim.vec_env.VecPianoEnv (N copies of piano_sim.env.PianoEnv) to the
contract of docs/interfaces.md. It publishes the map once (transient local), waits for /piano/start,
then publishes observation 0 of every copy in one piano_interfaces/Observation and, each time the
command stamped with the current observation arrives, steps the copies and publishes the next one.
Episodes follow one another per copy (training on every copy, then evaluation on copy 0); the last
observation of the run has done = true. /clock advances every clock_period of sim time.

With `recorder_lead` N > 0 (a recorded `piano run` sets it) the next observation is held while it is
more than N steps ahead of the newest one the recorder reports taken (/piano/recorder/taken), at most
`recorder_wait` s: the writers keep only the last 1,000 samples a reader has not acknowledged, so a
recorder starved for CPU would otherwise lose what they drop (docs/recording.md).
"""

from __future__ import annotations

import sys
import time

from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from piano_contract import codec, health, names, runtime
from piano_interfaces.msg import Command, Observation

from .params import scenario_sim_params
from .vec_env import VecPianoEnv
from .world import WorldError, load

BIG = 2**31 - 1


class SimNode(Node):
    def __init__(self, **kwargs):
        super().__init__(names.SIM_NODE, **kwargs)
        d = runtime.declare
        scenario = d(self, "scenario", "", "Scenario YAML path, or a shipped world name (open, room, mouse, "
                     "pteranodon, rooms). Required.")
        self.episodes = d(self, "episodes", 1000, "Training episodes (learning on).", int_range=(0, BIG))
        self.eval_episodes = d(self, "eval_episodes", 1, "Evaluation episodes after training (learning off).",
                               int_range=(0, BIG))
        max_steps = d(self, "max_steps", 5000, "Steps after which an episode is truncated.",
                      int_range=(1, BIG))
        self.seed = d(self, "seed", 0, "Run seed; episode e of copy c is reset with seed + c * (episodes + "
                      "eval_episodes) + e.", int_range=(0, BIG))
        step_period = d(self, "step_period", 0.1, "Sim time of one step in seconds: observation k is "
                        "stamped k * step_period.", float_range=(1e-6, 3600.0))
        step_length = d(self, "step_length", 0.0, "Centre translation of a unanimous push (world units); "
                        "0 = the scenario's (its object's scale of the paper's 4, docs/worlds.md#lengths).",
                        float_range=(0.0, 1e6))
        sensor_range = d(self, "sensor_range", 0.0, "Range of the corners' rays (world units), the "
                         "observation's range_max; 0 = the scenario's (the paper's 30 scaled).",
                         float_range=(0.0, 1e6))
        self.envs = d(self, "envs", 1, "Copies of the world stepped together (the batch); each trains "
                      "`episodes` episodes, copy 0 then evaluates.", int_range=(1, codec.MAX_COPIES))
        clock_period = d(self, "clock_period", 1.0, "Sim time between two /clock messages, s (0 = one per "
                         "observation): /clock is for logs and timers, nodes match messages by stamp.",
                         float_range=(0.0, 3600.0))
        self.recorder_lead = d(self, "recorder_lead", 0, f"Flow control for a recorder: hold the next "
                               f"observation while it is more than this many steps ahead of the newest one "
                               f"the recorder has taken ({names.RECORDER_TAKEN_TOPIC}); 0 = never hold.",
                               int_range=(0, BIG))
        self.recorder_wait = d(self, "recorder_wait", 10.0, "Longest wall time (s) an observation is held "
                               "for the recorder; then it goes out and the run goes on.",
                               float_range=(0.01, 3600.0))
        if not scenario:
            raise runtime.ParameterError("parameter scenario refused: empty (give a scenario YAML or a "
                                         "shipped world name)")
        if self.episodes + self.eval_episodes < 1:
            raise runtime.ParameterError("parameters episodes and eval_episodes refused: the run needs at "
                                         "least one episode")
        try:
            self.scenario = load(scenario)
        except WorldError as exc:
            raise runtime.ParameterError(f"parameter scenario = {scenario!r} refused: {exc}") from None
        runtime.refuse_changes(self, ["scenario", "episodes", "eval_episodes", "max_steps", "seed",
                                      "step_period", "step_length", "sensor_range", "envs", "clock_period",
                                      "recorder_lead", "recorder_wait"])
        params = scenario_sim_params(self.scenario, max_steps, step_length=step_length,
                                     sensor_range=sensor_range)
        self.vec = VecPianoEnv(self.scenario, params, self.envs, self.episodes, self.eval_episodes, self.seed)
        self.period = codec.period_ns(step_period)
        self.clock_every = codec.period_ns(clock_period)
        self.rejects = codec.Rejects(self.get_logger())
        self.health = health.Health(self, self.rejects)  # drop counts on /diagnostics (docs/faults.md)

        qos = codec.STEP_QOS
        self.map_pub = self.create_publisher(OccupancyGrid, names.MAP_TOPIC, codec.MAP_QOS)
        self.clock_pub = self.create_publisher(Clock, names.CLOCK_TOPIC, qos)
        self.observation_pub = self.create_publisher(Observation, names.OBSERVATION_TOPIC, qos)
        self.create_subscription(Command, names.COMMAND_TOPIC, self._on_command, qos, raw=True)
        self.create_service(Trigger, names.START_SERVICE, self._on_start)

        self._clock_msg = Clock()  # not `_clock`: rclpy's Node keeps its clock there
        self._observation = codec.ObservationWriter(self.vec.params.sensor_range)
        self.k = -1  # index of the last observation published
        self.last_clock = -1
        self.last = None  # the last observation (piano_sim.vec_env.Batch)
        self.started = False
        self.finished = False  # the command answering the run's last observation came
        self.recorder_taken = -1  # stamp of the newest observation the recorder took (-1: none reported)
        self.held = None  # (batch, since: monotonic s) an observation held for the recorder
        self.holds = 0  # observations held, and the longest hold (s): logged at the end
        self.longest_hold = 0.0
        if self.recorder_lead:
            from builtin_interfaces.msg import Time

            self.create_subscription(Time, names.RECORDER_TAKEN_TOPIC, self._on_recorder_taken, qos)
            self.create_timer(0.05, self._check_held, clock=health.steady_clock())
        self.map_pub.publish(codec.map_message(self.scenario.map))
        copies = "1 copy" if self.envs == 1 else f"{self.envs} copies"
        self.get_logger().info(f"scenario {self.scenario.name}: {copies}"
                               f", {self.episodes} training + {self.eval_episodes} evaluation episodes, "
                               f"waiting for {names.START_SERVICE}")

    # -- run -----------------------------------------------------------------------------------
    @property
    def current_stamp(self) -> int:
        return self.k * self.period

    @property
    def done(self) -> bool:
        return self.last is not None and self.last.done

    def _on_start(self, request, response):
        if self.started:
            response.success, response.message = False, "already started"
            return response
        self.started = True
        self._publish(self.vec.start())
        response.success, response.message = True, f"started {self.scenario.name}"
        return response

    def _on_command(self, msg: bytes) -> None:
        try:
            command = codec.decode_command(msg)
        except codec.CodecError as exc:
            self.rejects.reject(names.COMMAND_TOPIC, str(exc))
            return
        awaiting = self.started and not self.finished
        if not awaiting or command.stamp != self.current_stamp:
            reason = (f"stamp {command.stamp * 1e-9:.9f} s is not the current observation's "
                      f"({self.current_stamp * 1e-9:.9f} s)") if awaiting else "no command expected now"
            self.rejects.reject(names.COMMAND_TOPIC, reason)
            return
        if not codec.same_copies(command.copy, self.last.copy):
            self.rejects.reject(names.COMMAND_TOPIC, f"copies {command.copy.tolist()[:8]} are not the "
                                f"observation's {self.last.copy.tolist()[:8]}")
            return
        if self.last.done:
            self.finished = True
            held = f"; {self.holds} held for the recorder, the longest {self.longest_hold:.1f} s" \
                if self.holds else ""
            self.get_logger().info(f"run done: {self.k + 1} observations{held}")
            return
        self._publish(self.vec.step(codec.joint_actions(command.push)))

    # -- flow control for a recorder (recorder_lead) ---------------------------------------------------
    def _ahead(self) -> bool:
        """The current observation is more than recorder_lead steps past what the recorder took."""
        return (self.recorder_lead > 0 and self.recorder_taken >= 0
                and self.current_stamp - self.recorder_taken > self.recorder_lead * self.period)

    def _on_recorder_taken(self, msg) -> None:
        self.recorder_taken = max(self.recorder_taken, msg.sec * 1_000_000_000 + msg.nanosec)
        if self.held is not None and not self._ahead():
            self._release()

    def _check_held(self) -> None:
        if self.held is None:
            return
        waited = time.monotonic() - self.held[1]
        if waited >= self.recorder_wait:
            self.get_logger().warning(
                f"the recorder is {(self.current_stamp - self.recorder_taken) // self.period} steps behind "
                f"after {waited:.1f} s: sending the observation at {self.current_stamp * 1e-9:.9f} s anyway "
                "(the bag may miss messages)", throttle_duration_sec=5.0)
            self._release()

    def _release(self) -> None:
        batch, since = self.held
        self.held = None
        self.longest_hold = max(self.longest_hold, time.monotonic() - since)
        self._send(batch)

    def _publish(self, batch) -> None:
        """The next observation: sent now, or held while the recorder is too far behind."""
        self.k += 1
        self.last = batch
        if self._ahead():
            self.held = (batch, time.monotonic())
            self.holds += 1
            return
        self._send(batch)

    def _send(self, batch) -> None:
        ns = self.k * self.period
        if self.last_clock < 0 or ns - self.last_clock >= self.clock_every or batch.done:
            self.last_clock = ns
            codec.set_stamp(self._clock_msg.clock, ns)
            self.clock_pub.publish(self._clock_msg)
        self.observation_pub.publish(self._observation.encode(codec.ObservationBatch(
            ns, batch.done, batch.copy, batch.episode, batch.step, batch.x, batch.y, batch.theta,
            batch.collided, batch.moved, batch.reached, batch.terminated, batch.truncated, batch.learning,
            batch.path_length, batch.collisions, batch.ranges)))


def main(args=None) -> int:
    return runtime.run_node(SimNode, names.SIM_NODE, args)


if __name__ == "__main__":
    sys.exit(main())
