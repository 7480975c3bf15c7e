"""Shared fixtures: a real Zenoh router on loopback, the built executor, free ports."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from services import launcher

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
