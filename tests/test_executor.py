"""Python client <-> running executor-rs over a real router on loopback."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ltodo import yumi
from ltodo_msgs import common_pb2, health_pb2, motion_pb2
from services.executor_client import ExecutorClient

pytestmark = pytest.mark.usefixtures("executor")

HANG = 120.0  # seconds: bounds a hang only; a busy machine answers late, not never


def _move(left=None, right=None, arm=motion_pb2.ARM_BOTH, scale=1.0) -> motion_pb2.MotionCommand:
    jm = motion_pb2.JointMove(arm=arm, speed_scale=scale)
    if left is not None:
        jm.left.values.extend(left)
    if right is not None:
        jm.right.values.extend(right)
    return motion_pb2.MotionCommand(joint_move=jm)


def test_status_answers_with_the_registry_digest(bus):
    from services.runtime.registry import Registry

    (status,) = bus.query("ltodo/status/executor/*", None, health_pb2.ServiceStatus, timeout=HANG)
    assert status.service == "executor" and status.instance == "executor-test"
    assert status.state == health_pb2.SERVICE_STATE_READY
    assert status.registry_digest == Registry.load().digest
    assert "ltodo/alive/executor/executor-test" in bus.alive("ltodo/alive/**", timeout=HANG)


def test_joint_move_streams_every_setpoint_then_completes(bus):
    client = ExecutorClient(bus)
    rng = np.random.default_rng(7)
    left, right = yumi.random_targets(rng, 2, fraction=0.2)
    motion = client.run(_move(left.tolist(), right.tolist()))
    assert motion.ack.accepted, motion.ack.error.message
    assert motion.result is not None
    assert motion.result.status == motion_pb2.MOTION_STATUS_SUCCEEDED
    n = motion.ack.planned_setpoints
    assert n > 10
    assert [s.index for s in motion.setpoints] == list(range(n))
    assert motion.result.setpoints_sent == n
    last = motion.setpoints[-1]
    assert last.last and not any(s.last for s in motion.setpoints[:-1])
    np.testing.assert_allclose(last.left_position.values, left, atol=1e-9)
    np.testing.assert_allclose(last.right_position.values, right, atol=1e-9)
    times = [s.time_from_start for s in motion.setpoints]
    assert all(b > a for a, b in zip(times, times[1:], strict=False))
    assert math.isclose(times[-1], motion.ack.planned_duration, abs_tol=1e-6)
    # the stream was paced at the control period, not dumped at once
    stamps = [s.stamp_ns for s in motion.setpoints]
    assert (stamps[-1] - stamps[0]) / 1e9 >= 0.9 * (times[-1] - times[0])


def test_single_arm_move_holds_the_other_arm(bus):
    client = ExecutorClient(bus)
    home = client.run(motion_pb2.MotionCommand(home=motion_pb2.Home(arm=motion_pb2.ARM_BOTH)))
    assert home.ack.accepted, home.ack.error.message
    held = list(home.setpoints[-1].right_position.values) if home.setpoints else None
    (left,) = yumi.random_targets(np.random.default_rng(3), 1, fraction=0.2)
    motion = client.run(_move(left=left.tolist(), arm=motion_pb2.ARM_LEFT))
    assert motion.ack.accepted, motion.ack.error.message
    rights = {tuple(s.right_position.values) for s in motion.setpoints}
    assert len(rights) == 1
    if held is not None:
        assert list(rights.pop()) == pytest.approx(held)


BAD = {
    "nan": (_move([math.nan] + [0.0] * 6, [0.0] * 7), common_pb2.ERROR_CODE_NOT_FINITE),
    "inf": (_move([0.0] * 7, [0.0] * 6 + [math.inf]), common_pb2.ERROR_CODE_NOT_FINITE),
    "short": (_move([0.0] * 6, [0.0] * 7), common_pb2.ERROR_CODE_WRONG_LENGTH),
    "no_arm": (_move([0.0] * 7, [0.0] * 7, arm=motion_pb2.ARM_UNSPECIFIED), common_pb2.ERROR_CODE_WRONG_ARM),
    "extra_arm": (_move([0.0] * 7, [0.0] * 7, arm=motion_pb2.ARM_LEFT), common_pb2.ERROR_CODE_WRONG_ARM),
    "limits": (_move([0.0, 1.5, 0, 0, 0, 0, 0], [0.0] * 7), common_pb2.ERROR_CODE_OUT_OF_LIMITS),
    "scale": (_move([0.0] * 7, [0.0] * 7, scale=2.0), common_pb2.ERROR_CODE_OUT_OF_LIMITS),
    "empty": (motion_pb2.MotionCommand(), common_pb2.ERROR_CODE_MALFORMED),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_command_gets_a_clear_error_and_no_setpoint(bus, case):
    command, code = BAD[case]
    client = ExecutorClient(bus)
    ack = client.submit(command)
    assert not ack.accepted
    assert ack.error.code == code, ack.error
    assert ack.error.message
    assert client.wait(ack.command_id, timeout=0.5) is None  # no result: nothing ran
    assert ack.command_id not in client._setpoints


def test_undecodable_payload_is_rejected_as_malformed(bus):
    client = ExecutorClient(bus)  # listens for stray setpoints
    replies = list(bus.session.get("ltodo/executor/command", payload=b"\x0a\xff\xff\xff", timeout=60))
    assert len(replies) == 1
    ok = replies[0].ok
    if ok is not None:
        ack = motion_pb2.CommandAck.FromString(ok.payload.to_bytes())
        assert not ack.accepted and ack.error.code == common_pb2.ERROR_CODE_MALFORMED
    else:
        assert b"MotionCommand" in replies[0].err.payload.to_bytes()
    assert not client._setpoints and not client._results
