"""Start the node graph as separate processes, watch them, and stop them all (no rclpy here).

Each node is one process: `ros2 run <pkg> <exe>` where the `ros2` command exists, otherwise the
very same executable resolved through the ament index (`<prefix of pkg>/lib/<pkg>/<exe>`), with
`--ros-args -r __node:=<name> --params-file <run params file>`. Every child runs in its own
session (so its own process group) with stdout and stderr in `<output>/logs/<name>.log`, and
asks the kernel for SIGTERM should the bringup itself die (PR_SET_PDEATHSIG).

Stopping (on completion, Ctrl-C, SIGTERM, or when a node dies): SIGINT to every child's process
group, up to `grace` seconds to exit, then SIGTERM, then SIGKILL; the groups are then scanned
in /proc so that no process of theirs is left behind.

The ROS environment of a run (`ros_environment`): a random ROS_DOMAIN_ID in 1..101 whose
discovery port is free on this machine, unless the user set ROS_DOMAIN_ID, and
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless the user set it, so that runs on one machine
(tests, several users) do not see each other and never leave the machine; and
FASTRTPS_DEFAULT_PROFILES_FILE naming the graph's Fast DDS profile unless the user set it
(piano_contract/middleware.py).

An external node (`piano run --external NODE`) is not started, but its section is in the params
file all the same, and `external_waiting_lines` says where the run waits for it (domain,
discovery range) and the `ros2 run` command line that joins.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import random
import shlex
import shutil
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from piano_contract.middleware import PROFILE_ENV, with_profile

DOMAIN_RANGE = (1, 101)
_PR_SET_PDEATHSIG = 1


class LaunchError(RuntimeError):
    """The graph cannot be started or a node died; str() is one line that names the node."""


@dataclass
class NodeSpec:
    """One node of the graph: its name, the executable that runs it, and its parameters."""

    name: str
    package: str
    executable: str
    parameters: dict[str, Any] = field(default_factory=dict)
    command: list[str] | None = None  # explicit command (stand-ins in tests); None: resolve the executable


@dataclass
class NodeDeath:
    name: str
    returncode: int
    log: Path
    tail: list[str]

    def message(self) -> str:
        code = self.returncode
        how = f"killed by signal {-code}" if code < 0 else f"exit code {code}"
        last = f"; last log line: {self.tail[-1]}" if self.tail else ""
        return f"node {self.name} died ({how}), log {self.log}{last}"


# -- resolving executables --------------------------------------------------------------------

def resolve_executable(package: str, executable: str) -> list[str]:
    """The command that runs `executable` of `package`, the way `ros2 run` finds it."""
    ros2 = shutil.which("ros2")
    if ros2:
        return [ros2, "run", package, executable]
    return [str(executable_path(package, executable))]


def executable_path(package: str, executable: str) -> Path:
    """`<prefix of package in the ament index>/lib/<package>/<executable>`, checked."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = get_package_prefix(package)
    except (PackageNotFoundError, ValueError):
        raise LaunchError(f"package {package!r} not found in the ament index (AMENT_PREFIX_PATH="
                          f"{os.environ.get('AMENT_PREFIX_PATH', '')!r}); run `. scripts/setup.sh`") from None
    path = Path(prefix) / "lib" / package / executable
    if not (path.is_file() and os.access(path, os.X_OK)):
        raise LaunchError(f"package {package!r} has no executable {executable!r} (looked for {path}); "
                          "rebuild with `. scripts/setup.sh`")
    return path


# -- the ROS environment of a run ---------------------------------------------------------------

def _domain_port_free(domain: int) -> bool:
    """Whether the first participant's unicast discovery port of `domain` (RTPS: 7410 + 250 d) is free."""
    port = 7400 + 250 * domain + 10
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def pick_domain_id(rng: random.Random | None = None) -> int:
    rng = rng or random.Random()
    candidates = list(range(DOMAIN_RANGE[0], DOMAIN_RANGE[1] + 1))
    rng.shuffle(candidates)
    for domain in candidates:
        if _domain_port_free(domain):
            return domain
    return candidates[0]


def ros_environment(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """`base` (default os.environ) with ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE set for a
    run, and the graph's Fast DDS profile (piano_contract.middleware.with_profile)."""
    env = with_profile(os.environ if base is None else base)
    if not env.get("ROS_DOMAIN_ID"):
        env["ROS_DOMAIN_ID"] = str(pick_domain_id())
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return env


DISCOVERY_RANGES = ("OFF", "LOCALHOST", "SUBNET", "SYSTEM_DEFAULT")
# what decides whether two ROS 2 processes find each other, in the order a join command sets them
JOIN_ENV = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS",
            "RMW_IMPLEMENTATION", PROFILE_ENV)


