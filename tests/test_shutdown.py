"""Service processes: clean exit on SIGINT/SIGTERM, refusal to start on a registry mismatch."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from ltodo_msgs import health_pb2, motion_pb2, sim_pb2
from services.runtime.bus import BusError
from services.runtime.node import EXIT_REGISTRY
from services.runtime.registry import DEFAULT_REGISTRY
from services.simulator.world.robot import HOME
from tests.conftest import REPO, log_of, start_simulator, stop_process, wait_ready


def _start(router: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "services.perception", "--connect", router, "--instance", "p-1", *extra],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def _wait_ready(bus, timeout=15.0):
    deadline = time.monotonic() + timeout
    while True:
        try:
            (s,) = bus.query("ltodo/status/perception/p-1", None, health_pb2.ServiceStatus, timeout=0.5)
            return s
        except BusError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_service_stops_cleanly_on_signal(router, bus, sig):
    proc = _start(router)
    try:
        status = _wait_ready(bus)
        assert status.state == health_pb2.SERVICE_STATE_READY
        assert bus.alive("ltodo/alive/perception/*") == ["ltodo/alive/perception/p-1"]
        t0 = time.monotonic()
        proc.send_signal(sig)
        code = proc.wait(timeout=10)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 0, proc.stderr.read().decode()
    assert elapsed < 5.0
    logs = [json.loads(line) for line in proc.stderr.read().decode().splitlines() if line.startswith("{")]
    assert [rec["msg"] for rec in logs][-1] == "stopped"
    assert logs[0]["msg"] == "resolved config" and logs[0]["config"]["instance"] == "p-1"
    # its liveliness token is gone with it
    deadline = time.monotonic() + 5
    while bus.alive("ltodo/alive/perception/*") and time.monotonic() < deadline:
        time.sleep(0.1)
    assert bus.alive("ltodo/alive/perception/*") == []


def test_service_refuses_to_start_on_registry_mismatch(router, tmp_path):
    data = json.loads(DEFAULT_REGISTRY.read_text())
    for entry in data["entries"]:
        if entry["key"] == "ltodo/perception/trace":
            entry["producer"] = "topology"
    bad = tmp_path / "registry.json"
    bad.write_text(json.dumps(data))
    proc = _start(router, "--registry", str(bad))
    code = proc.wait(timeout=20)
    assert code == EXIT_REGISTRY
    assert "refusing to start" in proc.stderr.read().decode()


def test_service_rejects_bad_config_before_connecting():
    proc = subprocess.run(
        [sys.executable, "-m", "services.perception", "--connect", "tcp/127.0.0.1:1", "--log-level", "x"],
        cwd=REPO,
        capture_output=True,
        timeout=30,
        env={"LTODO_CONFIG": "/nonexistent/config.toml", "PATH": "/usr/bin:/bin"},
    )
    assert proc.returncode == 2
    assert b"config file /nonexistent/config.toml" in proc.stderr


def test_simulator_behind_a_setpoint_stream_stops_promptly_and_drops_the_backlog(router, bus):
    """A simulator that fell behind the executor's stream does not replay it after SIGTERM."""
    proc = start_simulator(router, "sim-backlog", "overhand")
    try:
        wait_ready(bus, "ltodo/status/simulator/sim-backlog")
        clocks: list[sim_pb2.SimClock] = []
        bus.subscribe("ltodo/sim/clock", sim_pb2.SimClock, lambda m, _k: clocks.append(m))
        pub = bus.publisher("ltodo/executor/setpoint", motion_pb2.JointSetpoint)
        home = motion_pb2.JointVector(values=HOME["left"].tolist())  # valid, and it changes nothing
        for i in range(20_000):  # 80 s of motion: far more than the simulator takes in a second
            pub.put(motion_pb2.JointSetpoint(command_id=5, index=i, left_position=home))
        time.sleep(1.0)
        # it is behind (read from the published clock: a query would queue behind the backlog)
        assert clocks and 0 < clocks[-1].setpoints_taken < 20_000, clocks[-1:]
        t0 = time.monotonic()
        code = stop_process(proc)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    log = log_of(proc, tail=100_000)
    assert code == 0, log[-2000:]
    assert elapsed < 5.0
    assert "pending samples or queries on bus:ltodo/executor/setpoint" in log
    assert '"level": "error"' not in log  # no handler ran on a closed world
