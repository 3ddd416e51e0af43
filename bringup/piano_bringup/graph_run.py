"""A run of the node graph: start the nodes (separate processes, or composed in this process), wait
until the graph is whole, start the simulator, follow the run, write what `piano train` writes.

The bringup's own node (`piano_bringup`, wall time: use_sim_time false) waits until every node
of the run is in the graph and every topic of the contract has its publishers and subscribers
(docs/interfaces.md), calls /piano/start, follows /piano/observation (and /piano/command for the
joint actions) for the progress bar, the per-episode metrics and the per-step trace, ends on
the command answering the observation with done, gathers the tables the nodes saved into one tables.npz
(piano_training.tables format) and writes the outputs with piano_training.results.write_outputs.

Output folder: metrics.csv, summary.json ("mode": "graph" or "composed"), tables.npz,
paths.npz, trace.csv (with trace=True), params.yaml (the run's ROS parameters), logs/<node>.log
(separate processes), nodes/ (each node's own saved tables).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from piano_contract import names
from piano_contract.middleware import PROFILE_ENV, ProfileError
from piano_training.follower import FollowError, RunFollower
from piano_training.options import RunConfig
from piano_training.results import EpisodeResult, summarise, write_outputs
from piano_training.tables import TablesError

from . import affinity, faults
from .composed import compose, make_executor
from .graph_plan import (
    DEFAULT_STEP_PERIOD,
    GraphError,
    GraphPlan,
    plan_graph,
)
from .launcher import (
    Launcher,
    LaunchError,
    external_waiting_lines,
    ros_environment,
    write_params_file,
)
from .recording import Recording

BRINGUP_NODE = "piano_bringup"
def contract_endpoints() -> list[tuple[str, int, int]]:
    """(topic, publishers, subscribers) the graph must show before the first step (docs/interfaces.md).

    Counts are minimums over the seven nodes (the bringup's own subscriptions are checked on
    the bringup's side: each of them must see its publisher).
    """
    endpoints = [(names.OBSERVATION_TOPIC, 1, 6), (names.COMMAND_TOPIC, 1, 5), (names.DIRECTION_TOPIC, 1, 1),
                 (names.MAP_TOPIC, 1, 1)]
    endpoints += [(names.proposal_topic(i), 1, 1) for i in range(4)]
    return endpoints


# -- the run ----------------------------------------------------------------------------------------

@dataclass
class GraphOptions:
    composed: bool = False
    startup_timeout: float = 180.0  # s to wait for every node and every match (a first run compiles)
    step_timeout: float = 30.0  # s without a step record before the run is declared stuck
    tables_timeout: float = 10.0  # s after done for the nodes' tables to be saved
    step_period: float = DEFAULT_STEP_PERIOD
    progress: bool = True
    trace: bool = False
    grace: float = 3.0  # s between SIGINT and SIGTERM when stopping nodes
    settle: float = 3.0  # s the graph must stay whole before the first step (see wait_for_graph)
    announce: Callable[[str], None] | None = None  # one-line news (graph up, done)
    respawn: bool = False  # a corner that dies is started again from its checkpoint (docs/faults.md)
    external: str | None = None  # a node name not started: an outside process plays it (docs/faults.md)
    record: str | Path | None = None  # bag folder: record the run (recorder + viz node); None: do not
    record_every: int = 1  # step-rate topics of every N-th episode only (per-episode topics always)
    record_copies: list[int] | str | None = None  # the copies the bag keeps (None: copy 0; "all")
    record_replace: bool = False  # an old bag in `record` is replaced (the default <output>/bag)
    record_drain: float = 1.0  # s the recorder gets, once the others stopped, to take what is in flight
    cpu_affinity: str = "auto"  # auto: a recorded composed run keeps a CPU for the graph (affinity.py); off


def run_graph(scenario, config: RunConfig, output: str | Path, *, init: str | Path | None = None,
              init_parts: str = "all", options: GraphOptions | None = None) -> dict[str, Any]:
    """`piano run`: the graph on `scenario`; writes the outputs to `output`; returns the summary."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    options = options or GraphOptions()
    config.validate()
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    try:
        plan = plan_graph(scenario, config, out, init=init, init_parts=init_parts,
                          step_period=options.step_period)
    except TablesError as exc:
        raise GraphError(str(exc)) from None
    external = [spec for spec in plan.nodes if spec.name == options.external]  # its params.yaml section
    plan.nodes = [spec for spec in plan.nodes if spec.name != options.external]
    supervisor = None
    recording = Recording.prepare(options, plan, scenario)  # None: not recorded
    try:
        env = ros_environment()
    except ProfileError as exc:
        raise GraphError(str(exc)) from None
    # this process's own participant (the composed graph's) joins the same domain, same profile
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", PROFILE_ENV):
        if key in env:
            os.environ[key] = env[key]
        else:
            os.environ.pop(key, None)  # the profile set empty by the user: none
    mode = "composed" if options.composed else "graph"
    if options.cpu_affinity not in ("auto", "off"):
        raise GraphError(f"cpu_affinity must be auto or off, got {options.cpu_affinity!r}")
    split = None  # a recorded composed run: the graph's CPU apart from the recorder's (affinity.py)
    before_split = affinity.available_cpus()
    if options.composed and recording is not None and options.cpu_affinity == "auto":
        split = affinity.plan_split(before_split)
    launch: Launcher | None = None
    composed_nodes: list = []
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(env["ROS_DOMAIN_ID"]),
               signal_handler_options=SignalHandlerOptions.NO)
    executor = None
    bringup = None
    bar = None
    bag_short: dict[str, tuple[int, int]] = {}
    try:
        executor = SignalSafeExecutor(make_executor(context))
        if recording is not None:  # first, so that it records from the first message on
            recording.start(out=out, env=env, grace=options.grace, cpus=split.side if split else None)
        if split is not None:
            affinity.pin_this_process(split.graph)
            if options.announce:
                options.announce(f"CPU affinity: {split.describe()}")
        if options.composed:
            composed_nodes = compose(plan, context)
            for node in composed_nodes:
                executor.add_node(node)
        else:
            launch = Launcher(plan.nodes, out, env=env, common=plan.common, grace=options.grace,
                              external=external)
            launch.start()
        bringup = _BringupNode(context, config, options, scenario.name)
        executor.add_node(bringup.node)
        if launch:
            supervisor = faults.Supervisor(launch, respawn=options.respawn, announce=options.announce)
        check = supervisor.check if supervisor else (lambda: None)
        if external:
            params = launch.params_file if launch else write_params_file(out / "params.yaml", external,
                                                                          plan.common)
            if options.announce:
                for line in external_waiting_lines(external[0], params, env, options.startup_timeout):
                    options.announce(line)
        if recording is not None:
            check = _both(check, recording.check)
        started_up = time.perf_counter()
        bringup.wait_for_graph(executor, plan, check)
        bringup.wait_spinning(executor, plan, check)
        if recording is not None:
            recording.wait(bringup.node, executor, check, options.startup_timeout)
        startup_s = time.perf_counter() - started_up
        if options.announce:
            where = "composed in one process" if options.composed else f"{len(plan.nodes)} processes"
            options.announce(f"graph up in {startup_s:.1f} s ({where}, ROS_DOMAIN_ID {env['ROS_DOMAIN_ID']}, "
                             f"discovery {env['ROS_AUTOMATIC_DISCOVERY_RANGE']}); starting {scenario.name}")
        bar = bringup.bar
        started = time.perf_counter()
        bringup.start(executor, check)
        bringup.follow(executor, check)
        wall = time.perf_counter() - started
        if recording is not None:
            # A corner that died or came back missed some proposals: its count is not known.
            faulty = {*(supervisor.dead if supervisor else ()), *(supervisor.respawns if supervisor else ())}
            unsure = [names.proposal_topic(i) for i in range(4) if names.corner_node(i) in faulty]
            bag_short = recording.catch_up(bringup.node, executor, bringup.follower.records, unsure=unsure)
            if bag_short and options.announce:
                options.announce(f"warning: {short_bag_line(bag_short)}")
        if launch:
            launch.expected_exit = True
        gone = {options.external, *(supervisor.dead if supervisor else ())} - {None}
        respawned = set(supervisor.respawns) - gone if supervisor else set()
        q_tables, training, intermediate = _gather_tables(plan, executor, check, options.tables_timeout, gone,
                                                          respawned, options.announce)
        try:
            trace_rows = bringup.follower.finish()
        except FollowError as exc:
            raise GraphError(f"{exc} on {names.COMMAND_TOPIC}") from None
    except LaunchError as exc:
        done = len(bringup.follower.results) if bringup is not None else 0
        faults.write_interrupted(out, str(exc), done, config, bringup.follower.results if bringup else [])
        raise GraphError(f"{exc}; the run stopped after {done} episodes, the other nodes saved their "
                         f"tables in {out / 'nodes'} (continue with --resume {out})") from None
    finally:
        if bar is not None:
            bar.close()
        if launch is not None:
            launch.stop()
        for node in composed_nodes:
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001 - tearing down: keep going
                pass
        if recording is not None:
            recording.stop()  # last of all, so that the bag holds everything
        if split is not None:
            affinity.pin_this_process(before_split)  # a caller's own process (tests) gets its CPUs back
        if bringup is not None:
            bringup.node.destroy_node()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown(context=context)
    follower = bringup.follower
    summary = {"scenario": scenario.name, "scenario_path": scenario.path, "seed": config.seed, "mode": mode,
               "envs": config.envs, "training_agent": config.training_agent,
               **summarise(follower.results, wall, follower.total_steps), "config": config.to_dict(),
               "init": str(init) if init else None,
               "init_scenario": (plan.init_meta or {}).get("scenario"),
               "graph": {"ros_domain_id": int(env["ROS_DOMAIN_ID"]),
                         "discovery_range": env["ROS_AUTOMATIC_DISCOVERY_RANGE"],
                         "fastdds_profile": env.get(PROFILE_ENV),
                         "startup_s": round(startup_s, 3), "step_period": options.step_period,
                         "cpu_split": split.as_dict() if split else None},
               "bag": str(recording.folder) if recording is not None else None,
               "bag_missing": {topic: expected - taken for topic, (taken, expected) in bag_short.items()},
               "faults": supervisor.events if supervisor else [], "external": options.external}
    write_outputs(out, scenario, config, q_tables, training, follower.results, summary, trace_rows,
                  intermediate)
    summary["results"] = follower.results
    return summary


