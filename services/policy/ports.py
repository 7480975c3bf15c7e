"""The policy's ports (:mod:`ltodo.policy.ports`) played over the bus.

- :class:`SimCamera`: ``ltodo/sim/capture`` (RGB + depth and the camera model);
- :class:`BusPerception`: ``ltodo/perception/trace``;
- :class:`BusTopology`: ``ltodo/topology/analyze``;
- :class:`ExecutorRobot`: ``ltodo/executor/command`` (via :class:`ExecutorClient`), then, in lockstep
  simulation, ``ltodo/sim/step`` once the motion's last setpoint is taken plus a settle;
- :class:`BusDecisionLog`: ``ltodo/policy/decision``.

Each translates messages and nothing else; none of them reads ground truth.
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.spatial.transform import Rotation

from ltodo.policy import actions as A
from ltodo.policy.camera_model import PinholeCamera
from ltodo.policy.ports import CableTopology, CableTrace, Decision, Frame, GraspPixel, MotionOutcome, Traced
from ltodo_msgs import camera_pb2, common_pb2, health_pb2, motion_pb2, policy_pb2, topology_pb2, trace_pb2
from services.executor_client import ExecutorClient
from services.runtime.balance import balanced
from services.runtime.bus import Bus, BusError
from services.simulator.client import step_after

TERMINATIONS = {
    trace_pb2.TRACE_TERMINATION_ENDPOINT: "endpoint",
    trace_pb2.TRACE_TERMINATION_EDGE: "edge",
    trace_pb2.TRACE_TERMINATION_RETRACE: "retrace",
    trace_pb2.TRACE_TERMINATION_STEP_LIMIT: "step_limit",
}
TERMINATION_CODES = {v: k for k, v in TERMINATIONS.items()}
ARMS = {"left": motion_pb2.ARM_LEFT, "right": motion_pb2.ARM_RIGHT}


class PortError(RuntimeError):
    """A service behind a port did not answer usefully (the episode cannot go on)."""


def _v2(xy) -> common_pb2.Vector2:
    return common_pb2.Vector2(x=float(xy[0]), y=float(xy[1]))


def _v3(p) -> common_pb2.Vector3:
    return common_pb2.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


# --- camera -----------------------------------------------------------------------------------
def camera_from_proto(cam: camera_pb2.CameraModel) -> PinholeCamera:
    q = cam.world_from_camera.orientation
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    p = cam.world_from_camera.position
    pose[:3, 3] = (p.x, p.y, p.z)
    return PinholeCamera(int(cam.width), int(cam.height), cam.fx, cam.fy, cam.cx, cam.cy, pose)


def frame_from_proto(frame: camera_pb2.Frame) -> Frame:
    """A :class:`Frame` from a capture with RGB and depth; :class:`PortError` when one is missing
    or the wrong size for the camera model."""
    cam = camera_from_proto(frame.camera)
    w, h = cam.width, cam.height
    rgb, depth = frame.rgb, frame.depth
    if rgb.format != camera_pb2.PIXEL_FORMAT_RGB8 or len(rgb.data) != (rgb.step or 3 * w) * h:
        raise PortError(f"capture has no {w} x {h} RGB8 image")
    if depth.format != camera_pb2.PIXEL_FORMAT_DEPTH32F or len(depth.data) != (depth.step or 4 * w) * h:
        raise PortError(f"capture has no {w} x {h} depth image")
    rows = np.frombuffer(rgb.data, np.uint8).reshape(h, rgb.step or 3 * w)[:, : 3 * w].reshape(h, w, 3)
    d = np.frombuffer(depth.data, "<f4").reshape(h, (depth.step or 4 * w) // 4)[:, :w]
    return Frame(np.ascontiguousarray(rows), np.ascontiguousarray(d), cam, stamp=int(frame.header.stamp_ns))


class SimCamera:
    """The simulator's overhead camera (``ltodo/sim/capture``)."""

    def __init__(self, bus: Bus, timeout: float = 30.0) -> None:
        self.bus, self.timeout = bus, timeout

    def capture(self) -> Frame:
        req = camera_pb2.CaptureRequest(with_depth=True)
        try:
            (reply,) = self.bus.query("ltodo/sim/capture", req, camera_pb2.CaptureReply, timeout=self.timeout)
        except BusError as exc:
            raise PortError(f"capture: {exc}") from exc
        return frame_from_proto(reply.frame)


def image_to_proto(rgb: np.ndarray) -> camera_pb2.Image:
    h, w, _ = rgb.shape
    return camera_pb2.Image(
        width=w,
        height=h,
        format=camera_pb2.PIXEL_FORMAT_RGB8,
        step=3 * w,
        data=np.ascontiguousarray(rgb).tobytes(),
    )


