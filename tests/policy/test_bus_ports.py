"""The policy's bus adapters translate faithfully (services/policy/ports.py), no bus needed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ltodo.policy.actions import (
    CagePinchDilation,
    EndpointSeparation,
    ExposureMove,
    GraspPose,
    Home,
    Perturbation,
    PickPlace,
)
from ltodo.policy.ports import CableTrace, Decision, MotionOutcome
from ltodo_msgs import camera_pb2, common_pb2, motion_pb2
from services.policy.ports import (
    PortError,
    camera_from_proto,
    command_for,
    decision_to_proto,
    frame_from_proto,
)
from tests.policy.fakes import CAMERA


def test_grasp_yaw_becomes_a_top_down_pose_with_the_fingers_along_yaw():
    g = GraspPose("left", (0.4, 0.1, 0.008), math.radians(30))
    cmd = command_for(Perturbation(g, (0.01, -0.02, 0.0)))
    assert cmd.WhichOneof("primitive") == "perturbation"
    t = cmd.perturbation.grasp
    assert t.arm == motion_pb2.ARM_LEFT and t.pose.position.z == pytest.approx(0.008)
    q = t.pose.orientation
    r = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    assert np.allclose(r[:, 2], [0, 0, -1], atol=1e-12)  # tool z points down
    assert np.allclose(r[:, 0], [math.cos(math.radians(30)), math.sin(math.radians(30)), 0], atol=1e-12)
    # yaw 0 is the executor tests' TOP_DOWN quaternion (x = 1)
    q0 = command_for(
        Perturbation(GraspPose("left", (0.4, 0.1, 0.01), 0.0), (0, 0, 0))
    ).perturbation.grasp.pose
    assert abs(abs(q0.orientation.x) - 1) < 1e-12


def test_every_action_has_its_command():
    a, b = GraspPose("left", (0.4, 0.1, 0.01), 0.0), GraspPose("right", (0.4, -0.1, 0.01), 0.0)
    assert command_for(CagePinchDilation(a, b, 0.05, partial=True)).cage_pinch_dilation.partial
    assert command_for(EndpointSeparation(a, b)).endpoint_separation.lift == pytest.approx(0.15)
    assert command_for(ExposureMove(b, (0.42, 0.0, 0.01))).exposure_move.place.x == pytest.approx(0.42)
    assert command_for(Home()).home.arm == motion_pb2.ARM_BOTH
    pp = command_for(PickPlace(b, (0.5, -0.2, 0.009))).pick_place
    assert pp.pick.arm == motion_pb2.ARM_RIGHT and pp.pick.pose.position.x == pytest.approx(0.4)
    assert (pp.place.position.x, pp.place.position.y, pp.place.position.z) == pytest.approx(
        (0.5, -0.2, 0.009)
    )
    assert pp.place.orientation == pp.pick.pose.orientation  # the hand keeps its yaw
    with pytest.raises(ValueError, match="not finite"):
        PickPlace(b, (0.5, float("inf"), 0.01))
    with pytest.raises(ValueError, match="different arms"):
        CagePinchDilation(a, a, 0.1)
    with pytest.raises(ValueError, match="not finite"):
        GraspPose("left", (float("nan"), 0, 0), 0.0)


def _frame(depth_bytes: bytes | None = None) -> camera_pb2.Frame:
    w, h = CAMERA.width, CAMERA.height
    q = Rotation.from_matrix(CAMERA.world_from_camera[:3, :3]).as_quat()
    p = CAMERA.world_from_camera[:3, 3]
    cam = camera_pb2.CameraModel(
        width=w, height=h, fx=CAMERA.fx, fy=CAMERA.fy, cx=CAMERA.cx, cy=CAMERA.cy,
        world_from_camera=common_pb2.Pose(
            position=common_pb2.Vector3(x=p[0], y=p[1], z=p[2]),
            orientation=common_pb2.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
        ),
    )  # fmt: skip
    rgb = np.arange(h * w * 3, dtype=np.uint32).astype(np.uint8).reshape(h, w, 3)
    depth = np.linspace(0.9, 1.0, h * w, dtype=np.float32).reshape(h, w)
    f = camera_pb2.Frame(camera=cam)
    f.rgb.CopyFrom(
        camera_pb2.Image(
            width=w, height=h, format=camera_pb2.PIXEL_FORMAT_RGB8, step=3 * w, data=rgb.tobytes()
        )
    )
    f.depth.CopyFrom(
        camera_pb2.Image(
            width=w, height=h, format=camera_pb2.PIXEL_FORMAT_DEPTH32F, step=4 * w,
            data=depth.astype("<f4").tobytes() if depth_bytes is None else depth_bytes,
        )
    )  # fmt: skip
    return f


def test_frames_decode_and_bad_ones_are_refused():
    msg = _frame()
    frame = frame_from_proto(msg)
    assert np.allclose(camera_from_proto(msg.camera).world_from_camera, CAMERA.world_from_camera, atol=1e-12)
    assert frame.rgb.shape == (CAMERA.height, CAMERA.width, 3) and frame.depth[0, 0] == pytest.approx(0.9)
    with pytest.raises(PortError, match="depth"):
        frame_from_proto(_frame(depth_bytes=b"\0" * 12))


def test_decisions_carry_command_traces_and_errors():
    a, b = GraspPose("left", (0.4, 0.1, 0.01), 0.0), GraspPose("right", (0.4, -0.1, 0.01), 0.0)
    d = Decision(
        3, 2, "refused", "cage unreachable", CagePinchDilation(a, b, 0.12),
        traces=[CableTrace(np.array([[1.0, 2.0], [3.0, 4.0]]), "retrace")],
        outcome=MotionOutcome("refused", "UNREACHABLE", "no IK solution"),
    )  # fmt: skip
    msg = decision_to_proto(d, episode_id=9)
    assert (
        msg.episode_id == 9 and msg.branch == "refused" and msg.command.cage_pinch_dilation.distance == 0.12
    )
    assert msg.error.code == common_pb2.ERROR_CODE_UNREACHABLE and msg.outcome == "refused"
    assert [(p.pixel.x, p.pixel.y) for p in msg.traces[0].points] == [(1.0, 2.0), (3.0, 4.0)]
