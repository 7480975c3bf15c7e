"""ABB YuMi (IRB 14000) joint data used on the Python side.

Joint order is the kinematic chain order of one arm: ABB joints 1, 2, 7, 3, 4, 5, 6. Limits are the
manufacturer's published position ranges and maximum speeds (see ``shared/reference/stack-notes.md``);
both arms share them. The executor enforces its own copy of these limits; this module exists so that
policies can draw targets that the executor will accept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

JOINT_NAMES = ("joint_1", "joint_2", "joint_7", "joint_3", "joint_4", "joint_5", "joint_6")
DOF = len(JOINT_NAMES)

_LIMITS_DEG = (
    (-168.5, 168.5),
    (-143.5, 43.5),
    (-168.5, 168.5),
    (-123.5, 80.0),
    (-290.0, 290.0),
    (-88.0, 138.0),
    (-229.0, 229.0),
)
_MAX_SPEED_DEG = (180.0, 180.0, 180.0, 180.0, 400.0, 400.0, 400.0)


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


def random_targets(rng: np.random.Generator, count: int, fraction: float = 0.3) -> list[np.ndarray]:
    """``count`` joint targets drawn uniformly in the central ``fraction`` of each joint's range.

    Staying near the middle of the ranges keeps exercise moves short and far from the limits."""
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    mid = (LIMITS.lower + LIMITS.upper) / 2
    half = (LIMITS.upper - LIMITS.lower) / 2 * fraction
    return [mid + rng.uniform(-1, 1, DOF) * half for _ in range(count)]