def trace_to_proto(t: CableTrace, index: int = 0) -> trace_pb2.Trace:
    return trace_pb2.Trace(
        cable_index=index,
        points=[
            trace_pb2.TracePoint(pixel=_v2(p), confidence=float(c))
            for p, c in zip(t.path, t.confidence, strict=True)
        ],
        termination=TERMINATION_CODES[t.termination],
    )


# --- perception and topology ------------------------------------------------------------------
class BusPerception:
    """``ltodo/perception/trace`` with the learned tracer (or what ``tracer`` names)."""

    def __init__(self, bus: Bus, tracer: str = "learned", timeout: float = 30.0) -> None:
        kinds = {"learned": trace_pb2.TRACER_KIND_LEARNED, "analytic": trace_pb2.TRACER_KIND_ANALYTIC}
        if tracer not in kinds:
            raise ValueError(f"tracer must be learned or analytic, got {tracer!r}")
        self.bus, self.kind, self.timeout = bus, kinds[tracer], timeout
        # one perception replica per request, the least busy (services.runtime.balance)
        self.querier = balanced(bus, "ltodo/perception/trace", "perception")

    def trace(self, frame: Frame, starts: np.ndarray | None = None) -> Traced:
        req = trace_pb2.TraceRequest(image=image_to_proto(frame.rgb), tracer=self.kind)
        if starts is not None:
            req.start_pixels.extend(_v2(s) for s in np.asarray(starts, float).reshape(-1, 2))
        try:
            reply = self.querier.query(req, trace_pb2.TraceReply, timeout=self.timeout)
        except BusError as exc:
            raise PortError(f"trace: {exc}") from exc
        traces = [
            CableTrace(
                np.array([(p.pixel.x, p.pixel.y) for p in t.points]).reshape(-1, 2),
                TERMINATIONS[t.termination],
                np.array([p.confidence for p in t.points]),
            )
            for t in reply.traces
            if t.termination in TERMINATIONS and len(t.points) >= 2
        ]
        return Traced(traces, np.array([(e.x, e.y) for e in reply.endpoints]).reshape(-1, 2))


class BusTopology:
    """``ltodo/topology/analyze``; a refusal (no verdict, a bad trace) becomes ``ValueError``, which
    the policy treats as an unclear state."""

    def __init__(self, bus: Bus, timeout: float = 30.0) -> None:
        self.bus, self.timeout = bus, timeout
        # one topology replica per request, the least busy (services.runtime.balance)
        self.querier = balanced(bus, "ltodo/topology/analyze", "topology")

    def analyze(self, frame: Frame, traces: list[CableTrace]) -> CableTopology:
        req = topology_pb2.TopologyRequest(
            traces=[trace_to_proto(t, i) for i, t in enumerate(traces)], image=image_to_proto(frame.rgb)
        )
        try:
            reply = self.querier.query(req, topology_pb2.TopologyReply, timeout=self.timeout)
        except BusError as exc:
            raise ValueError(str(exc)) from exc
        kinds = {topology_pb2.GRASP_KIND_CAGE: "cage", topology_pb2.GRASP_KIND_PINCH: "pinch"}
        grasps = [
            GraspPixel(kinds[g.kind], (g.pixel.x, g.pixel.y), int(g.trace_index))
            for g in reply.grasps
            if g.kind in kinds
        ]
        return CableTopology(bool(reply.knotted), reply.knot_type, len(reply.cancelled), grasps)


# --- robot ------------------------------------------------------------------------------------
def _pose(g: A.GraspPose) -> common_pb2.Pose:
    """Top-down tool pose: tool z down, the fingers' closing axis (tool x) at ``yaw`` about world z."""
    q = (Rotation.from_euler("z", g.yaw) * Rotation.from_euler("x", math.pi)).as_quat()
    return common_pb2.Pose(
        position=_v3(g.position), orientation=common_pb2.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])
    )


def _target(g: A.GraspPose) -> motion_pb2.GraspTarget:
    return motion_pb2.GraspTarget(arm=ARMS[g.arm], pose=_pose(g))


