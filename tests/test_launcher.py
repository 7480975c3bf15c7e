"""``ltodo up`` / ``ltodo down`` / ``ltodo episode``: start everything, stop everything, nothing left."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from services import launcher
from tests.conftest import REPO

# Seconds that bound a hang only: a stack of eight processes starts slowly on a busy machine, so the
# stack's own readiness bound is raised from its 60 s default too.
HANG = 600.0
READY = ("--timeout", "300")


def _ltodo(*args: str, timeout: float = HANG) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _assert_all_gone(pids: list[int]) -> None:
    deadline = time.monotonic() + 60
    while any(launcher.pid_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert [p for p in pids if launcher.pid_alive(p)] == []


def test_up_detach_then_down_leaves_no_process(tmp_path, executor_bin):
    port = launcher.free_port()
    run_dir = tmp_path / "run"
    up = _ltodo(
        "up", "--detach", "--port", str(port), "--run-dir", str(run_dir), "--scale", "perception=2", *READY
    )
    assert up.returncode == 0, up.stderr + up.stdout
    state = json.loads((run_dir / "stack.json").read_text())
    names = {p["name"] for p in state["processes"]}
    assert names == {
        "router",
        "executor-1",
        "simulator-1",
        "perception-1",
        "perception-2",
        "topology-1",
        "policy-1",
        "recorder-1",
    }
    for name in names - {"router"}:
        assert name in up.stdout and "READY" in up.stdout
    pids = [p["pid"] for p in state["processes"]] + [state["supervisor_pid"]]
    assert all(launcher.pid_alive(p) for p in pids)

    status = _ltodo("status", "--port", str(port), "--timeout", "30")
    assert status.returncode == 0 and "executor-1" in status.stdout

    down = _ltodo("down", "--run-dir", str(run_dir))
    assert down.returncode == 0, down.stderr
    assert "had to kill" not in down.stdout  # everything stopped on SIGTERM
    _assert_all_gone(pids)
    assert not launcher.port_open(port)
    assert not (run_dir / "stack.json").exists()
    assert list((run_dir / "recordings").glob("*.mcap")), "recorder closed its file"


def test_foreground_up_stops_everything_on_ctrl_c(tmp_path, executor_bin):
    port = launcher.free_port()
    run_dir = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "up", "--port", str(port), "--run-dir", str(run_dir), *READY],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + HANG
        state = None
        while time.monotonic() < deadline:
            state = launcher.read_state(run_dir)
            if state and state["ready"]:
                break
            assert proc.poll() is None, proc.stderr.read()
            time.sleep(0.1)
        assert state and state["ready"]
        pids = [p["pid"] for p in state["processes"]]
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=HANG)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "stack stopped" in out and "killed" not in out
    _assert_all_gone(pids)


def test_down_without_a_stack_says_so(tmp_path):
    out = _ltodo("down", "--run-dir", str(tmp_path))
    assert out.returncode == 0 and "no stack" in out.stdout


def test_episode_main_job_runs_on_a_fresh_stack(tmp_path, executor_bin):
    port = launcher.free_port()
    out = _ltodo(
        "episode", "--port", str(port), "--run-dir", str(tmp_path / "run"), "--task", "motion-check",
        "--max-actions", "2", *READY,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr + out.stdout
    assert "policy: SUCCEEDED (done) after 4 actions" in out.stdout
    assert not launcher.port_open(port)


def test_unknown_task_fails_clearly(tmp_path, executor_bin):
    port = launcher.free_port()
    out = _ltodo("episode", "--port", str(port), "--run-dir", str(tmp_path / "run"), "--task", "juggle")
    assert out.returncode == 2
    assert "unknown task 'juggle'; available: demo, inspect, motion-check, untangle" in out.stderr
    assert not launcher.port_open(port)  # refused before any stack was started


def test_the_executor_paces_in_lockstep_with_a_lockstep_simulator_and_in_real_time_otherwise():
    sim = ("simulator", "policy")
    assert launcher.executor_pace("auto", sim, env={}) == "lockstep"  # the simulator's default
    assert launcher.executor_pace("auto", sim, env={"LTODO_LOCKSTEP": "0"}) == "realtime"
    assert launcher.executor_pace("auto", ("policy",), env={}) == "realtime"  # a robot
    assert launcher.executor_pace("auto", sim, env={"LTODO_PACE": "realtime"}) is None  # it reads it
    assert launcher.executor_pace("realtime", sim, env={}) == "realtime"
    assert launcher.executor_pace("lockstep", ("policy",), env={}) == "lockstep"
    with pytest.raises(launcher.LaunchError, match="unknown pace"):
        launcher.executor_pace("fast", sim, env={})


def test_the_stack_starts_the_executor_with_the_pace_it_chose(tmp_path, executor_bin, monkeypatch):
    monkeypatch.delenv("LTODO_PACE", raising=False)
    monkeypatch.delenv("LTODO_LOCKSTEP", raising=False)
    monkeypatch.delenv("LTODO_CONFIG", raising=False)
    (executor,) = [c for c in launcher.Stack(run_dir=tmp_path).plan() if c.name == "executor-1"]
    assert executor.argv[-2:] == ["--pace", "lockstep"]
    robot = launcher.Stack(run_dir=tmp_path, services=("policy",))
    (executor,) = [c for c in robot.plan() if c.name == "executor-1"]
    assert executor.argv[-2:] == ["--pace", "realtime"]
