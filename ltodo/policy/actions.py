"""The primitives a policy asks the robot for, as plain data (no transport).

They mirror ``ltodo_msgs.MotionCommand`` (``services/policy`` translates), in the robot base frame,
metres and radians. A :class:`GraspPose` is a top-down tool-centre-point pose: position and the
yaw of the fingers' closing axis about world z (the fingers close along it, so a yaw across the
cable puts the fingers on either side of it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

ARMS = ("left", "right")


def _finite(name: str, values) -> None:
    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} is not finite: {arr.tolist()}")


@dataclass(frozen=True)
class GraspPose:
    """A top-down grasp of ``arm`` at ``position`` (x, y, z) with the fingers closing along yaw."""

    arm: str
    position: tuple[float, float, float]
    yaw: float

    def __post_init__(self) -> None:
        if self.arm not in ARMS:
            raise ValueError(f"arm must be one of {ARMS}, got {self.arm!r}")
        _finite("grasp position", self.position)
        _finite("grasp yaw", [self.yaw])

    def with_arm(self, arm: str) -> GraspPose:
        return GraspPose(arm, self.position, self.yaw)

    def flipped(self) -> GraspPose:
        """The same grasp with the hand turned half a turn (a parallel gripper is symmetric)."""
        yaw = math.atan2(math.sin(self.yaw + math.pi), math.cos(self.yaw + math.pi))
        return GraspPose(self.arm, self.position, yaw)


@dataclass(frozen=True)
class CagePinchDilation:
    """Cage one point, pinch another, pull them ``distance`` apart (``partial``: the 5 cm move)."""

    cage: GraspPose
    pinch: GraspPose
    distance: float
    partial: bool = False
    name = "cage_pinch_dilation"

    def __post_init__(self) -> None:
        if self.cage.arm == self.pinch.arm:
            raise ValueError("cage and pinch need different arms")
        if not (math.isfinite(self.distance) and 0 < self.distance <= 0.3):
            raise ValueError(f"dilation distance must be in (0, 0.3] m, got {self.distance}")


@dataclass(frozen=True)
class EndpointSeparation:
    """Pinch both endpoints, lift and pull them apart, place back (the reveal move)."""

    left: GraspPose
    right: GraspPose
    lift: float = 0.15
    separation: float = 0.2
    name = "endpoint_separation"

    def __post_init__(self) -> None:
        if (self.left.arm, self.right.arm) != ("left", "right"):
            raise ValueError("endpoint separation takes the left arm's grasp, then the right arm's")


@dataclass(frozen=True)
class ExposureMove:
    """Pinch the cable where it leaves the workspace and drag it to ``place`` (x, y, z)."""

    grasp: GraspPose
    place: tuple[float, float, float]
    name = "exposure_move"

    def __post_init__(self) -> None:
        _finite("exposure place", self.place)


@dataclass(frozen=True)
class Perturbation:
    """Pinch a point and translate it by ``offset`` (x, y, z) in the table plane."""

    grasp: GraspPose
    offset: tuple[float, float, float]
    name = "perturbation"

    def __post_init__(self) -> None:
        _finite("perturbation offset", self.offset)


@dataclass(frozen=True)
class PickPlace:
    """Pinch the cable with ``pick``, lift it, carry it to above ``place`` (x, y, z: the tool
    centre where it is put down), lower it there and let go (the executor's ``pick_place``: lift
    and carry 5 cm over the table). The hand keeps the pick's yaw at the place."""

    pick: GraspPose
    place: tuple[float, float, float]
    name = "pick_place"

    def __post_init__(self) -> None:
        _finite("pick-and-place place", self.place)


@dataclass(frozen=True)
class JointMove:
    """A joint-space move of both arms (chain order, radians)."""

    left: tuple[float, ...]
    right: tuple[float, ...]
    speed_scale: float = 0.5
    name = "joint_move"


@dataclass(frozen=True)
class Home:
    """Both arms to the ready pose."""

    name = "home"


Action = CagePinchDilation | EndpointSeparation | ExposureMove | Perturbation | PickPlace | JointMove | Home