def short_bag_line(short: dict[str, tuple[int, int]]) -> str:
    """One line: what the recorder had not taken when the run ended (its queues overflowed)."""
    counts = ", ".join(f"{topic} {taken:,} of {expected:,}" for topic, (taken, expected) in short.items())
    return (f"the bag misses messages the recorder did not take: {counts} (it fell behind the graph; "
            "docs/recording.md)")


def _both(first: Callable[[], None], second: Callable[[], None]) -> Callable[[], None]:
    def check() -> None:
        first()
        second()
    return check


class SignalSafeExecutor:
    """The bringup's executor, with stop signals held back while it runs callbacks.

    run_cli's SIGINT/SIGTERM handlers raise an exception in the main thread. Raised inside a
    callback that rclpy's executor called from C++, pybind11 turns it into a RuntimeError
    ("Unable to convert call argument"), and the run ended with exit 1 instead of a clean stop.
    While spin_once runs, the handlers call defer() instead, and the exception is raised as soon
    as spin_once returns.
    """

    current: SignalSafeExecutor | None = None  # the one spinning, for the signal handlers

    def __init__(self, executor) -> None:
        self._executor = executor
        self._spinning = False
        self._pending: BaseException | None = None

    def spin_once(self, timeout_sec: float | None = None) -> None:
        self._spin(lambda: self._executor.spin_once(timeout_sec=timeout_sec))

    def spin_for(self, seconds: float) -> None:
        """Every callback that comes in `seconds`, without returning to Python between them
        (runtime.spin_slice)."""
        from piano_contract import runtime

        self._spin(runtime.spin_slice, self._executor, seconds)

    def _spin(self, spin, *args) -> None:
        SignalSafeExecutor.current, self._spinning = self, True
        try:
            spin(*args)
        finally:
            self._spinning = False
        if self._pending is not None:
            pending, self._pending = self._pending, None
            raise pending

    def defer(self, exc: BaseException) -> bool:
        """Hold exc until spin_once returns; False when not spinning (raise it at once)."""
        if not self._spinning:
            return False
        self._pending = exc
        return True

    def __getattr__(self, name: str):
        return getattr(self._executor, name)


