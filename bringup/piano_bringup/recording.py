"""Recording a run of the graph (`piano run --record DIR`, on by default into <output>/bag).

The recorder (piano_recorder's RecorderNode) runs as its own process, started before every other
node; the viz node (piano_sim's viz_node) joins the graph's nodes as a process of its own. With
--composed both still run as their own processes (with the recorder's launcher): on the composed
executor they took its one thread and the graph ran at less than half speed (docs/BENCHMARKS.md);
and the graph's process keeps one CPU while they run on the others (affinity.py).
Before /piano/start the bringup waits until the
recorder has a compatible subscription to every topic of the graph (`wait_until_recording`),
then lets the matching settle, so that no message of the run is missing. At the end, and on
Ctrl-C, SIGTERM or a node dying, the recorder is stopped last, after the others, once it had
`record_drain` s to take what was still in flight: SIGINT makes it finish the bag (summary,
metadata.yaml).
"""

from __future__ import annotations

import contextlib
import shutil
import time
from pathlib import Path

from piano_contract import names

from . import affinity
from .launcher import Launcher, NodeSpec


def graph_topics() -> list[str]:
    """Every topic the nodes of a recorded run publish (the recorder must match each one)."""
    topics = [names.CLOCK_TOPIC, names.MAP_TOPIC, names.POSE_TOPIC, names.STEP_TOPIC, names.FOOTPRINT_TOPIC,
              names.DIRECTION_TOPIC, names.COMMAND_TOPIC, names.VALUE_TOPIC, names.RAYS_TOPIC,
              names.GOAL_TOPIC, names.PATH_TOPIC, names.EPISODE_STATS_TOPIC]
    for i in range(4):
        topics += [names.scan_topic(i), names.bit_topic(i), names.proposal_topic(i)]
    return topics


def _looks_like_bag(folder: Path) -> bool:
    return all(p.is_file() and (p.suffix == ".mcap" or p.name.startswith("metadata.yaml") or
                                p.name.endswith(".tmp")) for p in folder.iterdir())


class Recording:
    """The recorder of one run; `prepare` returns None when the run is not recorded."""

    def __init__(self, folder: Path, record_every: int, drain: float):
        self.folder = folder
        self.record_every = record_every
        self.drain = drain
        self.launch: Launcher | None = None
        self.side_nodes: list[NodeSpec] = []  # composed: the viz node, launched with the recorder

    @classmethod
    def prepare(cls, options, plan, scenario):
        """Check the bag folder and add the viz node to the plan (before anything starts)."""
        from .graph_run import RECORDER, VIZ, GraphError

        if options.record is None:
            return None
        if options.record_every < 1:
            raise GraphError(f"--record-every must be >= 1, got {options.record_every}")
        folder = Path(options.record)
        if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
            if options.record_replace and folder.is_dir() and _looks_like_bag(folder):
                shutil.rmtree(folder)  # the previous run's bag in this output folder
            else:
                raise GraphError(f"--record {folder}: exists and is not an empty folder (give another "
                                 "one, or remove it)")
        folder.parent.mkdir(parents=True, exist_ok=True)
        # An outside simulator's (or a robot's) sensors are drawn from its scans; ours are cast again
        # by the viz node from the step record, with the same model: four deliveries less per step.
        rays_from = "scans" if options.external == names.SIM_NODE else "scenario"
        # No sim time: its stamps are the records', and /clock would be one more delivery per step.
        viz = NodeSpec(names.VIZ_NODE, VIZ.package, VIZ.executable,
                       {"scenario": str(scenario.path), "use_sim_time": False, "rays_from": rays_from})
        plan.kinds[names.VIZ_NODE] = VIZ
        plan.kinds[names.RECORDER_NODE] = RECORDER
        recording = cls(folder, options.record_every, options.record_drain)
        if options.composed:
            recording.side_nodes.append(viz)
        else:
            plan.nodes.append(viz)
        return recording

    def parameters(self) -> dict:
        return {"output": str(self.folder), "record_every": int(self.record_every), "flush_period": 1.0}

    def start(self, *, out: Path, env, grace: float, cpus: frozenset[int] | None = None) -> None:
        """The recorder, before any other node (so that it sees the latched map as it is published);
        `cpus`: the CPUs its processes run on (affinity.py), None: any."""
        from .graph_run import RECORDER

        spec = NodeSpec(names.RECORDER_NODE, RECORDER.package, RECORDER.executable, self.parameters())
        self.launch = Launcher([spec, *self.side_nodes], out, env=env, grace=grace,
                               params_file=out / "recorder_params.yaml")
        with affinity.spawning_on(cpus) if cpus else contextlib.nullcontext():
            self.launch.start()

    def check(self) -> None:
        if self.launch is not None:
            self.launch.check()

    def wait(self, node, executor, check, timeout: float, settle: float = 1.0) -> float:
        """Until the recorder matches every publisher of the graph (then `settle` s); returns the seconds."""
        from piano_recorder.recorder_node import wait_until_recording

        from .graph_run import GraphError

        started = time.monotonic()
        topics = graph_topics()
        while not wait_until_recording(node, topics, timeout=0.12, recorder_name=names.RECORDER_NODE):
            check()
            if time.monotonic() - started > timeout:
                missing = [t for t in topics if not any(
                    s.node_name == names.RECORDER_NODE for s in node.get_subscriptions_info_by_topic(t))]
                raise GraphError(f"the recorder did not subscribe within {timeout:g} s to "
                                 f"{', '.join(missing[:4]) or 'every topic (QoS)'}")
            executor.spin_once(timeout_sec=0.05)
        until = time.monotonic() + settle
        while time.monotonic() < until:
            check()
            executor.spin_once(timeout_sec=0.05)
        return time.monotonic() - started

    def catch_up(self, node, executor, records: int, episodes: int, timeout: float = 30.0) -> None:
        """After the run: until the recorder has taken every message of the run (`records` of each
        observation-rate topic, `records - episodes` of the answers), the viz node's rays of every
        observation among them; neither is in lockstep, both may lag on a busy machine. At most
        `timeout` s."""
        import json

        from std_srvs.srv import Trigger

        expected = {t: records for t in (names.CLOCK_TOPIC, names.STEP_TOPIC, names.POSE_TOPIC,
                                         names.FOOTPRINT_TOPIC, names.RAYS_TOPIC)}
        answers = [names.COMMAND_TOPIC, names.DIRECTION_TOPIC]
        for i in range(4):
            expected[names.scan_topic(i)] = expected[names.bit_topic(i)] = records
            answers.append(names.proposal_topic(i))
        expected.update({t: records - episodes for t in answers})

        def complete(taken: dict) -> bool:
            return all(taken.get(t, 0) >= n for t, n in expected.items())

        deadline = time.monotonic() + timeout
        client = node.create_client(Trigger, f"/{names.RECORDER_NODE}/status")
        try:
            while time.monotonic() < deadline:
                future = client.call_async(Trigger.Request()) if client.service_is_ready() else None
                until = time.monotonic() + 2.0
                while future is not None and not future.done() and time.monotonic() < until:
                    executor.spin_once(timeout_sec=0.05)
                if future is not None and future.done() and future.result() is not None:
                    result = future.result()
                    if not result.success or complete(json.loads(result.message)):
                        return
                else:
                    executor.spin_once(timeout_sec=0.05)
                time.sleep(0.1)
        finally:
            node.destroy_client(client)

    def stop(self) -> None:
        """Last of all: the recorder takes what is in flight, then finishes the bag (SIGINT)."""
        if self.launch is not None:
            if self.launch.running():
                time.sleep(self.drain)
            self.launch.stop()
            self.launch = None
