"""Shared fixtures: a real Zenoh router on loopback, the built executor, free ports, whole stacks."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

import pytest

from services import launcher

if TYPE_CHECKING:
    from services.experiment import EpisodeRunner

REPO = Path(__file__).resolve().parents[1]


def spawn(args: list[str], **kwargs) -> subprocess.Popen:
    """Start a long-running service whose stderr goes to a temporary file, read by :func:`log_of`.

    Never a pipe: nobody reads a pipe while the test runs, and a service that logs 64 KiB (a
    chatty executor over a whole module, tracebacks at shutdown) would block on its next write."""
    log = tempfile.TemporaryFile()  # noqa: SIM115 (lives as long as the process; closed with it)
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=log, **kwargs)
    proc.log_file = log  # type: ignore[attr-defined]
    return proc


def log_of(proc: subprocess.Popen, tail: int = 2000) -> str:
    """The last ``tail`` characters a process started by :func:`spawn` wrote to stderr."""
    f = proc.log_file  # type: ignore[attr-defined]
    f.flush()
    f.seek(0)
    return f.read().decode(errors="replace")[-tail:]


def wait_port(port: int, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not launcher.port_open(port):
        if proc.poll() is not None:
            raise RuntimeError(f"process exited with {proc.returncode} before listening on {port}")
        if time.monotonic() > deadline:
            raise TimeoutError(f"nothing listens on {port} after {timeout} s")
        time.sleep(0.05)


def stop_process(proc: subprocess.Popen, timeout: float = 60.0) -> int:
    """SIGTERM, wait, and SIGKILL if it hangs; returns the exit code (negative if killed)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            return proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            raise
    return proc.returncode


def _slow_enabled(config: pytest.Config) -> bool:
    if os.environ.get("CI") or os.environ.get("LTODO_SLOW") == "1":
        return True
    return "slow" in (config.getoption("-m") or "")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """``@pytest.mark.slow`` tests run in CI (``CI`` set), with ``LTODO_SLOW=1`` or ``-m slow``."""
    if _slow_enabled(config):
        return
    skip = pytest.mark.skip(reason="slow: set LTODO_SLOW=1 (CI does) or select -m slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


def start_simulator(router: str, instance: str, scenario: str) -> subprocess.Popen:
    """The simulator service as a client of ``router`` (lockstep, the default)."""
    args = [sys.executable, "-m", "services.simulator", "--connect", router, "--instance", instance]
    return spawn([*args, "--scenario", scenario], cwd=REPO)


def wait_ready(bus, key: str, timeout: float = 120.0):
    """Poll a status key until it answers READY; returns the ServiceStatus."""
    from ltodo_msgs import health_pb2
    from services.runtime.bus import BusError

    deadline = time.monotonic() + timeout
    while True:
        try:
            (s,) = bus.query(key, None, health_pb2.ServiceStatus, timeout=1.0)
            if s.state == health_pb2.SERVICE_STATE_READY:
                return s
        except BusError:
            pass
        if time.monotonic() > deadline:
            raise TimeoutError(f"{key} not ready")
        time.sleep(0.2)


@pytest.fixture
def router() -> Iterator[str]:
    """A Python Zenoh router on a free loopback port; yields its endpoint."""
    port = launcher.free_port()
    args = [sys.executable, "-m", "services.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"]
    proc = spawn(args, cwd=REPO)
    try:
        wait_port(port, proc)
        yield f"tcp/127.0.0.1:{port}"
    finally:
        stop_process(proc)


@pytest.fixture(scope="session")
def executor_bin() -> Path:
    """The release build of executor-rs (``scripts/setup.sh`` builds it before the tests)."""
    try:
        return launcher.executor_binary()
    except launcher.LaunchError as exc:
        pytest.fail(str(exc))


@pytest.fixture
def executor(router: str, executor_bin: Path) -> Iterator[subprocess.Popen]:
    """executor-rs running as a client of ``router``, ready when its status answers."""
    from ltodo_msgs import health_pb2
    from services.runtime.bus import BusError, ZenohBus

    proc = spawn(
        [str(executor_bin), "run", "--connect", router, "--instance", "executor-test"],
        env={**os.environ, "RUST_LOG": "info"},
    )
    bus = ZenohBus.open("client", [router], [])
    try:
        deadline = time.monotonic() + 120  # bounds a hang: a busy machine starts it late
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"executor exited: {log_of(proc)}")
            try:
                bus.query("ltodo/status/executor/*", None, health_pb2.ServiceStatus, timeout=0.5)
                break
            except BusError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        yield proc
    finally:
        bus.close()
        stop_process(proc)


@pytest.fixture
def bus(router: str):
    """A client ZenohBus on ``router``, closed after the test."""
    from services.runtime.bus import ZenohBus

    b = ZenohBus.open("client", [router], [])
    try:
        yield b
    finally:
        b.close()


R = TypeVar("R", bound="EpisodeRunner")

# The policy's wall-clock limit in a whole-stack test: the episodes are deterministic (lockstep),
# only their wall time depends on the machine, and a busy CI machine must not make one time out.
EPISODE_TIME_LIMIT = "7200"


@contextlib.contextmanager
def _whole_stack(run_dir: Path, runner: type[R] | None = None, timeout: float = 120.0) -> Iterator[R]:
    from services.experiment import EpisodeRunner
    from services.runtime.bus import ZenohBus

    mp = pytest.MonkeyPatch()
    mp.setenv("LTODO_TIME_LIMIT", EPISODE_TIME_LIMIT)
    stack = launcher.Stack(run_dir=run_dir, port=launcher.free_port())
    try:
        stack.start(timeout=timeout)
        bus = ZenohBus.open("client", [stack.endpoint], [])
        try:
            yield (runner or EpisodeRunner)(bus)
        finally:
            bus.close()
    finally:
        stack.stop()  # the recorder closes its files (and writes their reports) on SIGTERM
        mp.undo()


@pytest.fixture(scope="session")
def stack_runner(executor_bin: Path) -> Callable[..., AbstractContextManager]:
    """Factory of whole stacks for the tests that run real episodes over them: router, executor-rs
    and every service as separate processes on loopback (the local launcher, as ``ltodo up``).

    ``with stack_runner(run_dir, InspectRunner) as runner:`` starts one in ``run_dir`` on a free
    port (``timeout`` seconds to be ready, 120 by default) with the policy's wall-clock limit
    lifted (``LTODO_TIME_LIMIT``, :data:`EPISODE_TIME_LIMIT`), and gives a runner (default
    :class:`~services.experiment.EpisodeRunner`) on a client bus; leaving the block closes the bus,
    stops the stack and restores the environment. A context manager rather than a fixture of its
    own, so a module fixture can keep the stack for all its tests or stop it before reading what
    it recorded."""
    return _whole_stack


def answered_twice(exchanges: list) -> list[tuple[str, str]]:
    """Pairs of replicas that answered the same request at once (within 1 s) in a recording's
    exchanges: a request served twice, which balancing must never do (tests/test_balance.py,
    tests/compose)."""
    out = []
    for i, a in enumerate(exchanges):
        for b in exchanges[i + 1 :]:
            if a.request == b.request and abs(a.received_ns - b.received_ns) < 1e9:
                out.append((a.instance, b.instance))
    return out