def command_for(action: A.Action) -> motion_pb2.MotionCommand:
    """The ``MotionCommand`` of a policy action."""
    if isinstance(action, A.CagePinchDilation):
        return motion_pb2.MotionCommand(
            cage_pinch_dilation=motion_pb2.CagePinchDilation(
                cage=_target(action.cage),
                pinch=_target(action.pinch),
                distance=action.distance,
                partial=action.partial,
            )
        )
    if isinstance(action, A.EndpointSeparation):
        return motion_pb2.MotionCommand(
            endpoint_separation=motion_pb2.EndpointSeparation(
                left=_pose(action.left),
                right=_pose(action.right),
                lift=action.lift,
                separation=action.separation,
            )
        )
    if isinstance(action, A.ExposureMove):
        return motion_pb2.MotionCommand(
            exposure_move=motion_pb2.ExposureMove(grasp=_target(action.grasp), place=_v3(action.place))
        )
    if isinstance(action, A.Perturbation):
        return motion_pb2.MotionCommand(
            perturbation=motion_pb2.Perturbation(grasp=_target(action.grasp), offset=_v3(action.offset))
        )
    if isinstance(action, A.PickPlace):
        place = A.GraspPose(action.pick.arm, action.place, action.pick.yaw)
        return motion_pb2.MotionCommand(
            pick_place=motion_pb2.PickPlace(pick=_target(action.pick), place=_pose(place))
        )
    if isinstance(action, A.JointMove):
        return motion_pb2.MotionCommand(
            joint_move=motion_pb2.JointMove(
                arm=motion_pb2.ARM_BOTH,
                left=motion_pb2.JointVector(values=list(action.left)),
                right=motion_pb2.JointVector(values=list(action.right)),
                speed_scale=action.speed_scale,
            )
        )
    if isinstance(action, A.Home):
        return motion_pb2.MotionCommand(home=motion_pb2.Home(arm=motion_pb2.ARM_BOTH))
    raise TypeError(f"no motion command for {type(action).__name__}")


def _code(err: common_pb2.Error) -> str:
    return common_pb2.ErrorCode.Name(err.code).removeprefix("ERROR_CODE_") if err.code else ""


