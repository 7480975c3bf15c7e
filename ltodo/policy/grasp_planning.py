"""From trace pixels to grasp poses in the robot base frame, with the alternatives to fall back on.

A grasp point found in the image (a trace index) becomes a :class:`~ltodo.policy.actions.GraspPose`:
lifted to the base frame with the depth image, the tool centre put ``radius`` below the cable's top
but never lower than ``min_height`` over the table (the fingertips reach past the tool centre
point), the fingers closing across the cable's local direction (so a cage straddles it and a pinch
closes on it). The arm is chosen by which side of the body the point is on (the YuMi's left arm is
on +y); for a two-handed move, the point further to +y goes to the left arm, so the arms never
cross. When the executor refuses a grasp (unreachable, colliding), :func:`alternatives` lists what
to try next, in order: the hand turned half a turn, the other arm, then points a little further
along the same cable on either side.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from ltodo.policy.actions import GraspPose
from ltodo.policy.camera_model import PinholeCamera


@dataclass(frozen=True)
class GraspGeometry:
    """Tunables of grasp poses.

    Attributes:
        cable_radius: metres from the cable's top to its axis (5 mm cables in the simulator).
        min_height: lowest tool-centre height over the table (8 mm: the fingertips reach 3.7 mm past
            the tool centre point; less would drive them into the table).
        direction_span: trace points on each side used for the local cable direction.
        shift_step: trace points between alternative grasp points along the cable.
        shifts: how many alternative points on each side.
    """

    cable_radius: float = 0.005
    min_height: float = 0.008
    direction_span: int = 3
    shift_step: int = 4
    shifts: int = 2


def side_arm(point: np.ndarray) -> str:
    """The arm on the point's side of the body (left on +y)."""
    return "left" if float(point[1]) >= 0.0 else "right"


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


class GraspPlanner:
    """Grasp poses on the traces of one frame."""

    def __init__(
        self, camera: PinholeCamera, depth: np.ndarray, geometry: GraspGeometry | None = None
    ) -> None:
        self.camera = camera
        self.depth = depth
        self.geometry = geometry or GraspGeometry()

    def point(self, pixel) -> tuple[np.ndarray, bool]:
        """Base-frame point of the cable's top at ``pixel`` and whether depth was known there."""
        pts, valid = self.camera.lift(np.asarray(pixel, dtype=float).reshape(1, 2), self.depth)
        return pts[0], bool(valid[0])

    def yaw_across(self, path: np.ndarray, index: int) -> float:
        """Yaw of the finger closing axis, across the cable's direction at ``path[index]``."""
        n = len(path)
        span = self.geometry.direction_span
        a, b = max(index - span, 0), min(index + span, n - 1)
        if b == a:
            return 0.0
        ends = self.camera.on_plane(np.asarray(path)[[a, b]], 0.0)
        d = ends[1, :2] - ends[0, :2]
        along = math.atan2(d[1], d[0]) if np.linalg.norm(d) > 1e-9 else 0.0
        # A parallel gripper is symmetric: of the two yaws across the cable take the one nearest the
        # hand's home yaw (closing axis along world x), which is the easier wrist turn.
        yaw = _wrap(along + math.pi / 2)
        return yaw if abs(yaw) <= math.pi / 2 else _wrap(yaw + math.pi)

    def pose(self, path: np.ndarray, index: int, arm: str | None = None) -> GraspPose:
        """The grasp at ``path[index]`` (by ``arm``, else the arm on its side)."""
        index = int(np.clip(index, 0, len(path) - 1))
        top, _valid = self.point(path[index])
        g = self.geometry
        z = max(float(top[2]) - g.cable_radius, g.min_height)
        position = (float(top[0]), float(top[1]), z)
        return GraspPose(arm or side_arm(top), position, self.yaw_across(path, index))

    def indices_near(self, path: np.ndarray, index: int) -> list[int]:
        """``index`` and the alternative points on either side of it along the trace, nearest first."""
        g = self.geometry
        out = [index]
        for k in range(1, g.shifts + 1):
            for s in (index + k * g.shift_step, index - k * g.shift_step):
                if 0 <= s < len(path):
                    out.append(s)
        return out


def alternatives(first: GraspPose) -> Iterator[GraspPose]:
    """The same point tried differently: as planned, hand turned, other arm, other arm turned."""
    other = "right" if first.arm == "left" else "left"
    yield first
    yield first.flipped()
    yield first.with_arm(other)
    yield first.with_arm(other).flipped()


def two_hand_arms(a: np.ndarray, b: np.ndarray) -> tuple[str, str]:
    """Arms for two points: the one further to +y gets the left arm (the arms do not cross)."""
    return ("left", "right") if float(a[1]) >= float(b[1]) else ("right", "left")
