"""Fakes that play the policy's ports: a scripted scene behind a camera, perception and topology,
and a robot that records what it is asked and refuses what a test says it cannot reach.

The scene is a list of cables, each a pixel polyline with a termination and a number of knots;
every dilation on a knotted cable takes ``dilations_per_knot`` off its remaining work, as a real
cable needs several pulls per knot. Nothing here is clever: each test states the world it wants.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ltodo.policy.actions import CagePinchDilation, EndpointSeparation, ExposureMove, Perturbation
from ltodo.policy.camera_model import PinholeCamera
from ltodo.policy.ports import CableTopology, CableTrace, Frame, GraspPixel, ListLog, MotionOutcome, Traced

W, H = 160, 120
BORDER = 15  # pixels: an exposure move draws a cable end this far into view


def look_down(centre=(0.42, 0.0), height=1.0) -> np.ndarray:
    """The simulator's overhead pose: image right is world -y, image down is world -x."""
    pose = np.eye(4)
    pose[:3, 0] = (0.0, -1.0, 0.0)
    pose[:3, 1] = (-1.0, 0.0, 0.0)
    pose[:3, 2] = (0.0, 0.0, -1.0)
    pose[:3, 3] = (centre[0], centre[1], height)
    return pose


CAMERA = PinholeCamera(W, H, 200.0, 200.0, (W - 1) / 2, (H - 1) / 2, look_down())


def line(a, b, n=40) -> np.ndarray:
    return np.linspace(np.asarray(a, float), np.asarray(b, float), n)


@dataclass
class FakeCable:
    path: np.ndarray
    termination: str = "endpoint"
    knots: int = 0
    dilations_per_knot: int = 2
    knot_type: str = "3_1"
    work: int = 0

    def __post_init__(self) -> None:
        self.work = self.knots * self.dilations_per_knot


@dataclass
class FakeScene:
    cables: list[FakeCable]
    hidden_ends: bool = False  # no trace can start (ends seen as plugged, say) until perturbed
    empty: bool = False  # nothing in view at all
    topology_error: int = 0  # topology refuses this many times
    knot_after_reveal: bool = False  # a reveal move shows a knot that was hidden
    captures: int = 0


class FakeCamera:
    def __init__(self, scene: FakeScene) -> None:
        self.scene = scene

    def capture(self) -> Frame:
        self.scene.captures += 1
        rgb = np.zeros((H, W, 3), np.uint8)
        depth = np.full((H, W), 0.99, np.float32)  # the cable's top 1 cm over the table
        return Frame(rgb, depth, CAMERA, stamp=self.scene.captures)


class FakePerception:
    def __init__(self, scene: FakeScene) -> None:
        self.scene = scene
        self.calls: list[np.ndarray | None] = []

    def trace(self, frame: Frame, starts=None) -> Traced:
        self.calls.append(starts)
        ends = np.array([p for c in self.scene.cables for p in (c.path[0], c.path[-1])])
        if self.scene.empty:
            return Traced([], np.zeros((0, 2)))
        if self.scene.hidden_ends:
            return Traced([], ends)
        traces = []
        for c in self.scene.cables:
            path = c.path
            if starts is not None and np.linalg.norm(path[-1] - starts[0]) < np.linalg.norm(
                path[0] - starts[0]
            ):
                path = path[::-1]
            traces.append(CableTrace(path, c.termination))
        return Traced(traces, ends)


class FakeTopology:
    def __init__(self, scene: FakeScene) -> None:
        self.scene = scene
        self.calls = 0

    def analyze(self, frame: Frame, traces: list[CableTrace]) -> CableTopology:
        self.calls += 1
        if self.scene.topology_error > 0:
            self.scene.topology_error -= 1
            raise ValueError("no knot verdict for the traced cable")
        cable = min(
            self.scene.cables,
            key=lambda c: min(
                np.linalg.norm(c.path[0] - traces[0].start), np.linalg.norm(c.path[-1] - traces[0].start)
            ),
        )
        if cable.work <= 0:
            return CableTopology(False, "0_1", 0)
        n = len(traces[0].path)
        return CableTopology(
            True,
            cable.knot_type,
            3,
            [
                GraspPixel("cage", tuple(traces[0].path[n // 4]), n // 4),
                GraspPixel("pinch", tuple(traces[0].path[n // 2]), n // 2),
            ],
        )


@dataclass
class FakeRobot:
    scene: FakeScene
    refuse: object = None  # callable(action) -> str error code, or None to accept
    fail: bool = False
    done: list = field(default_factory=list)
    refused: list = field(default_factory=list)
    #: accepted runs (counted from 0) during which the executor goes away: the action is cut
    #: short before it changed the scene, and kept in ``interrupted``
    lose_at: set = field(default_factory=set)
    back: bool = True  # whether the executor is back when waited for
    interrupted: list = field(default_factory=list)
    waits: list = field(default_factory=list)  # the timeout of each wait_back
    asked: list = field(default_factory=list)  # every action asked, in order (refused ones too)

    def wait_back(self, timeout: float) -> bool:
        self.waits.append(timeout)
        return self.back

    def run(self, action) -> MotionOutcome:
        self.asked.append(action)
        code = self.refuse(action) if self.refuse else None
        if code:
            self.refused.append(action)
            return MotionOutcome("refused", code, f"{code} (fake)")
        if len(self.done) + len(self.interrupted) in self.lose_at:
            self.interrupted.append(action)
            return MotionOutcome(
                "executor_lost", "UNAVAILABLE", "the executor's liveliness token is gone (fake)"
            )
        self.done.append(action)
        if self.fail:
            return MotionOutcome("failed", "INTERNAL", "the arm stopped")
        s = self.scene
        if isinstance(action, Perturbation):
            s.hidden_ends = False
        if isinstance(action, ExposureMove):
            for c in s.cables:
                inside = (c.path.min(axis=1) >= BORDER) & (c.path[:, 0] <= W - 1 - BORDER)
                inside &= c.path[:, 1] <= H - 1 - BORDER
                if c.termination == "edge" or not inside.all():
                    # the cable is drawn into view: its trace ends at its end, inside the border
                    c.termination = "endpoint"
                    c.path = c.path[inside]
                    break
        if isinstance(action, CagePinchDilation):
            for c in s.cables:
                if action.partial and c.termination in ("retrace", "step_limit"):
                    c.termination = "endpoint"
                    break
                if not action.partial and c.work > 0:
                    c.work -= 1
                    break
        if isinstance(action, EndpointSeparation) and s.knot_after_reveal:
            s.knot_after_reveal = False
            s.cables[0].work = s.cables[0].dilations_per_knot
        return MotionOutcome("succeeded", duration=3.0, planning_seconds=0.01)


class FakeClock:
    def __init__(self, step: float = 1.0) -> None:
        self.t = 0.0
        self.step = step

    def __call__(self) -> float:
        self.t += self.step
        return self.t


def ports_for(scene: FakeScene, robot: FakeRobot | None = None, clock=None):
    from ltodo.policy.base import Ports

    robot = robot or FakeRobot(scene)
    log = ListLog()
    ports = Ports(
        FakeCamera(scene), FakePerception(scene), FakeTopology(scene), robot, log, clock or FakeClock(0.01)
    )
    return ports, robot, log
