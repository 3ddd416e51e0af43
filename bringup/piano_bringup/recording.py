"""Recording a run of the graph (`piano run --record DIR`, on by default into <output>/bag).

The recorder (piano_recorder's RecorderNode) and the viz node (piano_sim's VizNode) run together in one
process of their own (recording_process.py, `piano_bringup recorder_with_viz`), started before every
other node, in both modes: on the composed graph's executor they took its one thread and the graph ran
at less than half speed (docs/BENCHMARKS.md); as two processes each step message went out to both and
each drawing crossed from one into the other. With --composed the graph's process keeps one CPU while
they run on the others (affinity.py).
Before /piano/start the bringup waits until the
recorder has a compatible subscription to every topic of the graph (`wait_until_recording`),
then lets the matching settle, so that no message of the run is missing. At the end, and on
Ctrl-C, SIGTERM or a node dying, the recorder is stopped last, after the others, once it had
`record_drain` s to take what was still in flight: SIGINT makes the viz node draw what it still holds
and the recorder finish the bag (summary, metadata.yaml).

With several copies of the world (--envs), the recorder keeps the copies of `record_copies` on the
batch topics ([0] by default; "all" or [-1]: every copy), and the viz node draws the smallest
of them (copy 0 when all are recorded).
"""

from __future__ import annotations

import contextlib
import shutil
import time
from pathlib import Path

from piano_contract import names
from piano_sim.lengths import scale_factor

from . import affinity
from .graph_plan import VIZ
from .launcher import Launcher, NodeSpec

ALL_COPIES = [-1]  # the recorder's `copies` for every copy
# The simulator's recorder_lead in a recorded run: half the writers' 1,000 samples kept for a reader that
# has not acknowledged them, so that a recorder that falls behind is waited for before they drop any.
RECORDER_LEAD = 500
# The recorder and the viz node in one process (recording_process.py): node names piano_recorder, piano_viz.
RECORDING_PACKAGE, RECORDING_EXECUTABLE = "piano_bringup", "recorder_with_viz"
LAYOUT_FILE = "foxglove_layout.json"  # beside a recorded run: the shipped layout on the run's world


def graph_topics() -> list[str]:
    """Every topic the nodes of a recorded run publish (the recorder must match each one)."""
    return [names.CLOCK_TOPIC, names.MAP_TOPIC, names.OBSERVATION_TOPIC,
            *(names.proposal_topic(i) for i in range(4)), names.DIRECTION_TOPIC, names.COMMAND_TOPIC,
            names.VALUE_TOPIC, names.POSE_TOPIC, names.FOOTPRINT_TOPIC, names.HEADING_TOPIC, names.RAYS_TOPIC,
            names.GOAL_TOPIC, names.PATH_TOPIC, names.EPISODE_STATS_TOPIC]


def answer_topics() -> list[str]:
    """The topics answering each observation, once per observation (the run's last one too)."""
    return [*(names.proposal_topic(i) for i in range(4)), names.DIRECTION_TOPIC, names.COMMAND_TOPIC]


def recorder_copies(copies) -> list[int]:
    """--record-copies (None: copy 0; "all", [-1] or [] : every copy) -> the recorder's `copies`."""
    if copies is None:
        return [0]
    if isinstance(copies, str):
        copies = ALL_COPIES if copies.strip() == "all" else [int(c) for c in copies.split(",") if c.strip()]
    copies = [int(c) for c in copies]
    if not copies or copies == ALL_COPIES:
        return list(ALL_COPIES)
    if any(not 0 <= c <= 65535 for c in copies):
        raise ValueError(f"copies must be copy indices 0..65535 or all, got {copies}")
    return sorted(set(copies))


def _looks_like_bag(folder: Path) -> bool:
    return all(p.is_file() and (p.suffix == ".mcap" or p.name.startswith("metadata.yaml") or
                                p.name.endswith(".tmp")) for p in folder.iterdir())


