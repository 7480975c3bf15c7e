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
        finger_open: distance from the tool centre to an open finger's inner face along the
            closing axis (the simulator opens each finger 25 mm, as the YuMi's 50 mm stroke).
        finger_thickness, finger_width: a finger pad's extent along the closing axis and across
            it (``assets/yumi/yumi.urdf``: 8 x 12 mm).
        fingertip_drop: how far the fingertips reach below the tool centre point.
        finger_clearance: how far a fingertip may sit into what the depth image shows under it
            before the grasp counts as pressing on another strand (depth and pixel rounding).
        yaw_tilts: turns off square across the cable tried, in order, when the open fingers
            would press on another strand (:meth:`GraspPlanner.clear_yaw`).
    """

    cable_radius: float = 0.005
    min_height: float = 0.008
    direction_span: int = 3
    shift_step: int = 4
    shifts: int = 2
    finger_open: float = 0.025
    finger_thickness: float = 0.008
    finger_width: float = 0.012
    fingertip_drop: float = 0.0037
    finger_clearance: float = 0.0015
    yaw_tilts: tuple[float, ...] = (
        math.radians(15), math.radians(-15), math.radians(30), math.radians(-30),
    )  # fmt: skip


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
        return self.clear_yaw(GraspPose(arm or side_arm(top), position, self.yaw_across(path, index)))

    def clear_yaw(self, g: GraspPose) -> GraspPose:
        """``g``, or ``g`` turned by up to ``yaw_tilts`` off square across the cable so that its
        open fingers come down on the table rather than on another strand: the smallest turn that
        clears them, else the turn that presses least. A parallel gripper still closes on a cable
        met 30 degrees off square (the cage's window spans 16 / cos 30 = 18 mm of cable width)."""
        best, worst = g, self.finger_obstruction(g)
        if worst <= self.geometry.finger_clearance:
            return g
        for tilt in self.geometry.yaw_tilts:
            turned = GraspPose(g.arm, g.position, _wrap(g.yaw + tilt))
            pressed = self.finger_obstruction(turned)
            if pressed <= self.geometry.finger_clearance:
                return turned
            if pressed < worst - 1e-4:
                best, worst = turned, pressed
        return best

    def finger_obstruction(self, g: GraspPose) -> float:
        """How far (m) the open fingertips of grasp ``g`` would reach into what lies under the
        finger pads at the bottom of the descent, from the depth image (negative: clearance).

        A grasp is planned for the cable under the tool centre, but the open fingers come down
        25-33 mm to either side of it; in a knot another strand often lies there, and a finger
        driven onto it presses it into the strand below (seen in the simulator as strands
        overlapping by more than a radius during the descent, an invalid episode). Sampled on a
        3 x 3 grid per pad, each lifted with the nearest depth of a 3 x 3 pixel patch."""
        geo = self.geometry
        c = np.array([math.cos(g.yaw), math.sin(g.yaw)])  # closing axis
        a = np.array([-c[1], c[0]])  # along the cable
        t = geo.finger_open + np.linspace(0.0, geo.finger_thickness, 3)
        w = np.linspace(-geo.finger_width / 2, geo.finger_width / 2, 3)
        centre = np.asarray(g.position[:2], dtype=float)
        xy = np.array(
            [centre + s * ti * c + wi * a for s in (-1.0, 1.0) for ti in t for wi in w], dtype=float
        )
        pixels = self.camera.project(np.column_stack([xy, np.zeros(len(xy))]))
        inside = (
            (pixels[:, 0] >= 0) & (pixels[:, 0] < self.camera.width)
            & (pixels[:, 1] >= 0) & (pixels[:, 1] < self.camera.height)
        )  # fmt: skip
        if not inside.any():
            return -math.inf
        tops, valid = self.camera.lift(pixels[inside], self.depth, window=3)
        if not valid.any():
            return -math.inf
        tip = float(g.position[2]) - geo.fingertip_drop
        return float(tops[valid, 2].max()) - tip

    def fingers_clear(self, g: GraspPose) -> bool:
        """Whether ``g``'s open fingers come down on the table, not on another strand."""
        return self.finger_obstruction(g) <= self.geometry.finger_clearance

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
