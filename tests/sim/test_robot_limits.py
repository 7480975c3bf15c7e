"""The simulated YuMi takes every setpoint the executor may send, up to the exact joint limits.

Regression: the URDF prints limits to 5 decimals (138 deg -> 2.40855 rad) and the simulator used to
check setpoints against those, so a setpoint the executor had clamped to the exact limit
(2.4085544 rad) was refused as outside it, and the arm stopped short of a grasp."""

from __future__ import annotations

import numpy as np
import pytest

from ltodo import yumi
from services.simulator.world.world import World


@pytest.fixture(scope="module")
def robot():
    w = World()
    try:
        yield w.robot
    finally:
        w.close()


def test_setpoints_at_the_exact_limits_are_taken(robot):
    for arm in ("left", "right"):
        for bound in (yumi.LIMITS.lower, yumi.LIMITS.upper):
            q = np.asarray(bound, dtype=float)
            robot.set_targets(**{arm: q})
            assert np.allclose(robot.targets[arm], q)


def test_setpoints_past_the_limits_are_refused(robot):
    q = np.asarray(yumi.LIMITS.upper, dtype=float) + np.radians(0.01)
    with pytest.raises(ValueError, match="outside their limits"):
        robot.set_targets(left=q)
