"""Re-run a recorded episode offline and compare its decisions with the recorded ones.

A recording (``services.recorder``) holds every frame the policy captured, every decision it
published (with each primitive and the robot's answer) and the episode request. Replaying means:
the recorded frames play the camera, the recorded robot answers play the robot, and the *current*
perception and topology services (on an in-process :class:`FakeBus`, the very code that serves
Zenoh) and the *current* policy do the rest. No simulator, no executor, no network. If the new
decisions differ from the recorded ones, a change in perception, topology or the policy changed
what the robot would have done, and :func:`diff_decisions` says where in words.

The robot is played strictly: when the replayed policy asks for a primitive other than the one
recorded at that point, the replay stops there (what the robot would answer is unknown) and the
difference is reported.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from google.protobuf.json_format import MessageToDict

from ltodo.policy.base import EpisodeSpec, Ports, make
from ltodo.policy.ports import Frame, ListLog, MotionOutcome
from ltodo_msgs import camera_pb2, common_pb2, policy_pb2
from services.policy.ports import (
    BusPerception,
    BusTopology,
    command_for,
    decision_to_proto,
    frame_from_proto,
)

if TYPE_CHECKING:
    from services.recorder.reader import RecordedExchange, Recording

CAPTURE_KEY = "ltodo/sim/capture"
EPISODE_KEY = "ltodo/policy/episode"
DECISION_KEY = "ltodo/policy/decision"
# details that are timings, not decisions
TIMING_DETAILS = ("capture_s", "trace_s", "topology_s")


class ReplayError(ValueError):
    """The recording cannot be replayed (no episode in it, no frames, ...)."""


class NoEpisode(ReplayError):
    """The recording holds no policy episode, or not the one asked for; ``recorded``: the ids of
    the ones it holds (callers with messages of their own tell the two cases apart by it)."""

    def __init__(self, message: str, recorded: list[int]) -> None:
        super().__init__(message)
        self.recorded = recorded


class Divergence(RuntimeError):
    """The replayed policy asked for something the recording has no answer to."""


@dataclass
class RecordedRun:
    """Where one episode sits in a recording: what replaying it and viewing it
    (:mod:`services.episode_view`) both start from, found once by :func:`find_episode`."""

    recording: Recording
    exchange: RecordedExchange  # its ltodo/policy/episode query: request, final status, times
    decisions: list[policy_pb2.PolicyDecision]  # published with its episode id, in order

    def during(self, key: str) -> list[RecordedExchange]:
        """The answered ``key`` queries asked while the episode ran, in recording order."""
        run = self.exchange
        return [
            x
            for x in self.recording.exchanges(key)
            if x.reply is not None and run.received_ns <= x.received_ns <= run.replied_ns
        ]

    def captures(self) -> list[RecordedExchange]:
        """Its frames: the camera captures answered while it ran (read from the file when asked)."""
        return self.during(CAPTURE_KEY)


def find_episode(recording: Recording, episode: int | None = None) -> RecordedRun:
    """The episode ``episode`` (its id; default: the only or last one) of an open recording, with
    its decisions; :class:`NoEpisode` when it holds none or not that one."""
    runs = [x for x in recording.exchanges(EPISODE_KEY) if x.reply is not None]
    if not runs:
        raise NoEpisode(f"{recording.path}: no policy episode was recorded (no {EPISODE_KEY} exchange)", [])
    if episode is None:
        run = runs[-1]
    else:
        found = [x for x in runs if x.reply.episode_id == episode]
        if not found:
            ids = [x.reply.episode_id for x in runs]
            raise NoEpisode(
                f"{recording.path}: no episode {episode} (recorded: {', '.join(map(str, ids))})", ids
            )
        run = found[0]
    eid = run.reply.episode_id
    decisions = [m.message for m in recording.messages(DECISION_KEY) if m.message.episode_id == eid]
    return RecordedRun(recording, run, decisions)


@dataclass
class RecordedEpisode:
    """What a replay needs of one recorded episode."""

    request: policy_pb2.EpisodeRequest
    frames: list[camera_pb2.Frame]
    decisions: list[policy_pb2.PolicyDecision]
    tracer: str = "learned"
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def answers(self) -> list[tuple[dict, MotionOutcome]]:
        """The robot's answers in the order it gave them: (command as a dict, outcome)."""
        out = []
        for d in self.decisions:
            if d.outcome and d.HasField("command"):
                code = (
                    common_pb2.ErrorCode.Name(d.error.code).removeprefix("ERROR_CODE_")
                    if d.error.code
                    else ""
                )
                out.append((MessageToDict(d.command), MotionOutcome(d.outcome, code, d.error.message)))
        return out


