"""Simulator and executor as separate processes on a real router, in lockstep.

The executor's setpoints drive the simulated YuMi: physics advances exactly one control period per
setpoint, and the simulated arms end where the move was commanded."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from ltodo import yumi
from ltodo_msgs import motion_pb2, sim_pb2
from services.executor_client import ExecutorClient
from services.simulator.client import step_after
from tests.conftest import start_simulator, stop_process, wait_ready

pytestmark = pytest.mark.usefixtures("executor")

HANG = 120.0  # seconds: bounds a hang only; a busy machine may need far longer than an idle one


@pytest.fixture
def simulator(router):
    proc = start_simulator(router, "sim-test", "")
    try:
        yield proc
    finally:
        stop_process(proc)


def test_setpoints_drive_the_simulated_robot_in_lockstep(bus, simulator):
    wait_ready(bus, "ltodo/status/simulator/sim-test")
    latest: list[motion_pb2.RobotState] = []
    arrived = threading.Condition()

    def keep(msg, _key):
        with arrived:
            latest.append(msg)
            arrived.notify_all()

    bus.subscribe("ltodo/sim/robot_state", motion_pb2.RobotState, keep)
    (before,) = bus.query("ltodo/sim/step", sim_pb2.StepRequest(steps=1), sim_pb2.StepReply, timeout=HANG)
    assert not before.error.code, before.error.message
    client = ExecutorClient(bus)
    (left,) = yumi.random_targets(np.random.default_rng(11), 1, fraction=0.15)
    cmd = motion_pb2.MotionCommand(
        joint_move=motion_pb2.JointMove(arm=motion_pb2.ARM_LEFT, left=motion_pb2.JointVector(values=left))
    )
    motion = client.run(cmd, timeout=HANG)
    assert motion.ack.accepted, motion.ack.error.message
    assert motion.result.status == motion_pb2.MOTION_STATUS_SUCCEEDED
    n = motion.result.setpoints_sent
    # the simulator took every setpoint: its clock moved by exactly n control periods (1 step each)
    after = step_after(bus, motion.result, steps=1, timeout=HANG)
    assert (after.last_command_id, after.setpoints_taken) == (motion.ack.command_id, n)
    assert after.step - before.clock.step == n + 1
    # let the position controllers settle, then the arm is where it was sent: the state published
    # for the last of those steps (it carries the sim time in its stamp), however late it arrives
    settled = step_after(bus, None, steps=250, timeout=HANG)
    with arrived:
        assert arrived.wait_for(lambda: latest and latest[-1].header.stamp_ns >= settled.sim_time_ns, HANG)
        state = latest[-1]
    np.testing.assert_allclose(state.left_position.values, left, atol=0.02)
