"""Service processes: clean exit on SIGINT/SIGTERM, refusal to start on a registry mismatch."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

from ltodo_msgs import health_pb2, motion_pb2, sim_pb2
from services.runtime.node import EXIT_REGISTRY
from services.runtime.registry import DEFAULT_REGISTRY
from services.simulator.world.robot import HOME
from tests.conftest import REPO, log_of, start_simulator, stop_process, wait_ready

HANG = 120.0  # seconds: bounds a hang only; nothing here should take more than a few on any machine


def _start(router: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "services.perception", "--connect", router, "--instance", "p-1", *extra],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_service_stops_cleanly_on_signal(router, bus, sig):
    proc = _start(router)
    try:
        # its status answers STARTING while it loads its networks, then READY
        status = wait_ready(bus, "ltodo/status/perception/p-1", HANG)
        assert status.state == health_pb2.SERVICE_STATE_READY and status.instance == "p-1"
        # the token may reach the router after the status queryable: wait for it
        deadline = time.monotonic() + HANG
        while not bus.alive("ltodo/alive/perception/*") and time.monotonic() < deadline:
            time.sleep(0.1)
        assert bus.alive("ltodo/alive/perception/*", timeout=HANG) == ["ltodo/alive/perception/p-1"]
        proc.send_signal(sig)
        code = proc.wait(timeout=HANG)  # a hang fails here; how fast it stops is not the verdict
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 0, proc.stderr.read().decode()
    logs = [json.loads(line) for line in proc.stderr.read().decode().splitlines() if line.startswith("{")]
    assert [rec["msg"] for rec in logs][-1] == "stopped"
    assert logs[0]["msg"] == "resolved config" and logs[0]["config"]["instance"] == "p-1"
    # its liveliness token is gone with it
    deadline = time.monotonic() + HANG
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
    code = proc.wait(timeout=HANG)
    assert code == EXIT_REGISTRY
    assert "refusing to start" in proc.stderr.read().decode()


def test_service_rejects_bad_config_before_connecting():
    proc = subprocess.run(
        [sys.executable, "-m", "services.perception", "--connect", "tcp/127.0.0.1:1", "--log-level", "x"],
        cwd=REPO,
        capture_output=True,
        timeout=HANG,
        env={"LTODO_CONFIG": "/nonexistent/config.toml", "PATH": "/usr/bin:/bin"},
    )
    assert proc.returncode == 2
    assert b"config file /nonexistent/config.toml" in proc.stderr


def test_simulator_behind_a_setpoint_stream_stops_promptly_and_drops_the_backlog(router, bus):
    """A simulator that fell behind the executor's stream does not replay it after SIGTERM.

    Event-driven: it waits for the first clock that shows setpoints taken (however long a busy
    machine needs), and the verdict is the count the simulator logs as dropped, not a stopwatch."""
    n = 20_000  # 80 s of motion at 4 ms: minutes of physics on this machine, so it is always behind
    proc = start_simulator(router, "sim-backlog", "overhand")
    try:
        wait_ready(bus, "ltodo/status/simulator/sim-backlog")
        clocks: list[sim_pb2.SimClock] = []
        taking = threading.Event()

        def on_clock(m: sim_pb2.SimClock, _k: str) -> None:
            clocks.append(m)
            if m.setpoints_taken > 0:
                taking.set()

        bus.subscribe("ltodo/sim/clock", sim_pb2.SimClock, on_clock)
        pub = bus.publisher("ltodo/executor/setpoint", motion_pb2.JointSetpoint)
        home = motion_pb2.JointVector(values=HOME["left"].tolist())  # valid, and it changes nothing
        for i in range(n):
            pub.put(motion_pb2.JointSetpoint(command_id=5, index=i, left_position=home))
        # it is taking them, and behind (read from the published clock: a query would queue behind
        # the backlog)
        assert taking.wait(HANG), f"no clock with setpoints taken: {clocks[-1:]}"
        taken = clocks[-1].setpoints_taken
        assert 0 < taken < n, clocks[-1]
        code = stop_process(proc, timeout=HANG)  # replaying the backlog would outlast any bound
    finally:
        if proc.poll() is None:
            proc.kill()
    log = log_of(proc, tail=100_000)
    assert code == 0, log[-2000:]
    dropped = re.search(r"dropped (\d+) pending samples or queries on bus:ltodo/executor/setpoint", log)
    assert dropped, log[-2000:]
    # what was still queued at SIGTERM was dropped, not played: at least one setpoint, and no more
    # than were left after the clock seen above (some may have been dropped by the transport)
    assert 0 < int(dropped.group(1)) <= n - taken
    assert '"level": "error"' not in log  # no handler ran on a closed world