class Recording:
    """The recorder of one run; `prepare` returns None when the run is not recorded."""

    def __init__(self, folder: Path, record_every: int, drain: float, copies=None):
        self.folder = folder
        self.record_every = record_every
        self.drain = drain
        self.copies = recorder_copies(copies)  # the recorder's parameter ([-1]: all)
        self.envs = 1  # copies of the world the run steps
        self.viz_copy = 0 if self.copies == ALL_COPIES else self.copies[0]  # the copy the viz node draws
        self.launch: Launcher | None = None
        self.viz: NodeSpec | None = None  # the viz node's parameters (it runs in the recorder's process)
        self.scenario = None  # the run's: the Foxglove layout written beside the run looks at its world

    @classmethod
    def prepare(cls, options, plan, scenario):
        """Check the bag folder and choose the recorder's and the viz node's parameters, and the
        simulator's flow control for the recorder (recorder_lead, in `plan`), before anything starts."""
        from .graph_plan import GraphError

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
        try:
            copies = recorder_copies(getattr(options, "record_copies", None))
        except ValueError as exc:
            raise GraphError(f"--record-copies: {exc}") from None
        folder.parent.mkdir(parents=True, exist_ok=True)
        recording = cls(folder, options.record_every, options.record_drain, copies)
        recording.envs = max([int(spec.parameters.get("envs", 1)) for spec in plan.nodes] or [1])
        recording.scenario = scenario
        for spec in plan.nodes:  # flow control: the simulator waits for a recorder that falls behind
            if spec.name == names.SIM_NODE:
                spec.parameters["recorder_lead"] = RECORDER_LEAD
        # No sim time: its stamps are the observations', and it needs no /clock.
        recording.viz = NodeSpec(names.VIZ_NODE, VIZ.package, VIZ.executable,
                                 {"scenario": str(scenario.path), "use_sim_time": False,
                                  "copy": recording.viz_copy})
        return recording

    def parameters(self) -> dict:
        copies = list(self.copies)
        if copies != ALL_COPIES and set(range(self.envs)) <= set(copies):
            # Every copy of the run is kept (one copy: the default [0]): the recorder need not read each
            # message's copies to cut nothing, about 7 us a message (docs/BENCHMARKS.md, "Recording").
            copies = list(ALL_COPIES)
        return {"output": str(self.folder), "record_every": int(self.record_every), "flush_period": 1.0,
                "copies": copies, "progress_topic": names.RECORDER_TAKEN_TOPIC}

    def start(self, *, out: Path, env, grace: float, cpus: frozenset[int] | None = None) -> None:
        """The recorder and the viz node (one process, recording_process.py), before any other node (so
        that the recorder sees the latched map as it is published); `cpus`: the CPUs it runs on
        (affinity.py), None: any. Writes the run's Foxglove layout (LAYOUT_FILE in `out`) first."""
        if self.scenario is not None:
            from piano_recorder.layout import write_layout

            # its lines drawn for the run's object (its length / 40)
            write_layout(out / LAYOUT_FILE, self.scenario.map, scale_factor(self.scenario.object))
        spec = NodeSpec(names.RECORDER_NODE, RECORDING_PACKAGE, RECORDING_EXECUTABLE, self.parameters())
        # The viz node is not a process of its own: its section of the params file is all it needs.
        self.launch = Launcher([spec], out, env=env, grace=grace, params_file=out / "recorder_params.yaml",
                               external=[self.viz] if self.viz else [])
        with affinity.spawning_on(cpus) if cpus else contextlib.nullcontext():
            self.launch.start()

    def check(self) -> None:
        if self.launch is not None:
            self.launch.check()

    def wait(self, node, executor, check, timeout: float, settle: float = 1.0) -> float:
        """Until the recorder matches every publisher of the graph (then `settle` s); returns the seconds."""
        from piano_recorder.recorder_node import wait_until_recording

        from .graph_plan import GraphError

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

    def expected_counts(self, observations: int, drawn: int | None = None) -> dict[str, int | None]:
        """What the recorder takes (before its copies and record_every filter) of a run of
        `observations` observations: each observation and its answers (four proposals, a direction,
        a command: the run's last observation is answered too); and the viz node's pose, footprint
        and rays of each observation holding its copy: `drawn` of them, or every observation in a
        run of one copy; None where the count is not known (several copies: the viz copy's episodes
        may end before the others'). /clock (every clock_period) and the path (every path_period)
        are not counted."""
        expected: dict[str, int | None] = {names.OBSERVATION_TOPIC: observations}
        expected.update({t: observations for t in answer_topics()})
        if drawn is None and self.envs == 1 and self.viz_copy == 0:
            drawn = observations
        expected.update({t: drawn for t in (names.POSE_TOPIC, names.FOOTPRINT_TOPIC, names.RAYS_TOPIC)})
        return expected

    def catch_up(self, node, executor, records: int, *, timeout: float = 30.0, drawn: int | None = None,
                 unsure=()) -> dict[str, tuple[int, int]]:
        """After the run: until the recorder has taken every message of the run (`records`
        observations; expected_counts), and the viz node's drawings of them (counts not known: until
        they stop growing, two polls in a row); neither is in lockstep, both may lag on a busy
        machine. At most `timeout` s. `unsure`: topics whose count is not known either (the proposals
        of a corner that died or was respawned). Returns what the recorder was still short of at the
        end: topic -> (taken, expected), empty when it took everything (or no status came: a recorder
        that failed says so itself)."""
        import json

        from std_srvs.srv import Trigger

        expected = self.expected_counts(records, drawn)
        expected.update({topic: None for topic in unsure})
        unknown = [t for t, n in expected.items() if n is None]
        last: list[dict] = []  # the counts of the topics not known, at the polls since the rest was complete

        def short(taken: dict) -> dict[str, tuple[int, int]]:
            return {t: (int(taken.get(t, 0)), n) for t, n in expected.items()
                    if n is not None and taken.get(t, 0) < n}

        def complete(taken: dict) -> bool:
            if short(taken):
                return False
            last.append({t: taken.get(t, 0) for t in unknown})
            return not unknown or (len(last) >= 3 and last[-1] == last[-2] == last[-3])

        deadline = time.monotonic() + timeout
        client = node.create_client(Trigger, f"/{names.RECORDER_NODE}/status")
        taken: dict | None = None
        try:
            while time.monotonic() < deadline:
                future = client.call_async(Trigger.Request()) if client.service_is_ready() else None
                until = time.monotonic() + 2.0
                while future is not None and not future.done() and time.monotonic() < until:
                    executor.spin_once(timeout_sec=0.05)
                if future is not None and future.done() and future.result() is not None:
                    result = future.result()
                    if not result.success:
                        return {}
                    taken = json.loads(result.message)
                    if complete(taken):
                        return {}
                else:
                    executor.spin_once(timeout_sec=0.05)
                time.sleep(0.1)
        finally:
            node.destroy_client(client)
        return {} if taken is None else short(taken)

    def stop(self) -> None:
        """Last of all: the recorder takes what is in flight, then finishes the bag (SIGINT)."""
        if self.launch is not None:
            if self.launch.running():
                time.sleep(self.drain)
            self.launch.stop()
            self.launch = None
