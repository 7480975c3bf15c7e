"""Grasps whose open fingers would come down on another strand are found from depth and turned.

The camera looks straight down from 1 m at 1 mm per pixel; the table is at depth 1.0 and a strand
of 10 mm lies as a band 1 cm high. A grasp at the origin with yaw 0 closes along world x, so its
open finger pads cover x in +-[25, 33] mm and y in +-6 mm."""

from __future__ import annotations

import numpy as np
import pytest

from ltodo.policy.actions import GraspPose
from ltodo.policy.camera_model import PinholeCamera
from ltodo.policy.grasp_planning import GraspPlanner

N = 400
_pose = np.eye(4)
_pose[:3, :3] = np.diag([1.0, -1.0, -1.0])  # camera x = world x, y = -world y, z down
_pose[:3, 3] = (0.0, 0.0, 1.0)
CAMERA = PinholeCamera(N, N, 1000.0, 1000.0, N / 2, N / 2, _pose)


def depth_with_strand_at(x_mm: float | None) -> np.ndarray:
    """The table, and a strand along world y centred at ``x`` mm (10 mm wide, top 10 mm high)."""
    depth = np.full((N, N), 1.0, np.float32)
    if x_mm is not None:
        u = int(round(N / 2 + x_mm))
        depth[:, u - 5 : u + 5] = 0.99
    return depth


GRASP = GraspPose("left", (0.0, 0.0, 0.008), 0.0)  # a strand on the table under the tool centre


def test_the_table_under_the_fingers_is_clear():
    planner = GraspPlanner(CAMERA, depth_with_strand_at(None))
    assert planner.finger_obstruction(GRASP) == pytest.approx(-0.0043, abs=1e-6)
    assert planner.fingers_clear(GRASP)


def test_a_strand_under_a_finger_pad_blocks_the_grasp():
    planner = GraspPlanner(CAMERA, depth_with_strand_at(29.0))
    # the strand's top (10 mm) against fingertips at 8 - 3.7 mm
    assert planner.finger_obstruction(GRASP) == pytest.approx(0.0057, abs=2e-4)
    assert not planner.fingers_clear(GRASP)
    # the hand turned a quarter turn closes along y: its pads miss the strand
    assert planner.fingers_clear(GraspPose("left", GRASP.position, np.pi / 2))
    # the same strand under the tool centre is the one grasped, between the fingers
    assert GraspPlanner(CAMERA, depth_with_strand_at(0.0)).fingers_clear(GRASP)
    # half a turn is the same footprint
    assert not planner.fingers_clear(GRASP.flipped())


def test_a_grasp_turns_off_square_until_its_fingers_miss_the_strand():
    # a short piece of strand (y within 5 mm) under the +x finger pad: a turn of 15 degrees
    # either way still lands on it, 30 degrees clears it
    depth = np.full((N, N), 1.0, np.float32)
    u, v = int(round(N / 2 + 29)), N // 2
    depth[v - 5 : v + 5, u - 5 : u + 5] = 0.99
    planner = GraspPlanner(CAMERA, depth)
    turned = planner.clear_yaw(GRASP)
    assert turned.yaw == pytest.approx(np.radians(30)) and turned.position == GRASP.position
    assert planner.fingers_clear(turned) and not planner.fingers_clear(GRASP)
    # a clear grasp is left square; a strand no turn avoids leaves the least pressing one
    assert planner.clear_yaw(GraspPose("left", (0.1, 0.0, 0.008), 0.0)).yaw == 0.0
    long_strand = GraspPlanner(CAMERA, depth_with_strand_at(29.0))
    kept = long_strand.clear_yaw(GRASP)
    assert not long_strand.fingers_clear(kept)
    assert long_strand.finger_obstruction(kept) <= long_strand.finger_obstruction(GRASP)
