"""The simulator node: owns sim time, publishes observations, steps in lockstep with /piano/command.

A thin adapter of piano_sim.env.PianoEnv to the contract of docs/interfaces.md. It publishes the
map once (transient local), waits for /piano/start, then publishes observation 0 and, each time
the command stamped with the current observation arrives, steps the environment and publishes
the next observation. Episodes follow one another (training, then evaluation); the last record
of the run has done = 1.
"""

from __future__ import annotations

import sys

from geometry_msgs.msg import PolygonStamped, PoseStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, LaserScan
from std_srvs.srv import Trigger

from piano_contract import codec, health, names, runtime

from .env import PianoEnv
from .params import SimParams
from .physics import encode_joint_action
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
        self.seed = d(self, "seed", 0, "Run seed; episode e is reset with seed + e.", int_range=(0, BIG))
        step_period = d(self, "step_period", 0.1, "Sim time of one step in seconds: observation k is "
                        "stamped k * step_period.", float_range=(1e-6, 3600.0))
        step_length = d(self, "step_length", 4.0, "Centre translation of a unanimous push (world units).",
                        float_range=(1e-6, 1e6))
        if not scenario:
            raise runtime.ParameterError("parameter scenario refused: empty (give a scenario YAML or a shipped "
                                       "world name)")
        if self.episodes + self.eval_episodes < 1:
            raise runtime.ParameterError("parameters episodes and eval_episodes refused: the run needs at "
                                       "least one episode")
        try:
            self.scenario = load(scenario)
        except WorldError as exc:
            raise runtime.ParameterError(f"parameter scenario = {scenario!r} refused: {exc}") from None
        runtime.refuse_changes(self, ["scenario", "episodes", "eval_episodes", "max_steps", "seed",
                                    "step_period", "step_length"])
        self.env = PianoEnv(self.scenario, SimParams(step_length=step_length, max_steps=max_steps))
        self.period = codec.period_ns(step_period)
        self.rejects = codec.Rejects(self.get_logger())
        self.health = health.Health(self, self.rejects)  # drop counts on /diagnostics (docs/faults.md)

        qos = codec.STEP_QOS
        self.map_pub = self.create_publisher(OccupancyGrid, names.MAP_TOPIC, codec.MAP_QOS)
        self.clock_pub = self.create_publisher(Clock, names.CLOCK_TOPIC, qos)
        self.scan_pubs = [self.create_publisher(LaserScan, names.scan_topic(i), qos) for i in range(4)]
        self.pose_pub = self.create_publisher(PoseStamped, names.POSE_TOPIC, qos)
        self.step_pub = self.create_publisher(JointState, names.STEP_TOPIC, qos)
        self.footprint_pub = self.create_publisher(PolygonStamped, names.FOOTPRINT_TOPIC, qos)
        self.create_subscription(JointState, names.COMMAND_TOPIC, self._on_command, qos)
        self.create_service(Trigger, names.START_SERVICE, self._on_start)

        self._clock = Clock()
        self._scans = [codec.ScanWriter(i, self.env.params.sensor_range) for i in range(4)]
        self._pose = codec.PoseWriter()
        self._record = codec.StepRecordWriter()
        self._footprint = codec.FootprintWriter()

        self.k = -1  # index of the last observation published
        self.episode = -1
        self.started = False
        self.done = False
        self.awaiting = False  # a command for observation k is expected
        self.map_pub.publish(codec.map_message(self.scenario.map))
        self.get_logger().info(f"scenario {self.scenario.name}: {self.episodes} training + "
                               f"{self.eval_episodes} evaluation episodes, waiting for {names.START_SERVICE}")

    # -- run -----------------------------------------------------------------------------------
    @property
    def total_episodes(self) -> int:
        return self.episodes + self.eval_episodes

    @property
    def current_stamp(self) -> int:
        return self.k * self.period

    def _on_start(self, request, response):
        if self.started:
            response.success, response.message = False, "already started"
            return response
        self.started = True
        self._begin_episode()
        response.success, response.message = True, f"started {self.scenario.name}"
        return response

    def _begin_episode(self) -> None:
        self.episode += 1
        obs, _ = self.env.reset(seed=self.seed + self.episode)
        self._publish(obs, False, False, False, False, False)

    def _on_command(self, msg: JointState) -> None:
        try:
            ns, actions = codec.decode_command(msg)
        except codec.CodecError as exc:
            self.rejects.reject(names.COMMAND_TOPIC, str(exc))
            return
        if not self.awaiting or ns != self.current_stamp:
            reason = (f"stamp {ns * 1e-9:.9f} s is not the current observation's "
                      f"({self.current_stamp * 1e-9:.9f} s)") if self.awaiting else "no command expected now"
            self.rejects.reject(names.COMMAND_TOPIC, reason)
            return
        obs, _, terminated, truncated, info = self.env.step(encode_joint_action(actions))
        self._publish(obs, info.collided, info.moved, info.reached, terminated, truncated)
        if (terminated or truncated) and not self.done:
            self._begin_episode()

    def _publish(self, obs, collided: bool, moved: bool, reached: bool, terminated: bool,
                 truncated: bool) -> None:
        self.k += 1
        ns = self.k * self.period
        final = terminated or truncated
        self.done = final and self.episode == self.total_episodes - 1
        self.awaiting = not final
        codec.set_stamp(self._clock.clock, ns)
        self.clock_pub.publish(self._clock)
        for i in range(4):
            self.scan_pubs[i].publish(self._scans[i].fill(ns, obs.ranges[i]))
        self.pose_pub.publish(self._pose.fill(ns, obs.x, obs.y, obs.theta))
        stats = self.env.stats
        self.step_pub.publish(self._record.fill(
            ns, self.episode, obs.step, obs.x, obs.y, obs.theta, collided, moved, reached, terminated,
            truncated, self.episode < self.episodes, self.done, stats.path_length, stats.collisions))
        self.footprint_pub.publish(self._footprint.fill(ns, self.env.footprint()))
        if self.done:
            self.get_logger().info(f"run done: {self.total_episodes} episodes, {self.k + 1} observations")


def main(args=None) -> int:
    return runtime.run_node(SimNode, names.SIM_NODE, args)


if __name__ == "__main__":
    sys.exit(main())