def raise_when_safe(exc: BaseException) -> None:
    """For a signal handler: raise exc now, or once the spinning executor's callback is done."""
    current = SignalSafeExecutor.current
    if current is None or not current.defer(exc):
        raise exc


def _gather_tables(plan: GraphPlan, executor, check, timeout: float, gone: set[str] = frozenset(),
                   respawned: set[str] = frozenset(), announce=None):
    """The tables the nodes saved when the run ended (waiting for them up to `timeout` s):
    (four Q tables, the training agent's, the intermediate agent's).

    A corner in `gone` (dead, or external) gives its last checkpoint, else its first table; an
    external training or intermediate agent gives none (docs/faults.md). So does a `respawned`
    corner that saved nothing within the timeout (it came back too late to see the run's end)."""
    deadline = time.monotonic() + timeout
    fallback = faults.gone_tables(plan, gone)
    saved = [*plan.corner_tables, plan.training_tables, plan.intermediate_tables]
    paths = [p for p in saved if p not in fallback]
    while True:
        if time.monotonic() > deadline and respawned:
            late = {n for n in respawned if plan.corner_tables[faults.CORNERS[n]] in paths
                    and not plan.corner_tables[faults.CORNERS[n]].exists()}
            if late and announce:
                announce(f"the respawned {', '.join(sorted(late))} saved no table within {timeout:g} s "
                         "after the run: its last checkpoint is used")
            fallback.update(faults.gone_tables(plan, late))
            paths = [p for p in paths if p not in fallback]
            respawned = frozenset()
        missing = [p for p in paths if not p.exists()]
        if not missing:
            try:
                q_tables = [fallback[p] if p in fallback else np.load(p, allow_pickle=False)
                            for p in plan.corner_tables]
                training, intermediate = (fallback[p] if p in fallback else _load_npz(p)
                                          for p in (plan.training_tables, plan.intermediate_tables))
                return q_tables, training, intermediate
            except (OSError, ValueError, EOFError):
                pass  # still being written
        if time.monotonic() > deadline:
            who = ", ".join(p.name for p in missing) or "unreadable tables"
            raise GraphError(f"the nodes did not save their tables within {timeout:g} s after the run "
                             f"({who})")
        executor.spin_once(timeout_sec=0.05)
        check()


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as data:
        return {k: np.array(data[k]) for k in data.files}