class ExecutorRobot:
    """The executor, and in lockstep simulation the simulator's clock.

    ``settle_steps``: physics steps run after each motion's last setpoint (lockstep only), so the
    cable has come to rest before the next capture, as it would have on a real table by the time
    the arm is out of the way. ``lockstep`` False (a real robot, or a free-running simulator):
    no stepping, the motion's end is the result. ``clear_view``: after each primitive the arms go
    home, out of the overhead camera's view (a primitive ends with the hands 5 cm over the table,
    where they hide the cable and confuse the tracer).

    A lost executor is told apart from a slow one: no reply to the command, or, while a motion's
    result is awaited, the executor's liveliness token gone or another process answering its
    health queryable (it was restarted), every ``watch`` seconds, is ``executor_lost``;
    :meth:`wait_back` then waits for a ready, idle executor."""

    def __init__(
        self,
        bus: Bus,
        lockstep: bool = True,
        settle_steps: int = 250,
        timeout: float = 120.0,
        clear_view: bool = True,
        watch: float = 0.5,
    ) -> None:
        self.client = ExecutorClient(bus)
        self.bus, self.lockstep, self.settle_steps, self.timeout = bus, lockstep, settle_steps, timeout
        self.clear_view = clear_view
        self.watch = watch

    def run(self, action: A.Action) -> MotionOutcome:
        outcome = self._run(action, self.settle_steps)
        if outcome.status in ("refused", "executor_lost") or isinstance(action, A.Home | A.JointMove):
            return outcome
        if self.clear_view:
            home = self._run(A.Home(), 0)
            if home.status == "executor_lost":
                # the primitive itself ended; the arms' way out of the view did not
                return MotionOutcome(
                    "executor_lost", home.code,
                    f"{action.name} {outcome.status}, then the way home was cut short: {home.message}",
                    outcome.duration, outcome.planning_seconds,
                )  # fmt: skip
            if home.status != "succeeded":
                # Not fatal: the next primitive plans from wherever the arms are; the camera may
                # see a hand this time, and the decision says so.
                note = f"arms not home after {action.name} ({home.code}: {home.message[:160]})"
                return MotionOutcome(
                    outcome.status, outcome.code, f"{outcome.message} {note}".strip(), outcome.duration,
                    outcome.planning_seconds,
                )  # fmt: skip
        return outcome

    def _run(self, action: A.Action, settle_steps: int) -> MotionOutcome:
        command = command_for(action)
        t0 = time.monotonic()
        # who runs the executor now (liveliness and health): a restart while the motion is awaited
        # removes the token, or changes the pid that answers
        before = (bool(self.client.alive()), {s.pid for s in self.client.statuses()})
        try:
            ack = self.client.submit(command)
        except BusError as exc:
            return MotionOutcome("executor_lost", "UNAVAILABLE", f"no reply to the command: {exc}")
        planned = time.monotonic() - t0
        if not ack.accepted:
            return MotionOutcome("refused", _code(ack.error), ack.error.message, planning_seconds=planned)
        deadline = t0 + planned + self.timeout
        while True:
            motion = self.client.wait(ack.command_id, min(self.watch, max(deadline - time.monotonic(), 0.0)))
            if motion is not None:
                break
            gone = self._gone(before)
            if gone:
                return MotionOutcome(
                    "executor_lost",
                    "UNAVAILABLE",
                    f"{gone} before the result of command {ack.command_id}",
                    time.monotonic() - t0 - planned,
                    planned,
                )
            if time.monotonic() >= deadline:
                return MotionOutcome(
                    "failed", "TIMEOUT", f"no result within {self.timeout} s", planning_seconds=planned
                )
        result = motion.result
        if self.lockstep:
            try:
                step_after(self.bus, result, steps=settle_steps, timeout=self.timeout)
            except BusError as exc:
                return MotionOutcome("failed", "TIMEOUT", f"simulator: {exc}", result.duration, planned)
        if result.status == motion_pb2.MOTION_STATUS_SUCCEEDED:
            return MotionOutcome("succeeded", "", "", result.duration, planned)
        if result.status == motion_pb2.MOTION_STATUS_CANCELLED:
            return MotionOutcome(
                "stopped", _code(result.error), result.error.message, result.duration, planned
            )
        return MotionOutcome("failed", _code(result.error), result.error.message, result.duration, planned)

    def _gone(self, before: tuple[bool, set[int]]) -> str:
        """Why the executor that took the command is gone ('' while it is there): its liveliness
        token is gone, or the executors answering health are other processes than before. What
        was not seen at the command (no token, no health answer) is not taken for a loss."""
        had_token, pids = before
        if had_token and not self.client.alive():
            return "the executor's liveliness token is gone"
        now = {s.pid for s in self.client.statuses()}
        if pids and now and not (now & pids):
            old, new = (", ".join(map(str, sorted(p))) for p in (pids, now))
            return f"the executor was restarted (pid {old} -> {new})"
        return ""  # there, or alive but slow to answer health: keep waiting

    def wait_back(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for an executor that is alive, READY and idle (no command
        running: a slow one that still streams the old command would refuse the next as BUSY)."""
        deadline = time.monotonic() + timeout
        while True:
            if self.client.alive():
                for s in self.client.statuses():
                    details = {kv.key: kv.value for kv in s.details}
                    if (
                        s.state == health_pb2.SERVICE_STATE_READY
                        and not details.get("active_command_id")
                        and details.get("estopped", "false") != "true"
                    ):
                        return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(min(0.25, max(deadline - time.monotonic(), 0.0)))


# --- decisions ----------------------------------------------------------------------------------
def decision_to_proto(d: Decision, episode_id: int) -> policy_pb2.PolicyDecision:
    msg = policy_pb2.PolicyDecision(
        episode_id=episode_id,
        step=d.step,
        actions=d.actions,
        branch=d.branch,
        reason=d.reason,
        knot_type=d.knot_type,
        compute_seconds=d.compute_seconds,
        frame_stamp_ns=d.frame_stamp,
        details=[common_pb2.KeyValue(key=k, value=v) for k, v in d.details.items()],
    )
    if d.action is not None:
        msg.command.CopyFrom(command_for(d.action))
    msg.traces.extend(trace_to_proto(t, i) for i, t in enumerate(d.traces))
    kinds = {"cage": topology_pb2.GRASP_KIND_CAGE, "pinch": topology_pb2.GRASP_KIND_PINCH}
    msg.grasps.extend(
        topology_pb2.GraspPoint(kind=kinds[g.kind], pixel=_v2(g.pixel), trace_index=g.trace_index)
        for g in d.grasps
    )
    if d.outcome is not None:
        msg.outcome = d.outcome.status
        if d.outcome.code:
            code = getattr(common_pb2, f"ERROR_CODE_{d.outcome.code}", common_pb2.ERROR_CODE_INTERNAL)
            msg.error.CopyFrom(common_pb2.Error(code=code, message=d.outcome.message))
    return msg


class BusDecisionLog:
    """Publishes each decision on ``ltodo/policy/decision`` and keeps the episode's status current."""

    def __init__(self, decisions, status, episode: policy_pb2.EpisodeStatus, clock=None) -> None:
        self.decisions_pub, self.status_pub, self.status = decisions, status, episode
        self.clock = clock

    def publish(self, decision: Decision) -> None:
        msg = decision_to_proto(decision, self.status.episode_id)
        if self.clock is not None:
            msg.header.stamp_ns = self.clock()
        self.decisions_pub.put(msg)
        self.status.actions = decision.actions
        if decision.action is not None:
            self.status.last_action = decision.action.name
        self.status_pub.put(self.status)


__all__ = [
    "BusDecisionLog",
    "BusPerception",
    "BusTopology",
    "ExecutorRobot",
    "PortError",
    "SimCamera",
    "command_for",
    "decision_to_proto",
    "frame_from_proto",
]