def episode_from_recording(recording: Recording, episode: int | None = None) -> RecordedEpisode:
    """The episode ``episode`` (its id; default: the only or last one) of an open recording."""
    run = find_episode(recording, episode)
    eid = run.exchange.reply.episode_id
    decisions = run.decisions
    if not decisions:
        raise ReplayError(f"{recording.path}: episode {eid} has no recorded decisions")
    stamps = {d.frame_stamp_ns for d in decisions if d.branch == "observe"}
    frames = [x.reply.frame for x in run.captures() if x.reply.frame.header.stamp_ns in stamps]
    if not frames:
        raise ReplayError(f"{recording.path}: episode {eid} has no recorded frames")
    meta = recording.metadata
    tracer = meta.get("episode", {}).get("tracer", "learned")
    return RecordedEpisode(run.exchange.request, frames, decisions, tracer, meta)


class RecordedCamera:
    """The recorded frames, in the order they were captured."""

    def __init__(self, frames: Iterable[camera_pb2.Frame]) -> None:
        self.frames = list(frames)
        self.taken = 0

    def capture(self) -> Frame:
        if self.taken >= len(self.frames):
            raise Divergence(
                f"the policy asked for frame {self.taken + 1}; the recording has {len(self.frames)}"
            )
        frame = frame_from_proto(self.frames[self.taken])
        self.taken += 1
        return frame


class RecordedRobot:
    """The recorded robot answers, given only for the very primitive they answered."""

    def __init__(self, answers: list[tuple[dict, MotionOutcome]]) -> None:
        self.answers = answers
        self.given = 0

    def run(self, action) -> MotionOutcome:
        asked = MessageToDict(command_for(action))
        if self.given >= len(self.answers):
            raise Divergence(
                f"the policy ran primitive {self.given + 1} ({action.name}); "
                f"{len(self.answers)} were recorded"
            )
        recorded, outcome = self.answers[self.given]
        if not _close(recorded, asked):
            raise Divergence(
                f"primitive {self.given + 1}: recorded {_brief(recorded)}, the policy asked {_brief(asked)}"
            )
        self.given += 1
        return outcome

    def wait_back(self, timeout: float) -> bool:
        """Whether the executor came back in the recorded episode after a recorded
        ``executor_lost``: it did when more robot answers were recorded after that one."""
        return self.given < len(self.answers)