class _BringupNode:
    def __init__(self, context, config: RunConfig, options: GraphOptions, scenario_name: str):
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from std_srvs.srv import Trigger

        from piano_contract import codec
        from piano_interfaces.msg import Command, Observation

        self.codec = codec
        self.options = options
        self.node = Node(BRINGUP_NODE, context=context)
        self.bar = _progress_bar(config.envs * config.episodes + config.eval_episodes, options.progress,
                                 scenario_name)
        self.started = time.perf_counter()
        self.follower = RunFollower(config, config.envs, trace=options.trace, on_episode=self._advance)
        self.last_answered = False  # the command answering the run's last observation came
        self.error: Exception | None = None
        # The agents are held in lockstep, the bringup is not: it may fall behind for a while (a busy
        # machine). Its readers keep every sample (KEEP_ALL) so that nothing is dropped on its side.
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        # raw: the codec reads the bytes (no message object is built), as the agents' nodes do
        self.step_sub = self.node.create_subscription(Observation, names.OBSERVATION_TOPIC, self._on_step,
                                                      qos, raw=True)
        self.command_sub = self.node.create_subscription(Command, names.COMMAND_TOPIC, self._on_command, qos,
                                                         raw=True)
        self.done_stamp: int | None = None
        self.start_client = self.node.create_client(Trigger, names.START_SERVICE)

    def _on_step(self, msg: bytes) -> None:
        if self.error is not None:
            return
        try:
            obs = self.codec.decode_observation(msg)
            self.follower.on_observation(obs, obs.stamp)
            if obs.done:
                self.done_stamp = obs.stamp
        except (FollowError, self.codec.CodecError) as exc:
            self.error = exc

    def _on_command(self, msg: bytes) -> None:
        if self.error is not None:
            return
        try:
            command = self.codec.decode_command(msg)
            self.follower.on_command(command.stamp, command.copy, self.codec.joint_actions(command.push))
        except self.codec.CodecError as exc:
            self.error = exc

    def _advance(self, result: EpisodeResult, successes: int, total_steps: int) -> None:
        if self.bar is None:
            return
        elapsed = max(1e-9, time.perf_counter() - self.started)
        self.bar.set_postfix(ep=result.episode, steps=result.steps, ok=successes,
                             sps=f"{total_steps / elapsed:.0f}", refresh=False)
        self.bar.update(1)

    def missing(self, plan: GraphPlan) -> list[str]:
        """What the graph still lacks: nodes, then endpoints, then the start service."""
        present = set(self.node.get_node_names())
        lacking = [f"node {spec.name}" for spec in plan.nodes if spec.name not in present]
        if lacking:
            return lacking
        for topic, pubs, subs in contract_endpoints():
            have_p, have_s = self.node.count_publishers(topic), self.node.count_subscribers(topic)
            if topic in (names.OBSERVATION_TOPIC, names.COMMAND_TOPIC):
                have_s -= 1  # the bringup's own subscription
            if have_p < pubs or have_s < subs:
                lacking.append(f"{topic} ({have_p}/{pubs} publishers, {have_s}/{subs} subscribers)")
        for sub in (self.step_sub, self.command_sub):
            if sub.get_publisher_count() < 1:
                lacking.append(f"bringup subscription {sub.topic_name} unmatched")
        if not self.start_client.service_is_ready():
            lacking.append(f"service {names.START_SERVICE}")
        return lacking

    def wait_for_graph(self, executor, plan: GraphPlan, check) -> None:
        """Until the graph is whole, and has stayed whole for `settle` s.

        The graph's counts come from ROS discovery, a little ahead of the middleware matching each
        writer with each reader; the first observation must not go to a reader not yet matched (in
        lockstep, a lost first message stalls the run), hence the settling time. Measured on the
        2-core machine under load: with 1 s, 3 of 10 runs lost the first scans in the corner nodes
        (EventsExecutor) and stalled at the first record; with 3 s, none of 6.
        """
        deadline = time.monotonic() + self.options.startup_timeout
        whole_since = None
        while True:
            check()
            lacking = self.missing(plan)
            now = time.monotonic()
            if lacking:
                whole_since = None
            elif whole_since is None:
                whole_since = now
            if whole_since is not None and now - whole_since >= self.options.settle:
                return
            if lacking and now > deadline:
                more = f"; and {len(lacking) - 4} more" if len(lacking) > 4 else ""
                shown = "; ".join(lacking[:4]) + more
                raise GraphError(f"the graph was not up within {self.options.startup_timeout:g} s: "
                                 f"missing {shown}")
            executor.spin_once(timeout_sec=0.05)

    def wait_spinning(self, executor, plan: GraphPlan, check) -> None:
        """Until every node answers on its parameter service: proof that its executor spins.

        A node is in the graph (and its subscriptions counted) as soon as it is constructed, maybe
        well before it spins; a first observation that reaches it in between may never wake its
        executor (seen with the EventsExecutor), and in lockstep the run would stall.
        """
        from rcl_interfaces.srv import GetParameters

        pending = {spec.name: self.node.create_client(GetParameters, f"/{spec.name}/get_parameters")
                   for spec in plan.nodes}
        futures: dict[str, Any] = {}
        asked: dict[str, float] = {}
        deadline = time.monotonic() + self.options.startup_timeout
        try:
            while pending:
                check()
                now = time.monotonic()
                for name, client in list(pending.items()):
                    future = futures.get(name)
                    if future is not None and future.done():
                        self.node.destroy_client(pending.pop(name))
                        continue
                    if client.service_is_ready() and (future is None or now - asked[name] > 2.0):
                        if future is not None:
                            client.remove_pending_request(future)
                        futures[name] = client.call_async(GetParameters.Request(names=["use_sim_time"]))
                        asked[name] = now
                if not pending:
                    break
                if now > deadline:
                    raise GraphError(f"node(s) {', '.join(sorted(pending))} did not answer on their "
                                     "parameter "
                                     f"service within {self.options.startup_timeout:g} s (not spinning)")
                executor.spin_once(timeout_sec=0.05)
        finally:
            for client in pending.values():
                self.node.destroy_client(client)

    def start(self, executor, check) -> None:
        from std_srvs.srv import Trigger

        deadline = time.monotonic() + self.options.startup_timeout
        attempts = 0
        while True:  # a request can be lost while the service's reply path is still matching: ask again
            future = self.start_client.call_async(Trigger.Request())
            attempts += 1
            again = time.monotonic() + 3.0
            while not future.done() and time.monotonic() < min(again, deadline):
                check()
                executor.spin_once(timeout_sec=0.05)
            if future.done() or time.monotonic() >= deadline:
                break
            self.start_client.remove_pending_request(future)
        if not future.done():
            raise GraphError(f"{names.START_SERVICE} did not answer within "
                             f"{self.options.startup_timeout:g} s")
        response = future.result()
        if response is not None and not response.success and attempts > 1 and \
                response.message == "already started":
            response.success = True  # an earlier request did arrive
        if response is None or not response.success:
            reason = response.message if response is not None else "no response"
            raise GraphError(f"{names.START_SERVICE} refused: {reason}")
        self.started = time.perf_counter()
        self.follower.last_record_time = self.follower.clock()

    def follow(self, executor, check) -> None:
        follower = self.follower
        last_check = time.monotonic()
        while not (follower.done and follower.complete):
            executor.spin_for(0.05)
            if self.error is not None:
                raise GraphError(str(self.error))
            now = time.monotonic()
            if now - last_check > 0.2:
                last_check = now
                check()
                quiet = follower.clock() - follower.last_record_time
                if follower.done:
                    if quiet > 5.0:
                        return  # finish() names what is missing
                elif quiet > self.options.step_timeout:
                    raise GraphError(f"no observation on {names.OBSERVATION_TOPIC} for {quiet:.0f} s "
                                     f"(after {follower.records} observations): the graph is stuck")


def _progress_bar(total: int, enabled: bool, name: str):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=f"run {name}", unit="ep", dynamic_ncols=True)

