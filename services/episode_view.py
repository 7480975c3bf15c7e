"""What a recorded episode looked like, frame by frame: for ``ltodo viz`` and the HTML report.

A recording holds the frames the policy captured (``ltodo/sim/capture`` exchanges), the topology
answers on each (``ltodo/topology/analyze`` exchanges) and every decision (``ltodo/policy/decision``).
:func:`episode_steps` lines them up by frame; :func:`draw_step` draws one step with
:mod:`ltodo.viz.overlay`; :func:`report_data` and :func:`write_report` make the HTML page of
:mod:`ltodo.viz.report`.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ltodo.viz import report as R
from ltodo_msgs import camera_pb2, common_pb2, motion_pb2, policy_pb2, topology_pb2
from services.policy.ports import camera_from_proto, frame_from_proto
from services.policy.replay import TIMING_DETAILS, NoEpisode, find_episode

TOPOLOGY_KEY = "ltodo/topology/analyze"


class ViewError(ValueError):
    """The recording holds no episode to show (or no frame ``N``)."""


@dataclass
class ViewStep:
    """One observed frame and what happened on it."""

    index: int
    frame: camera_pb2.Frame
    decisions: list[policy_pb2.PolicyDecision] = field(default_factory=list)
    topology: list[topology_pb2.TopologyReply] = field(default_factory=list)

    @property
    def observe(self) -> policy_pb2.PolicyDecision | None:
        return next((d for d in self.decisions if d.branch == "observe"), None)

    def planned(self):
        """The grasps of the first primitive chosen on this frame (what the robot was sent), as
        :class:`ltodo.viz.overlay.PlannedMark` in this frame's pixels."""
        from ltodo.viz import overlay as O

        cmd = next((d.command for d in self.decisions if d.HasField("command")), None)
        if cmd is None:
            return []
        cam = camera_from_proto(self.frame.camera)
        arm_name = {motion_pb2.ARM_LEFT: "left", motion_pb2.ARM_RIGHT: "right"}
        targets: list[tuple[str, str, common_pb2.Pose]] = []
        kind = cmd.WhichOneof("primitive")
        if kind == "cage_pinch_dilation":
            c = cmd.cage_pinch_dilation
            targets = [
                (arm_name.get(c.cage.arm, "?"), "cage", c.cage.pose),
                (arm_name.get(c.pinch.arm, "?"), "pinch", c.pinch.pose),
            ]
        elif kind in ("exposure_move", "perturbation"):
            g = getattr(cmd, kind).grasp
            targets = [(arm_name.get(g.arm, "?"), "pinch", g.pose)]
        elif kind == "endpoint_separation":
            e = cmd.endpoint_separation
            targets = [("left", "pinch", e.left), ("right", "pinch", e.right)]
        out = []
        for arm, role, pose in targets:
            q = pose.orientation
            axis = Rotation.from_quat([q.x, q.y, q.z, q.w]).apply([1.0, 0.0, 0.0])  # closing axis
            position = (pose.position.x, pose.position.y, pose.position.z)
            out.append(O.grasp_in_image(cam.project, position, math.atan2(axis[1], axis[0]), arm, role))
        return out


@dataclass
class EpisodeView:
    """The steps of one episode, with its request and final status."""

    request: policy_pb2.EpisodeRequest
    status: policy_pb2.EpisodeStatus
    steps: list[ViewStep]
    before: list[policy_pb2.PolicyDecision]
    metadata: dict[str, dict[str, str]]


def episode_steps(recording, episode: int | None = None) -> EpisodeView:
    """Line up frames, topology answers and decisions of one episode (default: the last).

    Each observation (an ``observe`` decision) is one step, drawn on the capture it was made on;
    the decisions after it, up to the next observation, were made on that frame too. A frame's
    stamp is the simulator's time, which does not move between captures with no motion between
    them (two observations in one policy step, lockstep), so observations and captures are paired
    in order: each observation takes the first capture after the previous one's that carries its
    stamp. An observation with no such capture is not shown; its decisions join ``before``."""
    try:
        run = find_episode(recording, episode)
    except NoEpisode as exc:  # said as this module always has, without the replay's detail
        what = f"no episode {episode}" if exc.recorded else "no policy episode was recorded"
        raise ViewError(f"{recording.path}: {what}") from None
    decisions = run.decisions
    captures = run.captures()
    topo = run.during(TOPOLOGY_KEY)
    steps: list[ViewStep] = []
    before: list[policy_pb2.PolicyDecision] = []
    target: ViewStep | None = None
    nxt = 0  # the first capture no observation has taken yet
    for d in decisions:
        if d.branch == "observe":
            k = next(
                (
                    i
                    for i in range(nxt, len(captures))
                    if captures[i].reply.frame.header.stamp_ns == d.frame_stamp_ns
                ),
                None,
            )
            target = None
            if k is not None:
                cap, nxt = captures[k], k + 1
                target = ViewStep(len(steps) + 1, cap.reply.frame)
                target._captured_ns = cap.replied_ns  # type: ignore[attr-defined]
                steps.append(target)
        (target.decisions if target is not None else before).append(d)
    # topology answers belong to the frame captured last before they were asked
    for x in topo:
        owner = None
        for s in steps:
            if s._captured_ns <= x.received_ns:  # type: ignore[attr-defined]
                owner = s
        if owner is not None:
            owner.topology.append(x.reply)
    return EpisodeView(run.exchange.request, run.exchange.reply, steps, before, recording.metadata)