class _Clock:
    """A clock that never runs out: a replay must not hit the episode's wall-clock limit."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        self.t += 1e-3
        return self.t


@dataclass
class ReplayResult:
    """The replayed decisions, and why the replay stopped early (empty when it ran to the end)."""

    decisions: list[policy_pb2.PolicyDecision]
    diverged: str = ""
    differences: list[str] = field(default_factory=list)

    @property
    def same(self) -> bool:
        return not self.diverged and not self.differences


def replay(recorded: RecordedEpisode, bus=None) -> ReplayResult:
    """Run the current perception, topology and policy on a recorded episode.

    ``bus``: a :class:`FakeBus` already serving ``ltodo/perception/trace`` and
    ``ltodo/topology/analyze`` (tests pass one, e.g. with a perturbed service); by default one is
    made with the real services."""
    bus = bus or local_services()
    req = recorded.request
    log = ListLog()
    ports = Ports(
        camera=RecordedCamera(recorded.frames),
        perception=BusPerception(bus, recorded.tracer),
        topology=BusTopology(bus),
        robot=RecordedRobot(recorded.answers),
        log=log,
        clock=_Clock(),
    )
    policy = make(req.task or "untangle")
    diverged = ""
    try:
        policy.run(ports, EpisodeSpec(seed=req.seed, max_actions=req.max_actions))
    except Divergence as exc:
        diverged = str(exc)
    episode_id = recorded.decisions[0].episode_id
    replayed = [decision_to_proto(d, episode_id) for d in log.decisions]
    result = ReplayResult(replayed, diverged)
    result.differences = diff_decisions(recorded.decisions, replayed)
    if diverged:
        result.differences.append(f"replay stopped: {diverged}")
    return result


def local_services():
    """A FakeBus with the real perception and topology services on it (default configuration)."""
    from services.perception.service import Perception, PerceptionConfig
    from services.runtime.bus import FakeBus
    from services.runtime.config import load_config
    from services.runtime.node import start
    from services.runtime.registry import Registry
    from services.topology.service import Topology, TopologyConfig

    bus = FakeBus()
    registry = Registry.load()
    start(Perception(), load_config(PerceptionConfig, [], env={}), bus, registry)
    start(Topology(), load_config(TopologyConfig, [], env={}), bus, registry)
    return bus


# --- comparison -----------------------------------------------------------------------------------
PIXEL_TOL = 1e-3  # px: the same code on the same frames gives the same floats up to BLAS order
VALUE_TOL = 1e-6  # m, rad and the rest of a primitive


def comparable(d: policy_pb2.PolicyDecision) -> dict:
    """The parts of a decision that say what the robot is told and why; timings and stamps left out."""
    out = MessageToDict(d, preserving_proto_field_name=True)
    for k in ("header", "compute_seconds", "episode_id"):
        out.pop(k, None)
    out["details"] = {
        kv["key"]: kv.get("value", "") for kv in out.get("details", []) if kv["key"] not in TIMING_DETAILS
    }
    return out


def diff_decisions(
    recorded: list[policy_pb2.PolicyDecision], replayed: list[policy_pb2.PolicyDecision]
) -> list[str]:
    """Readable differences, one line each, the first few per decision."""
    lines: list[str] = []
    for i, (a, b) in enumerate(zip(recorded, replayed, strict=False)):
        da, db = comparable(a), comparable(b)
        where = f"decision {i + 1} (step {a.step}, {a.branch})"
        found = list(_diff(da, db, ""))
        lines.extend(f"{where}: {d}" for d in found[:5])
        if len(found) > 5:
            lines.append(f"{where}: ... and {len(found) - 5} more differences")
    if len(recorded) != len(replayed):
        lines.append(f"{len(recorded)} decisions recorded, {len(replayed)} replayed")
        if len(recorded) > len(replayed):
            d = recorded[len(replayed)]
            lines.append(f"first missing: step {d.step}, {d.branch}: {d.reason}")
        else:
            d = replayed[len(recorded)]
            lines.append(f"first extra: step {d.step}, {d.branch}: {d.reason}")
    return lines


def _diff(a, b, path: str):
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            p = f"{path}.{k}" if path else k
            if k not in a:
                yield f"{p}: not recorded, replayed {_brief(b[k])}"
            elif k not in b:
                yield f"{p}: recorded {_brief(a[k])}, not replayed"
            else:
                yield from _diff(a[k], b[k], p)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            yield f"{path}: {len(a)} recorded, {len(b)} replayed"
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            found = next(_diff(x, y, f"{path}[{i}]"), None)
            if found:
                yield found  # the first difference along a list (a trace) says enough
                return
    elif not _close(a, b):
        yield f"{path}: recorded {_brief(a)}, replayed {_brief(b)}"


def _close(a, b) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float | int) and isinstance(b, float | int) and not isinstance(a, bool):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=max(PIXEL_TOL, VALUE_TOL))
    return a == b


def _brief(v, limit: int = 120) -> str:
    s = repr(v)
    return s if len(s) <= limit else s[: limit - 3] + "..."
