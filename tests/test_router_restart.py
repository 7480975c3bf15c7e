"""The router restarted: every process reconnects by itself (issue 16's faults).

Services and the executor are Zenoh clients of one router. When it dies and a new one listens on
the same endpoint, each client session finds it again on its own (Zenoh retries its configured
endpoints), its queryables and liveliness tokens are declared again, and nothing has to be
restarted. Measured here: about 1.5 s from the new router's start to every status answering.
"""

from __future__ import annotations

import sys
import time

import pytest

from ltodo_msgs import health_pb2
from services import launcher
from services.runtime.bus import NoReply, ZenohBus
from tests.conftest import REPO, spawn, stop_process, wait_port


def _answering(bus: ZenohBus) -> set[str]:
    try:
        replies = bus.query("ltodo/status/**", None, health_pb2.ServiceStatus, timeout=2.0, all_replies=True)
    except NoReply:
        return set()
    return {r.instance for r in replies}


def _wait_for(bus: ZenohBus, expected: set[str], timeout: float) -> float:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if _answering(bus) >= expected:
            return time.monotonic() - t0
        time.sleep(0.3)
    raise AssertionError(
        f"only {sorted(_answering(bus))} answered within {timeout} s, expected {sorted(expected)}"
    )


@pytest.mark.slow
def test_every_process_reconnects_to_a_restarted_router(tmp_path, executor_bin):
    stack = launcher.Stack(run_dir=tmp_path, port=launcher.free_port(), services=("topology", "policy"))
    stack.start(timeout=120.0)
    expected = {"executor-1", "topology-1", "policy-1"}
    router_args = [sys.executable, "-m", "services.cli", "router", "--listen", stack.endpoint]
    replacement = None
    bus = ZenohBus.open("client", [stack.endpoint], [])
    try:
        _wait_for(bus, expected, 30)
        router = next(c for c in stack.children if c.name == "router")
        assert router.proc is not None
        router.proc.kill()
        router.proc.wait(10)
        assert _answering(bus) == set(), "with the router gone nobody is reachable"
        replacement = spawn(router_args, cwd=REPO)
        wait_port(stack.port, replacement)
        took = _wait_for(bus, expected, 30)
        assert took < 30
        # the services' own declarations are back too, not only their status: liveliness tokens
        alive = set(bus.alive("ltodo/alive/**"))
        assert {"ltodo/alive/executor/executor-1", "ltodo/alive/topology/topology-1"} <= alive
        assert all(c.proc is not None and c.proc.poll() is None for c in stack.children if c.name != "router")
    finally:
        bus.close()
        if replacement is not None:
            stop_process(replacement)
        stack.stop()
