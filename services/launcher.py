"""``ltodo up`` / ``ltodo down``: the whole stack as local processes, no docker.

The launcher starts a router, then the executor and every Python service as clients of it, each in
its own session (so a terminal's Ctrl-C reaches only the launcher, which then stops the children in
order: services and executor first, the router last). It records what it started in
``<run dir>/stack.json`` so that ``ltodo down`` from another terminal stops the same processes, and it
escalates to SIGKILL on anything that ignores SIGTERM, so nothing is left behind.

The executor's pace follows the simulator (:func:`executor_pace`): with a simulator in lockstep
(its default) the executor streams at lockstep pace, as fast as physics takes setpoints, because
an experiment has no reason to wait on the wall clock where nothing real moves; without a
simulator (a real robot) it keeps its real-time pace. ``--pace`` (or ``LTODO_PACE``, which the
executor reads itself) overrides that.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from ltodo_msgs import health_pb2

REPO = Path(__file__).resolve().parents[1]
PYTHON_SERVICES = ("simulator", "perception", "topology", "policy", "recorder")
DEFAULT_PORT = 7447
STATE_FILE = "stack.json"
PACES = ("auto", "realtime", "lockstep")


class LaunchError(RuntimeError):
    """The stack could not be started or stopped as asked."""


def default_run_dir() -> Path:
    """Where state and logs go: ``$LTODO_RUN_DIR`` or ``.ltodo/run`` in the working directory."""
    return Path(os.environ.get("LTODO_RUN_DIR", Path.cwd() / ".ltodo" / "run"))


def executor_binary() -> Path:
    """The built ``executor-rs`` binary (``scripts/setup.sh`` builds it)."""
    candidates = []
    if os.environ.get("LTODO_EXECUTOR_BIN"):
        candidates.append(Path(os.environ["LTODO_EXECUTOR_BIN"]))
    target = os.environ.get("CARGO_TARGET_DIR")
    if target:
        candidates.append(Path(target) / "release" / "executor-rs")
    candidates.append(Path.home() / ".cache" / "ltodo" / "cargo-target" / "release" / "executor-rs")
    candidates.append(REPO / "executor-rs" / "target" / "release" / "executor-rs")
    for path in candidates:
        if path.is_file() and os.access(path, os.X_OK):
            return path
    raise LaunchError(
        "executor-rs binary not found (looked in "
        + ", ".join(str(c) for c in candidates)
        + "); build it with `bash scripts/setup.sh` or set LTODO_EXECUTOR_BIN"
    )


def port_open(port: int, host: str = "127.0.0.1") -> bool:
    """True when something accepts TCP connections on ``host:port``."""
    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex((host, port)) == 0


def free_port() -> int:
    """A TCP port that was free a moment ago (for tests and parallel stacks)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def pid_alive(pid: int) -> bool:
    """True when ``pid`` exists and is not a zombie."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def simulator_lockstep(env: Mapping[str, str] | None = None) -> bool:
    """Whether the simulator this launcher starts will run in lockstep: its own setting, resolved
    the way it resolves it (defaults, ``LTODO_CONFIG``, ``LTODO_*``), so the two cannot disagree."""
    from services.runtime.config import load_config
    from services.simulator.service import SimulatorConfig

    return load_config(SimulatorConfig, [], env=os.environ if env is None else env).lockstep


def executor_pace(pace: str, services: tuple[str, ...], env: Mapping[str, str] | None = None) -> str | None:
    """The ``--pace`` to start the executor with, or None to leave it to ``LTODO_PACE``.

    ``auto``: an explicit ``LTODO_PACE`` wins (the executor reads it); otherwise ``lockstep`` when
    the stack runs a simulator in lockstep, ``realtime`` when it runs none (a robot) or one on the
    wall clock (which takes setpoints as they come and must get them at the control rate)."""
    env = os.environ if env is None else env
    if pace not in PACES:
        raise LaunchError(f"unknown pace {pace!r}; known: {', '.join(PACES)}")
    if pace != "auto":
        return pace
    if env.get("LTODO_PACE"):
        return None
    if "simulator" in services and simulator_lockstep(env):
        return "lockstep"
    return "realtime"


@dataclass
class Child:
    """One process of the stack."""

    name: str
    argv: list[str]
    proc: subprocess.Popen | None = None
    #: extra environment (its Zenoh credentials in a secure stack)
    env: dict[str, str] = field(default_factory=dict)

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid


@dataclass
class Stack:
    """The processes of one local deployment and how to start, watch and stop them."""

    run_dir: Path
    port: int = DEFAULT_PORT
    services: tuple[str, ...] = PYTHON_SERVICES
    scale: dict[str, int] = field(default_factory=dict)
    executor: bool = True
    pace: str = "auto"  # the executor's pace: auto (follows the simulator), realtime or lockstep
    #: a router that admits only the stack's own users, each with a random password, and lets only
    #: the policy and the operator command the executor (services.access)
    secure: bool = False
    children: list[Child] = field(default_factory=list)
    users: dict[str, str] = field(default_factory=dict)

    @property
    def users_file(self) -> Path:
        return self.run_dir / "zenoh-users.txt"

    def credentials(self, user: str = "operator") -> dict[str, str]:
        """The environment that logs a client in as ``user`` (empty for an open stack)."""
        if not self.secure:
            return {}
        return {"LTODO_ZENOH_USER": user, "LTODO_ZENOH_PASSWORD": self.users[user]}

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def plan(self) -> list[Child]:
        """Router first, then the executor and the services (with their replicas)."""
        py = [sys.executable, "-m"]
        router = [*py, "services.cli", "router", "--listen", self.endpoint]
        if self.secure:
            router += ["--users", str(self.users_file)]
        out = [Child("router", router)]
        common = ["--connect", self.endpoint]
        if self.executor:
            argv = [str(executor_binary()), "run", *common, "--instance", "executor-1"]
            pace = executor_pace(self.pace, self.services)
            if pace is not None:
                argv += ["--pace", pace]
            out.append(Child("executor-1", argv, env=self._login("executor")))
        for name in self.services:
            if name not in PYTHON_SERVICES:
                raise LaunchError(f"unknown service {name!r}; known: {', '.join(PYTHON_SERVICES)}")
            for i in range(1, self.scale.get(name, 1) + 1):
                argv = [*py, f"services.{name}", *common, "--instance", f"{name}-{i}"]
                if name == "recorder":
                    argv += ["--out-dir", str(self.run_dir / "recordings")]
                out.append(Child(f"{name}-{i}", argv, env=self._login(name)))
        return out

    def _login(self, user: str) -> dict[str, str]:
        return self.credentials(user) if self.secure and user in self.users else {}

    def _spawn(self, child: Child) -> None:
        logs = self.run_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        with open(logs / f"{child.name}.log", "ab") as log:
            child.proc = subprocess.Popen(
                child.argv,
                env={**os.environ, **child.env} if child.env else None,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                cwd=REPO,
            )
        self.children.append(child)

    def start(self, timeout: float = 30.0) -> None:
        """Start everything and wait for every process to report READY (or raise)."""
        if port_open(self.port):
            raise LaunchError(f"port {self.port} is in use: is a stack already up? (`ltodo down`)")
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if self.secure:
            from services.access import write_users

            self.users = write_users(self.users_file, ["executor", *PYTHON_SERVICES, "operator"])
        planned = self.plan()
        try:
            self._spawn(planned[0])
            deadline = time.monotonic() + timeout
            while not port_open(self.port):
                self._check_alive()
                if time.monotonic() > deadline:
                    raise LaunchError(f"router did not listen on {self.endpoint} in {timeout} s")
                time.sleep(0.05)
            for child in planned[1:]:
                self._spawn(child)
            self.write_state(ready=False)
            self.wait_ready(deadline - time.monotonic())
            self.write_state(ready=True)
        except BaseException:
            self.stop()
            raise

    def _check_alive(self) -> None:
        for child in self.children:
            assert child.proc is not None
            code = child.proc.poll()
            if code is not None:
                log = self.run_dir / "logs" / f"{child.name}.log"
                tail = log.read_text(errors="replace").splitlines()[-8:] if log.exists() else []
                raise LaunchError(f"{child.name} exited with code {code}:\n  " + "\n  ".join(tail))

    def expected(self) -> set[str]:
        """Instance names that must report READY."""
        return {c.name for c in self.children if c.name != "router"}

    def statuses(self, timeout: float = 1.0) -> list[health_pb2.ServiceStatus]:
        """Query every status queryable once."""
        from services.runtime.bus import BusError, ZenohBus

        # a stack this object started knows its users; another one's (``ltodo status``) are read once
        env = self.credentials() if self.children else operator_env(self.run_dir)
        bus = ZenohBus.open("client", [self.endpoint], [], env=env)
        try:
            return bus.query(
                "ltodo/status/**", None, health_pb2.ServiceStatus, timeout=timeout, all_replies=True
            )
        except BusError:
            return []
        finally:
            bus.close()

    def wait_ready(self, timeout: float) -> list[health_pb2.ServiceStatus]:
        """Poll health until every expected instance is READY."""
        deadline = time.monotonic() + max(timeout, 1.0)
        while True:
            self._check_alive()
            found = self.statuses()
            ready = {s.instance for s in found if s.state == health_pb2.SERVICE_STATE_READY}
            if self.expected() <= ready:
                return found
            if time.monotonic() > deadline:
                missing = ", ".join(sorted(self.expected() - ready))
                raise LaunchError(f"not ready after {timeout:.0f} s: {missing}")
            time.sleep(0.2)

    def restart(self, name: str, sig: int = signal.SIGTERM, timeout: float = 120.0) -> Child:
        """Stop the one process ``name`` and start it again with the same command line and
        environment; returns the new :class:`Child` once every process is READY again.

        ``sig`` SIGTERM stops it cleanly (a deliberate restart); SIGKILL plays a crash, so what
        the rest of the stack does about a process that vanished mid-work can be tested. The
        state file names the new pid, so ``ltodo down`` stops the new process."""
        old = next((c for c in self.children if c.name == name), None)
        if old is None or old.proc is None:
            raise LaunchError(
                f"no process {name!r} in this stack; it has {', '.join(sorted(self.expected()))}"
            )
        if name == "router":
            raise LaunchError("the router cannot be restarted on its own: every client loses its session")
        self.children.remove(old)
        _signal_group(old.pid, sig)
        try:
            old.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            _signal_group(old.pid, signal.SIGKILL)
            old.proc.wait()
        new = Child(old.name, list(old.argv), env=dict(old.env))
        self._spawn(new)
        self.write_state(ready=False)
        self.wait_ready(timeout)
        self.write_state(ready=True)
        return new

    def write_state(self, ready: bool) -> None:
        state = {
            "supervisor_pid": os.getpid(),
            "port": self.port,
            "ready": ready,
            "secure": self.secure,
            "processes": [{"name": c.name, "pid": c.pid} for c in self.children],
        }
        tmp = self.run_dir / (STATE_FILE + ".tmp")
        tmp.write_text(json.dumps(state, indent=2))
        tmp.replace(self.run_dir / STATE_FILE)

    def stop(self, timeout: float = 30.0) -> list[str]:
        """Stop services and executor, then the router; return names that needed SIGKILL.

        ``timeout`` is generous because the recorder, on SIGTERM, writes its backlog, closes the
        last episode's file and writes that episode's report; the others exit at once."""
        killed: list[str] = []
        rest = [c for c in self.children if c.name != "router"]
        router = [c for c in self.children if c.name == "router"]
        for group in (rest, router):
            killed += terminate([(c.name, c.pid) for c in group], timeout)
            for c in group:
                if c.proc is not None:
                    c.proc.wait()
        self.children.clear()
        (self.run_dir / STATE_FILE).unlink(missing_ok=True)
        return killed


def terminate(procs: list[tuple[str, int]], timeout: float) -> list[str]:
    """SIGTERM each process group, wait, SIGKILL what is left; return the names killed."""
    for _name, pid in procs:
        _signal_group(pid, signal.SIGTERM)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(pid_alive(pid) for _, pid in procs):
        time.sleep(0.05)
    killed = []
    for name, pid in procs:
        if pid_alive(pid):
            _signal_group(pid, signal.SIGKILL)
            killed.append(name)
    return killed


def _signal_group(pid: int, sig: int) -> None:
    try:
        os.killpg(pid, sig)
    except (ProcessLookupError, PermissionError):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, sig)


def read_state(run_dir: Path) -> dict | None:
    """The state file of a running stack, or None."""
    path = run_dir / STATE_FILE
    if not path.exists():
        return None
    return json.loads(path.read_text())


def operator_env(run_dir: Path) -> dict[str, str] | None:
    """The operator's credentials for tools run against the stack of ``run_dir`` when it was
    started ``--secure`` (from its users file); None for an open stack (the process environment
    then decides, e.g. ``LTODO_ZENOH_USER`` set by hand)."""
    state = read_state(run_dir)
    users_file = run_dir / "zenoh-users.txt"
    if not state or not state.get("secure") or not users_file.exists():
        return None
    from services.access import read_users

    users = read_users(users_file)
    return {"LTODO_ZENOH_USER": "operator", "LTODO_ZENOH_PASSWORD": users["operator"]}


def down(run_dir: Path, timeout: float = 20.0) -> tuple[bool, list[str]]:
    """Stop the stack recorded in ``run_dir``; returns (was running, names left that were killed)."""
    state = read_state(run_dir)
    if state is None:
        return False, []
    supervisor = state["supervisor_pid"]
    if supervisor != os.getpid() and pid_alive(supervisor):
        os.kill(supervisor, signal.SIGTERM)
        deadline = time.monotonic() + timeout
        while pid_alive(supervisor) and time.monotonic() < deadline:
            time.sleep(0.05)
    leftovers = [(p["name"], p["pid"]) for p in state["processes"] if pid_alive(p["pid"])]
    if pid_alive(supervisor):
        leftovers.append(("supervisor", supervisor))
    killed = terminate(leftovers, 5.0) if leftovers else []
    (run_dir / STATE_FILE).unlink(missing_ok=True)
    return True, killed


def format_statuses(statuses: list[health_pb2.ServiceStatus]) -> str:
    """A table of instance, state, pid, uptime and capabilities."""
    rows = [("INSTANCE", "STATE", "PID", "UPTIME", "CAPABILITIES")]
    for s in sorted(statuses, key=lambda s: s.instance):
        state = health_pb2.ServiceState.Name(s.state).removeprefix("SERVICE_STATE_")
        rows.append((s.instance, state, str(s.pid), f"{s.uptime:.1f}s", ",".join(s.capabilities) or "-"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows)