def draw_step(step: ViewStep) -> np.ndarray:
    """The frame of ``step`` with its traces, endpoints, crossings (over/under and confidence, one
    mark per physical crossing), knots, cage/pinch points and the planned grasps."""
    from ltodo.viz import overlay as O

    rgb = frame_from_proto(step.frame).rgb
    obs = step.observe
    traces = [
        np.array([(p.pixel.x, p.pixel.y) for p in t.points]).reshape(-1, 2)
        for t in (obs.traces if obs else [])
        if len(t.points) >= 1
    ]
    crossings, knots, grasps = [], [], []
    for reply in step.topology[:1]:  # the answer on the cable of interest (asked first)
        shown: set[int] = set()
        for c in reply.crossings:
            if c.id not in shown:  # both visits of a crossing sit at one pixel: mark the first
                shown.add(c.id)
                crossings.append(
                    O.CrossingMark((c.pixel.x, c.pixel.y), bool(c.over), float(c.confidence), int(c.id))
                )
        for k in reply.knots:
            pts = [(c.pixel.x, c.pixel.y) for c in reply.crossings[k.first : k.last + 1]]
            if pts:
                knots.append(O.KnotMark(np.array(pts), reply.knot_type or "knot", float(k.confidence)))
        kinds = {topology_pb2.GRASP_KIND_CAGE: "cage", topology_pb2.GRASP_KIND_PINCH: "pinch"}
        for g in reply.grasps:
            if g.kind in kinds:
                pull = (
                    (g.pull_direction.x, g.pull_direction.y)
                    if (g.pull_direction.x or g.pull_direction.y)
                    else None
                )
                grasps.append(O.GraspMark(kinds[g.kind], (g.pixel.x, g.pixel.y), pull))
    ends = [t[0] for t in traces] + [t[-1] for t in traces if len(t) > 1]
    scene = O.Scene(
        traces=[t for t in traces if len(t) >= 2],
        endpoints=np.array(ends).reshape(-1, 2) if ends else None,
        crossings=crossings,
        knots=knots,
        grasps=grasps,
        planned=step.planned(),
    )
    return O.draw(rgb, scene)


def _primitive(d: policy_pb2.PolicyDecision) -> str:
    if not d.HasField("command"):
        return ""
    return d.command.WhichOneof("primitive") or ""


def _report_decision(d: policy_pb2.PolicyDecision) -> R.ReportDecision:
    timings = {}
    for kv in d.details:
        if kv.key in TIMING_DETAILS:
            with contextlib.suppress(ValueError):  # a detail that is not a number is no timing
                timings[kv.key.removesuffix("_s")] = float(kv.value)
    error = ""
    if d.error.code or d.error.message:
        error = common_pb2.ErrorCode.Name(d.error.code).removeprefix("ERROR_CODE_")
        error = f"{error}: {d.error.message}" if d.error.message else error
    return R.ReportDecision(
        d.step, d.actions, d.branch, d.reason, _primitive(d), d.outcome, error, d.compute_seconds, timings
    )


def report_data(
    view: EpisodeView, title: str = "", facts: dict[str, str] | None = None
) -> R.EpisodeReportData:
    """The report's page data: every step drawn, its decisions and the episode's timings."""
    import cv2

    status = view.status
    outcome = policy_pb2.EpisodeOutcome.Name(status.outcome).removeprefix("EPISODE_OUTCOME_").lower()
    all_facts = {
        "task": view.request.task or "untangle",
        "seed": str(view.request.seed),
        "episode": str(status.episode_id),
        "policy outcome": outcome,
        "actions": str(status.actions),
    }
    meta = view.metadata
    for k in ("scenario", "max_actions"):
        if k in meta.get("ltodo.episode", {}):
            all_facts.setdefault(k, meta["ltodo.episode"][k])
    outcome_meta = meta.get("ltodo.outcome", {})
    for k in ("reason", "message", "verified", "knot_type_seen"):
        if outcome_meta.get(k):
            all_facts.setdefault(k, outcome_meta[k])
    if "commit" in meta.get("ltodo.code", {}):
        all_facts["code"] = meta["ltodo.code"]["commit"]
    recording = meta.get("ltodo.recording", {})
    if recording:
        all_facts["recorded"] = (
            f"{recording.get('messages', '?')} messages, {recording.get('dropped', '0')} dropped"
        )
    all_facts.update(facts or {})
    data = R.EpisodeReportData(title or f"Episode {status.episode_id}: {all_facts['task']}", all_facts)
    timings: dict[str, list[float]] = {"compute per action": []}
    for s in view.steps:
        img = draw_step(s)
        ok, jpg = cv2.imencode(".jpg", np.ascontiguousarray(img[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, 85])
        if not ok:
            raise ViewError(f"could not encode frame {s.index}")
        rows = [_report_decision(d) for d in s.decisions]
        for r in rows:
            for k, v in r.timings.items():
                timings.setdefault(k, []).append(v)
            if r.branch == "outcome" and r.compute_seconds:
                timings["compute per action"].append(r.compute_seconds)
        obs = s.observe
        data.frames.append(
            R.ReportFrame(
                f"Frame {s.index} (step {obs.step if obs else '?'})",
                jpg.tobytes(),
                decisions=rows,
                caption=obs.reason if obs else "",
            )
        )
    data.decisions_before = [_report_decision(d) for d in view.before]
    data.appendix = {f"recording metadata: {k}": v for k, v in meta.items()}
    data.timings = {k: v for k, v in timings.items() if v}
    return data


def write_report(
    recording, out: str | Path, episode: int | None = None, facts: dict[str, str] | None = None
) -> Path:
    """Write the HTML report of an episode of an open recording; returns its path."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    view = episode_steps(recording, episode)
    out.write_text(R.render_html(report_data(view, facts=facts)), encoding="utf-8")
    return out
