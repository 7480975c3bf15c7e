"""Shared fixtures: a real Zenoh router on loopback, the built executor, free ports."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from services import launcher

REPO = Path(__file__).resolve().parents[1]


def wait_port(port: int, proc: subprocess.Popen, timeout: float = 15.0) -> None:
    deadline = time.monotonic() + timeout
    while not launcher.port_open(port):
        if proc.poll() is not None:
            raise RuntimeError(f"process exited with {proc.returncode} before listening on {port}")
        if time.monotonic() > deadline:
            raise TimeoutError(f"nothing listens on {port} after {timeout} s")
        time.sleep(0.05)


def stop_process(proc: subprocess.Popen, timeout: float = 10.0) -> int:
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
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.simulator",
            "--connect",
            router,
            "--instance",
            instance,
            "--scenario",
            scenario,
        ],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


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
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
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

    proc = subprocess.Popen(
        [str(executor_bin), "run", "--connect", router, "--instance", "executor-test"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env={**os.environ, "RUST_LOG": "info"},
    )
    bus = ZenohBus.open("client", [router], [])
    try:
        deadline = time.monotonic() + 20
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"executor exited: {proc.stderr.read().decode()[-2000:]}")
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
