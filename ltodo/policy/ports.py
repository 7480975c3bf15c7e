"""The ports a policy talks through: camera, perception, topology, robot and a decision log.

A policy in :mod:`ltodo.policy` never imports a transport. It is handed objects that satisfy these
protocols: ``services/policy`` wires them to the simulator, perception, topology and executor
services over Zenoh; unit tests hand it fakes that play any branch of the loop on demand. What
crosses a port is plain data (numpy arrays and the dataclasses below), so the same policy runs on
the simulator and, later, on a real YuMi with a real camera.

Pixels are ``(x, y)``: ``x`` right along a row, ``y`` down the image. Positions are metres in the
robot base frame (the URDF root, z up, table top at z = 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ltodo.policy.actions import Action
from ltodo.policy.camera_model import PinholeCamera

TERMINATIONS = ("endpoint", "edge", "retrace", "step_limit")


@dataclass
class Frame:
    """One capture: RGB ``(H, W, 3)`` uint8, depth ``(H, W)`` float32 metres along the optical
    axis (NaN or <= 0 where unknown), and the camera that took it. ``stamp`` orders frames."""

    rgb: np.ndarray
    depth: np.ndarray
    camera: PinholeCamera
    stamp: int = 0

    def __post_init__(self) -> None:
        self.rgb = np.asarray(self.rgb)
        self.depth = np.asarray(self.depth, dtype=np.float32)
        h, w = self.camera.height, self.camera.width
        if self.rgb.shape != (h, w, 3) or self.rgb.dtype != np.uint8:
            raise ValueError(
                f"rgb must be ({h}, {w}, 3) uint8 for this camera, got {self.rgb.shape} {self.rgb.dtype}"
            )
        if self.depth.shape != (h, w):
            raise ValueError(f"depth must be ({h}, {w}) for this camera, got {self.depth.shape}")


@dataclass
class CableTrace:
    """One traced cable: ordered pixels ``(N, 2)`` from its start, why the trace stopped (one of
    :data:`TERMINATIONS`) and the tracer's confidence in each point ``(N,)`` in [0, 1] (all 1 when
    the tracer gave none)."""

    path: np.ndarray
    termination: str
    confidence: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.path = np.asarray(self.path, dtype=np.float64).reshape(-1, 2)
        if self.termination not in TERMINATIONS:
            raise ValueError(f"termination must be one of {TERMINATIONS}, got {self.termination!r}")
        if self.confidence is None:
            self.confidence = np.ones(len(self.path))
        self.confidence = np.asarray(self.confidence, dtype=np.float64).reshape(-1)
        if len(self.confidence) != len(self.path):
            raise ValueError(f"{len(self.path)} trace points but {len(self.confidence)} confidences")

    @property
    def start(self) -> np.ndarray:
        return self.path[0]

    @property
    def end(self) -> np.ndarray:
        return self.path[-1]


@dataclass
class Traced:
    """What perception saw: the traces (one per start) and every detected endpoint ``(K, 2)``."""

    traces: list[CableTrace]
    endpoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def __post_init__(self) -> None:
        self.endpoints = np.asarray(self.endpoints, dtype=np.float64).reshape(-1, 2)


@dataclass(frozen=True)
class GraspPixel:
    """A cage or pinch point found by topology on a trace (pixel and trace index)."""

    kind: str  # "cage" | "pinch"
    pixel: tuple[float, float]
    trace_index: int


@dataclass
class CableTopology:
    """Topology of one traced cable: the exact verdict for it closed above everything, its name,
    the crossings left after cancellation and the grasps for its first knot."""

    knotted: bool
    knot_type: str = ""
    crossings: int = 0
    grasps: list[GraspPixel] = field(default_factory=list)

    def grasp(self, kind: str) -> GraspPixel | None:
        return next((g for g in self.grasps if g.kind == kind), None)


MOTION_STATUSES = ("succeeded", "refused", "stopped", "failed", "executor_lost")


@dataclass
class MotionOutcome:
    """How a primitive ended. ``status``: ``succeeded``; ``refused`` (checked and rejected before
    anything moved: unreachable, colliding, out of limits, ...); ``stopped`` (moved, then stopped
    early, e.g. on rising tension); ``failed`` (moved and went wrong, or no result in time from an
    executor that is still there); ``executor_lost`` (the executor went away while the primitive
    was asked or ran: no reply to the command, or its liveliness was lost or it restarted before
    the result. How far the motion got is unknown, so the primitive must not be sent again as it
    was: the scene has to be looked at afresh once the executor is back)."""

    status: str
    code: str = ""
    message: str = ""
    duration: float = 0.0  # seconds of motion
    planning_seconds: float = 0.0  # from the request to the robot's acceptance (planned and checked)

    def __post_init__(self) -> None:
        if self.status not in MOTION_STATUSES:
            raise ValueError(f"motion status must be one of {MOTION_STATUSES}, got {self.status!r}")

    @property
    def ok(self) -> bool:
        return self.status in ("succeeded", "stopped")


@dataclass
class Decision:
    """One observation or decision of an episode, as published for whoever follows it live or
    records it. ``branch`` names the box of appendix Figure 8 the policy is in."""

    step: int
    actions: int
    branch: str
    reason: str
    action: Action | None = None
    traces: list[CableTrace] = field(default_factory=list)
    knot_type: str = ""
    grasps: list[GraspPixel] = field(default_factory=list)
    outcome: MotionOutcome | None = None
    compute_seconds: float = 0.0
    frame_stamp: int = 0
    details: dict[str, str] = field(default_factory=dict)


class Camera(Protocol):
    """An overhead RGB-D camera with a known model and pose."""

    def capture(self) -> Frame: ...


class Perception(Protocol):
    """Traces cables in a frame: from ``starts`` ((K, 2) pixels) or, when None, from detected
    endpoints."""

    def trace(self, frame: Frame, starts: np.ndarray | None = None) -> Traced: ...


class Topology(Protocol):
    """Analyses ``traces[0]`` (the cable of interest; the others are other cables it may cross)."""

    def analyze(self, frame: Frame, traces: list[CableTrace]) -> CableTopology: ...


class Robot(Protocol):
    """Runs one checked primitive and says how it ended; returns only once the motion is over and
    the scene has come to rest (what a next capture must see).

    ``wait_back`` is asked after an ``executor_lost`` outcome: it waits up to ``timeout`` seconds
    for the executor to be there and ready again (a new process, which takes the robot's measured
    state as its start) and says whether it is."""

    def run(self, action: Action) -> MotionOutcome: ...

    def wait_back(self, timeout: float) -> bool: ...


class DecisionLog(Protocol):
    """Receives every decision as it is made."""

    def publish(self, decision: Decision) -> None: ...


class ListLog:
    """A :class:`DecisionLog` that keeps decisions in a list (tests, offline runs)."""

    def __init__(self) -> None:
        self.decisions: list[Decision] = []

    def publish(self, decision: Decision) -> None:
        self.decisions.append(decision)
