"""A cage-pinch dilation planned by executor-rs, executed by the simulator in lockstep.

The executor expands the primitive (approach, descend, CAGE + PINCH, pull, OPEN, retreat) and
streams setpoints and gripper commands; the simulator's ground truth shows the pinched cable point
pulled away from the caged one by half the commanded distance (each gripper moves half), and the
two points about the commanded distance further apart than before."""

from __future__ import annotations

import numpy as np
import pytest

from ltodo_msgs import common_pb2, motion_pb2, sim_pb2
from services.executor_client import ExecutorClient
from tests.conftest import start_simulator, stop_process, wait_ready

pytestmark = pytest.mark.usefixtures("executor")

DISTANCE = 0.08  # m, commanded pull
TOP_DOWN = common_pb2.Quaternion(x=1.0, y=0.0, z=0.0, w=0.0)  # tool z axis pointing down


@pytest.fixture
def simulator(router):
    proc = start_simulator(router, "sim-prim", "overhand")
    try:
        yield proc
    finally:
        stop_process(proc)


def _centreline(bus) -> np.ndarray:
    (reply,) = bus.query("ltodo/sim/ground_truth", sim_pb2.GroundTruthRequest(), sim_pb2.GroundTruthReply)
    assert not reply.error.code, reply.error.message
    return np.array([[p.x, p.y, p.z] for p in reply.truth.cables[0].centreline])


def _pick(points: np.ndarray, side: float) -> int:
    """Index of the centreline point nearest the middle of one arm's reachable band."""
    goal = np.array([0.39, side * 0.2])
    d = np.linalg.norm(points[:, :2] - goal, axis=1)
    return int(np.argmin(d))


def _grasp(arm: int, p: np.ndarray) -> motion_pb2.GraspTarget:
    z = max(float(p[2]), 0.008)  # the fingertips reach 3.7 mm past the tool centre point
    return motion_pb2.GraspTarget(
        arm=arm,
        pose=common_pb2.Pose(
            position=common_pb2.Vector3(x=float(p[0]), y=float(p[1]), z=z), orientation=TOP_DOWN
        ),
    )


def test_cage_pinch_dilation_pulls_the_cable_points_apart(bus, simulator):
    try:
        wait_ready(bus, "ltodo/status/simulator/sim-prim")
    except TimeoutError:
        if simulator.poll() is not None:
            raise RuntimeError(f"simulator exited: {simulator.stderr.read().decode()[-2000:]}") from None
        raise
    before = _centreline(bus)
    cage_i = _pick(before, +1.0)
    pinch_j = _pick(before, -1.0)
    for idx, side in ((cage_i, 1.0), (pinch_j, -1.0)):
        x, y = before[idx, :2]
        if not (0.28 <= x <= 0.5 and 0.05 <= side * y <= 0.35):
            pytest.skip(f"the overhand cable has no point in the reach of both arms ({x:.2f}, {y:.2f})")
    gripper_cmds: list[motion_pb2.GripperCommand] = []
    bus.subscribe("ltodo/executor/gripper", motion_pb2.GripperCommand, lambda m, _k: gripper_cmds.append(m))
    client = ExecutorClient(bus)
    cmd = motion_pb2.MotionCommand(
        cage_pinch_dilation=motion_pb2.CagePinchDilation(
            cage=_grasp(motion_pb2.ARM_LEFT, before[cage_i]),
            pinch=_grasp(motion_pb2.ARM_RIGHT, before[pinch_j]),
            distance=DISTANCE,
        )
    )
    motion = client.run(cmd, timeout=90.0)
    assert motion.ack.accepted, motion.ack.error.message
    assert motion.result.status == motion_pb2.MOTION_STATUS_SUCCEEDED, motion.result.error.message
    # let the released cable settle
    bus.query("ltodo/sim/step", sim_pb2.StepRequest(steps=250), sim_pb2.StepReply)
    after = _centreline(bus)

    actions = [c.action for c in gripper_cmds if c.command_id == motion.ack.command_id]
    open_, cage, pinch = (
        motion_pb2.GRIPPER_ACTION_OPEN,
        motion_pb2.GRIPPER_ACTION_CAGE,
        motion_pb2.GRIPPER_ACTION_PINCH,
    )
    assert actions == [open_, open_, cage, pinch, open_, open_], actions

    u = before[pinch_j, :2] - before[cage_i, :2]
    u /= np.linalg.norm(u)
    moved = float(np.dot(after[pinch_j, :2] - before[pinch_j, :2], u))
    assert abs(moved - DISTANCE / 2) < 0.015, f"pinched point moved {moved:.3f} m along the pull"
    gap_before = np.linalg.norm(before[pinch_j, :2] - before[cage_i, :2])
    gap_after = np.linalg.norm(after[pinch_j, :2] - after[cage_i, :2])
    # The caged side is dragged along too (the cable slides only once it is taut): the points end
    # about the commanded distance further apart (measured: +0.085 m for 0.08 m).
    assert abs((gap_after - gap_before) - DISTANCE) < 0.02, (gap_before, gap_after)
