"""`ltodo health` (what the compose healthchecks run) and `--connect` (episodes on a stack this
command did not start, e.g. under compose), over a real router."""

from __future__ import annotations

import subprocess
import sys

from services.runtime.bus import ZenohBus
from services.runtime.config import RuntimeConfig
from services.runtime.node import Service, ServiceContext, start
from services.runtime.registry import DEFAULT_REGISTRY, Registry
from tests.conftest import REPO


class Idle(Service):
    """A service that only answers its status: READY once started."""

    name = "idle"
    declarations = []

    def run(self, ctx: ServiceContext) -> None:
        pass


def ltodo(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", *args], cwd=REPO, capture_output=True, text=True, timeout=60
    )


def test_health_answers_for_a_ready_instance_and_fails_for_others(router):
    bus = ZenohBus.open("client", [router], [])
    try:
        start(Idle(), RuntimeConfig(instance="idle-host1-7", tap=False), bus, Registry.load(DEFAULT_REGISTRY))
        ok = ltodo("health", "idle", "--instance", "idle-host1-*", "--connect", router)
        assert ok.returncode == 0 and "idle-host1-7 READY" in ok.stdout, ok.stderr
        other = ltodo("health", "idle", "--instance", "idle-host2-*", "--connect", router, "--timeout", "1")
        assert other.returncode == 1 and "no reply" in other.stderr
        none = ltodo("health", "perception", "--connect", router, "--timeout", "1")
        assert none.returncode == 1 and "ltodo/status/perception/*" in none.stderr
    finally:
        bus.close()


def test_health_refuses_a_key_expression_it_was_not_given_as_one_chunk(router):
    bad = ltodo("health", "idle/**", "--connect", router)
    assert bad.returncode == 2 and "bad service" in bad.stderr


def test_an_episode_on_a_stack_that_is_not_ready_says_what_is_missing_and_starts_nothing(router, tmp_path):
    proc = ltodo("episode", "--connect", router, "--timeout", "3", "--run-dir", str(tmp_path))
    assert proc.returncode == 1
    assert (
        "not ready on" in proc.stderr and "executor, simulator, perception, topology, policy" in proc.stderr
    )
    assert not (tmp_path / "stack.json").exists() and not (tmp_path / "logs").exists()


def test_the_executor_answers_its_own_healthcheck(router, executor, executor_bin):
    """`executor-rs health`: the executor image's healthcheck (it has no shell or Python)."""

    def health(*args: str) -> subprocess.CompletedProcess:
        cmd = [str(executor_bin), "health", "--connect", router, *args]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=60)

    ok = health("--instance", "executor-test")
    assert ok.returncode == 0 and "executor-test READY" in ok.stdout, ok.stderr
    other = health("--instance", "executor-other", "--timeout-ms", "1000")
    assert other.returncode == 1 and "no reply on ltodo/status/executor/executor-other" in other.stderr