def discovery_range(env: Mapping[str, str]) -> str:
    """The discovery range a Jazzy node started with `env` uses, by rcl's rules, in words."""
    if env.get("ROS_LOCALHOST_ONLY") == "1":  # deprecated, but it still wins over the range
        return "LOCALHOST (ROS_LOCALHOST_ONLY=1)"
    value = env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "")
    if not value:
        text = "SUBNET (ROS_AUTOMATIC_DISCOVERY_RANGE not set)"
    elif value in DISCOVERY_RANGES:
        text = value
    else:
        text = f"LOCALHOST (ROS_AUTOMATIC_DISCOVERY_RANGE={value!r} is not a range)"
    peers = env.get("ROS_STATIC_PEERS", "")
    if peers and value != "OFF":
        text += f", static peers {peers}"
    return text


def join_command(spec: NodeSpec, params_file: str | Path, env: Mapping[str, str]) -> str:
    """The shell command that starts `spec` from outside so that it joins a run in `env`."""
    assignments = [f"{key}={shlex.quote(env[key])}" for key in JOIN_ENV if key in env]
    ros_args = ["--ros-args", "-r", f"__node:={spec.name}", "--params-file", str(Path(params_file).resolve())]
    return " ".join([*assignments, shlex.join(["ros2", "run", spec.package, spec.executable, *ros_args])])


def external_waiting_lines(spec: NodeSpec, params_file: str | Path, env: Mapping[str, str],
                           timeout: float) -> list[str]:
    """What the bringup says while it waits for an external node: where it waits, and how to join."""
    domain = env.get("ROS_DOMAIN_ID") or "0"
    return [f"waiting up to {timeout:g} s for the external {spec.name} in ROS_DOMAIN_ID {domain}, "
            f"discovery range {discovery_range(env)}; its parameters are in {Path(params_file).resolve()}",
            f"join with: {join_command(spec, params_file, env)}"]


# -- the params file -----------------------------------------------------------------------------

def _plain(value: Any) -> Any:
    """A value as ROS parameters take it: bool, int, float, str or a list of one of them."""
    if hasattr(value, "item") and not isinstance(value, (list, tuple)):
        value = value.item()  # numpy scalars
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if value is None:
        raise LaunchError("a ROS parameter cannot be None")
    return value


def params_document(nodes: Sequence[NodeSpec], common: Mapping[str, Any] | None = None) -> dict[str, Any]:
    doc: dict[str, Any] = {}
    if common:
        doc["/**"] = {"ros__parameters": {k: _plain(v) for k, v in common.items()}}
    for spec in nodes:
        doc[f"/{spec.name}"] = {"ros__parameters": {k: _plain(v) for k, v in spec.parameters.items()}}
    return doc


