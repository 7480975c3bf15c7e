"""Primitives planned by executor-rs, executed by the simulator in lockstep, do what they say.

The executor expands a primitive (approach, descend, CAGE / PINCH, pull or translate, OPEN,
retreat) and streams setpoints with the gripper commands on them. Two kinds of check:

- **Replay** (the exact claim): the executor's own setpoint stream, recorded from the bus, drives
  the simulator's world in lockstep in this process (gripper commands first, then one control
  period of physics per setpoint, as the simulator service does), so the cable can be measured at
  the instant the gripper opens. There, a cage-pinch dilation has pulled the pinched cable point by
  half the commanded distance along the line between the grippers (the other gripper pulls the
  other half) and a perturbation has moved the grasped point by the offset, both within 2 mm.
- **End to end** through the simulator service: measured after the release and a settle, which
  adds what the cable itself does once let go: the stretched capsule chain gives back a little
  (measured 1-3 mm), so the tolerance there is 6 mm.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from ltodo_msgs import common_pb2, motion_pb2, sim_pb2
from services.executor_client import ExecutorClient
from services.simulator.client import step_after
from services.simulator.world.world import PhysicsParams, World
from tests.conftest import log_of, start_simulator, stop_process, wait_ready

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
    (reply,) = bus.query(
        "ltodo/sim/ground_truth", sim_pb2.GroundTruthRequest(), sim_pb2.GroundTruthReply, timeout=120.0
    )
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
            raise RuntimeError(f"simulator exited: {log_of(simulator)}") from None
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
    # once the simulator has taken the last setpoint (it may run behind), let the cable settle
    step_after(bus, motion.result, steps=250, timeout=120.0)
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
    # After release and settling (see the module docs for the exact check at release).
    assert abs(moved - DISTANCE / 2) < 0.006, f"pinched point moved {moved:.3f} m along the pull"
    gap_before = np.linalg.norm(before[pinch_j, :2] - before[cage_i, :2])
    gap_after = np.linalg.norm(after[pinch_j, :2] - after[cage_i, :2])
    # The caged side is dragged along too (the cable slides only once it is taut): the points end
    # about the commanded distance further apart (measured: +0.085 m for 0.08 m).
    assert abs((gap_after - gap_before) - DISTANCE) < 0.02, (gap_before, gap_after)


# --- replay: the executor's stream into the simulator's world, measured at release ------------------

_KINDS = {motion_pb2.GRIPPER_ACTION_PINCH: "pinch", motion_pb2.GRIPPER_ACTION_CAGE: "cage"}


def _record(bus, cmd: motion_pb2.MotionCommand) -> list[motion_pb2.JointSetpoint]:
    """Runs ``cmd`` on the executor (no simulator attached) and returns its setpoints in order."""
    got: list[motion_pb2.JointSetpoint] = []
    bus.subscribe("ltodo/executor/setpoint", motion_pb2.JointSetpoint, lambda m, _k: got.append(m))
    motion = ExecutorClient(bus).run(cmd, timeout=90.0)
    assert motion.ack.accepted, motion.ack.error.message
    assert motion.result.status == motion_pb2.MOTION_STATUS_SUCCEEDED, motion.result.error.message
    deadline = time.monotonic() + 120  # bounds a hang: the setpoints trail the result on a busy bus
    mine = lambda: [m for m in got if m.command_id == motion.ack.command_id]  # noqa: E731
    while len(mine()) < motion.result.setpoints_sent and time.monotonic() < deadline:
        time.sleep(0.05)
    stream = sorted(mine(), key=lambda m: m.index)
    assert [m.index for m in stream] == list(range(len(stream)))
    return stream


def _replay(world: World, stream, arm: str, point: int) -> np.ndarray:
    """Lockstep replay; returns the centreline point ``point`` (x, y) when ``arm`` opens on it."""
    at_release = None
    for m in stream:
        for g in m.grippers:
            name = "left" if g.arm == motion_pb2.ARM_LEFT else "right"
            if g.action == motion_pb2.GRIPPER_ACTION_OPEN:
                if name == arm and name in world.grasps and at_release is None:
                    at_release = world.centrelines()[0][point, :2].copy()
                world.release(name)
                world.robot.set_fingers(name, 0.025)
            else:
                world.grasp(name, _KINDS[g.action])
        world.set_joint_targets(list(m.left_position.values), list(m.right_position.values))
        world.step(1)  # physics_rate 250 Hz x 4 ms period: one step per setpoint
    assert at_release is not None, f"the {arm} gripper never opened on the cable"
    return at_release


@pytest.fixture
def world():
    w = World(physics=PhysicsParams(rate=250.0))
    try:
        w.load("overhand", 0)
        yield w
    finally:
        w.close()


def test_replayed_dilation_pulls_the_pinched_point_by_half_the_distance(bus, world):
    before = world.centrelines()[0]
    cage_i, pinch_j = _pick(before, +1.0), _pick(before, -1.0)
    cmd = motion_pb2.MotionCommand(
        cage_pinch_dilation=motion_pb2.CagePinchDilation(
            cage=_grasp(motion_pb2.ARM_LEFT, before[cage_i]),
            pinch=_grasp(motion_pb2.ARM_RIGHT, before[pinch_j]),
            distance=DISTANCE,
        )
    )
    stream = _record(bus, cmd)
    released = _replay(world, stream, "right", pinch_j)
    u = before[pinch_j, :2] - before[cage_i, :2]
    u /= np.linalg.norm(u)
    moved = released - before[pinch_j, :2]
    along = float(np.dot(moved, u))
    across = float(np.linalg.norm(moved - along * u))
    assert abs(along - DISTANCE / 2) < 0.002, f"pinched point moved {along:.4f} m along the pull at release"
    assert across < 0.002, f"and {across:.4f} m across it"


def test_replayed_perturbation_moves_the_point_by_the_offset(bus, world):
    before = world.centrelines()[0]
    j = _pick(before, -1.0)
    offset = np.array([0.03, -0.025])
    cmd = motion_pb2.MotionCommand(
        perturbation=motion_pb2.Perturbation(
            grasp=_grasp(motion_pb2.ARM_RIGHT, before[j]),
            offset=common_pb2.Vector3(x=float(offset[0]), y=float(offset[1]), z=0.0),
        )
    )
    stream = _record(bus, cmd)
    released = _replay(world, stream, "right", j)
    error = float(np.linalg.norm(released - before[j, :2] - offset))
    assert error < 0.002, f"grasped point is {error:.4f} m from where the offset puts it, at release"
    # Once let go and settled, the cable keeps the move (it gives back a few millimetres at most).
    world.step(250)
    settled = world.centrelines()[0][j, :2]
    assert float(np.linalg.norm(settled - before[j, :2] - offset)) < 0.006
