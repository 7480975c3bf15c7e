"""ABB YuMi (IRB 14000) joint data used on the Python side.

Joint order is the kinematic chain order of one arm: ABB joints 1, 2, 7, 3, 4, 5, 6. Limits are the
manufacturer's published position ranges and maximum speeds; both arms share them. They, and the
home pose, are read from ``assets/yumi/yumi_limits.json``, the one file the executor (at build
time), the URDF generator and the simulator read too, so a limit is changed in one place; this
module exists so that policies can draw targets that the executor will accept.

>>> JOINT_NAMES[2], round(float(np.degrees(LIMITS.upper[3])), 1)
('joint_7', 80.0)
>>> bool(LIMITS.contains(HOME["left"])) and bool(LIMITS.contains(HOME["right"]))
True
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SOURCE = Path(__file__).resolve().parents[1] / "assets" / "yumi" / "yumi_limits.json"
_DATA = json.loads(SOURCE.read_text())

ABB_JOINTS = tuple(int(j["abb"]) for j in _DATA["joints"])  # ABB joint number of each chain index
JOINT_NAMES = tuple(f"joint_{n}" for n in ABB_JOINTS)
DOF = len(JOINT_NAMES)

_LIMITS_DEG = tuple((j["lower_deg"], j["upper_deg"]) for j in _DATA["joints"])
_MAX_SPEED_DEG = tuple(j["max_speed_deg_s"] for j in _DATA["joints"])
ACCELERATION_PER_VELOCITY = float(_DATA["acceleration_per_velocity"])  # 1/s, our choice, not ABB data
JERK_PER_ACCELERATION = float(_DATA["jerk_per_acceleration"])  # 1/s, our choice, not ABB data


@dataclass(frozen=True)
class JointLimits:
    """Per-joint position range (rad) and maximum speed (rad/s) of one arm."""

    lower: np.ndarray
    upper: np.ndarray
    max_velocity: np.ndarray

    def contains(self, q: np.ndarray) -> bool:
        """True when every joint of ``q`` is finite and inside its range."""
        q = np.asarray(q, dtype=float)
        return bool(
            q.shape == (DOF,)
            and np.all(np.isfinite(q))
            and np.all(q >= self.lower)
            and np.all(q <= self.upper)
        )


LIMITS = JointLimits(
    lower=np.radians([lo for lo, _ in _LIMITS_DEG]),
    upper=np.radians([hi for _, hi in _LIMITS_DEG]),
    max_velocity=np.radians(_MAX_SPEED_DEG),
)

HOME = {arm: np.radians(_DATA["home_deg"][arm]) for arm in ("left", "right")}
"""The home (ready) pose of each arm, radians, chain order: the executor's ``home`` primitive."""


def random_targets(rng: np.random.Generator, count: int, fraction: float = 0.3) -> list[np.ndarray]:
    """``count`` joint targets drawn uniformly in the central ``fraction`` of each joint's range.

    Staying near the middle of the ranges keeps exercise moves short and far from the limits."""
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    mid = (LIMITS.lower + LIMITS.upper) / 2
    half = (LIMITS.upper - LIMITS.lower) / 2 * fraction
    return [mid + rng.uniform(-1, 1, DOF) * half for _ in range(count)]