def write_params_file(path: str | Path, nodes: Sequence[NodeSpec],
                      common: Mapping[str, Any] | None = None) -> Path:
    """The ROS params file of a run: `/**` for what every node takes, then one section per node."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = "# Parameters of one run of the node graph, written by piano_bringup.launcher\n"
    text += yaml.safe_dump(params_document(nodes, common), sort_keys=False, default_flow_style=False)
    path.write_text(text)
    return path


# -- processes -------------------------------------------------------------------------------------

def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the bringup dies, whatever way it dies; SIGINT and
    SIGTERM at their defaults (a bringup started in the background inherits SIGINT ignored, and
    the nodes would then miss the SIGINT that makes them save their tables)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def group_members(pgid: int) -> list[int]:
    """Pids of living (not zombie) processes in process group `pgid`, from /proc."""
    members = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                stat = f.read()
        except OSError:
            continue
        fields = stat[stat.rfind(")") + 2:].split()
        state, group = fields[0], int(fields[2])
        if group == pgid and state not in ("Z", "X"):
            members.append(int(entry))
    return members


def tail(path: Path, lines: int = 10) -> list[str]:
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - 8192))
            text = f.read().decode(errors="replace")
    except OSError:
        return []
    return [line for line in text.splitlines() if line.strip()][-lines:]


@contextlib.contextmanager
def _signals_held():
    """SIGINT and SIGTERM ignored for the duration (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        for sig in saved:
            signal.signal(sig, signal.SIG_IGN)
        yield
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


@dataclass
class _Child:
    spec: NodeSpec
    process: subprocess.Popen
    log: Path
    log_file: Any


class Launcher:
    """The node processes of one run."""

    def __init__(self, nodes: Sequence[NodeSpec], output: str | Path, *, env: Mapping[str, str] | None = None,
                 common: Mapping[str, Any] | None = None, grace: float = 3.0,
                 params_file: str | Path | None = None, external: Sequence[NodeSpec] = ()):
        names = [n.name for n in [*nodes, *external]]
        if len(set(names)) != len(names):
            raise LaunchError(f"node names must be unique, got {names}")
        self.nodes = list(nodes)
        self.external = list(external)  # not started (outside processes), but in the params file
        self.output = Path(output)
        self.log_dir = self.output / "logs"
        self.env = dict(os.environ if env is None else env)
        self.common = dict(common or {})
        self.grace = grace
        self.params_file = Path(params_file) if params_file else self.output / "params.yaml"
        self.children: list[_Child] = []
        self.expected_exit = False  # set once the run is complete: nodes may then exit by themselves

    def commands(self) -> dict[str, list[str]]:
        """The command line of every node (resolving all executables first: no half-started graph)."""
        ros_args = ["--ros-args", "-r", "__node:={}", "--params-file", str(self.params_file)]
        return {spec.name: [*(spec.command or resolve_executable(spec.package, spec.executable)),
                            *(a.format(spec.name) for a in ros_args)]
                for spec in self.nodes}

    def start(self) -> None:
        commands = self.commands()
        write_params_file(self.params_file, [*self.nodes, *self.external], self.common)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        try:
            for spec in self.nodes:
                log = self.log_dir / f"{spec.name}.log"
                log_file = open(log, "wb")
                try:
                    process = subprocess.Popen(commands[spec.name], stdin=subprocess.DEVNULL, stdout=log_file,
                                               stderr=subprocess.STDOUT, env=self.env, start_new_session=True,
                                               preexec_fn=_die_with_parent)
                except OSError as exc:
                    log_file.close()
                    first = commands[spec.name][0]
                    raise LaunchError(f"node {spec.name}: cannot start {first}: {exc}") from None
                self.children.append(_Child(spec, process, log, log_file))
        except BaseException:
            self.stop()
            raise

    @property
    def pids(self) -> dict[str, int]:
        return {c.spec.name: c.process.pid for c in self.children}

    def poll(self) -> NodeDeath | None:
        """The first node found dead that should not be (any exit before the run is complete)."""
        for child in self.children:
            code = child.process.poll()
            if code is None:
                continue
            if self.expected_exit and code == 0:
                continue
            child.log_file.flush()
            return NodeDeath(child.spec.name, code, child.log, tail(child.log))
        return None

    def check(self) -> None:
        death = self.poll()
        if death is not None:
            raise LaunchError(death.message())

    def running(self) -> list[str]:
        return [c.spec.name for c in self.children if c.process.poll() is None]

    def _alive(self) -> list[_Child]:
        alive = []
        for child in self.children:
            child.process.poll()
            if child.process.returncode is None or group_members(child.process.pid):
                alive.append(child)
        return alive

    def _wait(self, seconds: float) -> bool:
        deadline = time.monotonic() + seconds
        while True:
            if not self._alive():
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)

    def stop(self) -> dict[str, int | None]:
        """Stop every node: SIGINT, then SIGTERM, then SIGKILL; returns each node's exit code.

        A second Ctrl-C or SIGTERM while stopping does not cut the stop short (it is bounded:
        grace + 4 s at most).
        """
        with _signals_held():
            return self._stop()

    def _stop(self) -> dict[str, int | None]:
        if self.children:
            for sig, wait in ((signal.SIGINT, self.grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
                if not self._alive():
                    break
                for child in self._alive():
                    try:
                        os.killpg(child.process.pid, sig)
                    except (ProcessLookupError, PermissionError):
                        pass
                self._wait(wait)
        codes = {}
        for child in self.children:
            try:
                codes[child.spec.name] = child.process.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                codes[child.spec.name] = None
            child.log_file.close()
        return codes

    def detach(self, name: str) -> None:
        """Stop watching a node that died (the run goes on without it)."""
        for child in list(self.children):
            if child.spec.name == name and child.process.poll() is not None:
                child.log_file.close()
                self.children.remove(child)

    def respawn(self, name: str, overrides: Mapping[str, Any] | None = None) -> None:
        """Start a node that died again (same command; parameters with `overrides`), log appended."""
        index = next(i for i, c in enumerate(self.children) if c.spec.name == name)
        old = self.children[index]
        if old.process.poll() is None:
            raise LaunchError(f"node {name} is still running: not respawned")
        old.log_file.close()
        spec = NodeSpec(old.spec.name, old.spec.package, old.spec.executable,
                        {**old.spec.parameters, **(overrides or {})}, old.spec.command)
        params_file = self.output / f"params-{name}-respawn.yaml"
        write_params_file(params_file, [spec], self.common)
        command = [*(spec.command or resolve_executable(spec.package, spec.executable)), "--ros-args", "-r",
                   f"__node:={name}", "--params-file", str(params_file)]
        log_file = open(old.log, "ab")
        log_file.write(b"\n--- respawned by the bringup ---\n")
        log_file.flush()
        try:
            process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=log_file,
                                       stderr=subprocess.STDOUT, env=self.env, start_new_session=True,
                                       preexec_fn=_die_with_parent)
        except OSError as exc:
            log_file.close()
            raise LaunchError(f"node {name}: cannot respawn {command[0]}: {exc}") from None
        self.children[index] = _Child(spec, process, old.log, log_file)

    def __enter__(self) -> Launcher:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
