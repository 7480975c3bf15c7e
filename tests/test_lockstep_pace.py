"""The executor at lockstep pace with the simulator, as separate processes on a real router.

At ``--pace lockstep`` the executor publishes setpoints as fast as the simulator takes them (a
window ahead of what ``ltodo/sim/clock`` reports), so the simulator never builds a backlog: when
the ``MotionResult`` arrives, the simulator has taken every setpoint, one control period of physics
each. Without a simulator the motion fails with a clear timeout instead of streaming into nothing.
How much faster than real time this is goes into ``ltodo bench pace``, not into asserts.
"""

from __future__ import annotations

import os
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from ltodo import yumi
from ltodo_msgs import common_pb2, health_pb2, motion_pb2, sim_pb2
from services.executor_client import ExecutorClient
from services.simulator.client import step_after
from tests.conftest import log_of, spawn, start_simulator, stop_process, wait_ready


def _start_executor(router: str, executor_bin: Path, *flags: str) -> subprocess.Popen:
    proc = spawn(
        [str(executor_bin), "run", "--connect", router, "--instance", "executor-pace", *flags],
        env={k: v for k, v in os.environ.items() if k != "LTODO_PACE"},
    )
    return proc


@pytest.fixture
def lockstep_executor(router: str, executor_bin: Path, bus) -> Iterator[subprocess.Popen]:
    proc = _start_executor(router, executor_bin, "--pace", "lockstep", "--lockstep-window", "8")
    try:
        try:
            wait_ready(bus, "ltodo/status/executor/executor-pace", timeout=20)
        except TimeoutError:
            raise RuntimeError(f"executor not ready: {log_of(proc)}") from None
        yield proc
    finally:
        stop_process(proc)


@pytest.fixture
def simulator(router: str) -> Iterator[subprocess.Popen]:
    proc = start_simulator(router, "sim-pace", "")
    try:
        yield proc
    finally:
        stop_process(proc)


def _details(bus) -> dict[str, str]:
    (status,) = bus.query("ltodo/status/executor/executor-pace", None, health_pb2.ServiceStatus)
    return {kv.key: kv.value for kv in status.details}


def test_a_motion_streams_at_lockstep_pace_and_every_setpoint_is_taken_with_no_backlog(
    bus, lockstep_executor, simulator
):
    wait_ready(bus, "ltodo/status/simulator/sim-pace")
    assert _details(bus)["pace"] == "lockstep"
    clocks: list[sim_pb2.SimClock] = []
    lock = threading.Lock()

    def on_clock(msg, _key):
        with lock:
            clocks.append(msg)

    bus.subscribe("ltodo/sim/clock", sim_pb2.SimClock, on_clock)
    (before,) = bus.query("ltodo/sim/step", sim_pb2.StepRequest(), sim_pb2.StepReply)
    client = ExecutorClient(bus)
    (left,) = yumi.random_targets(np.random.default_rng(5), 1, fraction=0.3)
    cmd = motion_pb2.MotionCommand(
        joint_move=motion_pb2.JointMove(arm=motion_pb2.ARM_LEFT, left=motion_pb2.JointVector(values=left))
    )
    motion = client.run(cmd)
    assert motion.ack.accepted, motion.ack.error.message
    assert motion.result.status == motion_pb2.MOTION_STATUS_SUCCEEDED, motion.result.error.message
    n = motion.result.setpoints_sent
    assert n == motion.ack.planned_setpoints and n > 50, n
    assert [s.index for s in motion.setpoints] == list(range(n)) and motion.setpoints[-1].last

    # No backlog: when the result is in, the simulator has already taken all n (a plain step
    # request, not one that waits for them), one control period of physics each.
    (now,) = bus.query("ltodo/sim/step", sim_pb2.StepRequest(), sim_pb2.StepReply)
    assert (now.clock.last_command_id, now.clock.setpoints_taken) == (motion.ack.command_id, n)
    assert now.clock.step - before.clock.step == n
    # Every setpoint was taken and reported, one clock each, in order: the executor's flow control.
    with lock:
        counts = [c.setpoints_taken for c in clocks if c.last_command_id == motion.ack.command_id]
    assert counts == list(range(1, n + 1))

    # The simulated arm went where it was sent.
    step_after(bus, None, steps=250)
    state = _robot_state(bus)
    assert state is not None, "no robot state from the simulator"
    np.testing.assert_allclose(state.left_position.values, left, atol=0.02)


def _robot_state(bus) -> motion_pb2.RobotState | None:
    """The simulator's robot state after one more step."""
    got: list[motion_pb2.RobotState] = []
    event = threading.Event()

    def keep(msg, _key):
        got.append(msg)
        event.set()

    bus.subscribe("ltodo/sim/robot_state", motion_pb2.RobotState, keep)
    step_after(bus, None, steps=1)
    event.wait(5.0)
    return got[-1] if got else None


def test_without_a_simulator_a_lockstep_motion_fails_with_a_clear_timeout(router, executor_bin, bus):
    proc = _start_executor(router, executor_bin, "--pace", "lockstep", "--lockstep-stall-ms", "300")
    try:
        wait_ready(bus, "ltodo/status/executor/executor-pace", timeout=20)
        client = ExecutorClient(bus)
        (left,) = yumi.random_targets(np.random.default_rng(6), 1, fraction=0.2)
        cmd = motion_pb2.MotionCommand(
            joint_move=motion_pb2.JointMove(arm=motion_pb2.ARM_LEFT, left=motion_pb2.JointVector(values=left))
        )
        motion = client.run(cmd, timeout=20.0)
        assert motion.ack.accepted, motion.ack.error.message
        assert motion.result.status == motion_pb2.MOTION_STATUS_FAILED
        assert motion.result.error.code == common_pb2.ERROR_CODE_TIMEOUT
        assert "took no setpoint" in motion.result.error.message, motion.result.error.message
        assert motion.result.setpoints_sent == 16  # one window (the default), then nothing more
        # The executor is free again: the next command is accepted, not refused as busy.
        again = client.submit(cmd)
        assert again.accepted, again.error.message
    finally:
        stop_process(proc)


def test_an_estop_ends_a_lockstep_motion(bus, lockstep_executor, simulator):
    wait_ready(bus, "ltodo/status/simulator/sim-pace")
    client = ExecutorClient(bus)
    (left,) = yumi.random_targets(np.random.default_rng(7), 1, fraction=0.6)
    move = client.submit(
        motion_pb2.MotionCommand(
            joint_move=motion_pb2.JointMove(
                arm=motion_pb2.ARM_LEFT, left=motion_pb2.JointVector(values=left), speed_scale=0.2
            )
        )
    )
    assert move.accepted, move.error.message
    stop = client.submit(motion_pb2.MotionCommand(estop=motion_pb2.EStop(reason="test")))
    assert stop.accepted, stop.error.message
    done = client.wait(move.command_id, timeout=20.0)
    assert done is not None and done.result.status == motion_pb2.MOTION_STATUS_ESTOPPED
    assert done.result.setpoints_sent < move.planned_setpoints
