"""The YuMi's joint limits and home pose have one source, ``assets/yumi/yumi_limits.json``; every
place that uses them agrees with it (the executor's copy is checked by ``cargo test``:
``limits::tests``)."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from ltodo import yumi
from services.simulator.world import robot
from tests.conftest import REPO

SOURCE = json.loads((REPO / "assets" / "yumi" / "yumi_limits.json").read_text())


def test_the_python_library_reads_the_source():
    joints = SOURCE["joints"]
    assert tuple(j["abb"] for j in joints) == yumi.ABB_JOINTS
    np.testing.assert_allclose(yumi.LIMITS.lower, np.radians([j["lower_deg"] for j in joints]))
    np.testing.assert_allclose(yumi.LIMITS.upper, np.radians([j["upper_deg"] for j in joints]))
    np.testing.assert_allclose(yumi.LIMITS.max_velocity, np.radians([j["max_speed_deg_s"] for j in joints]))


@pytest.mark.parametrize("arm", ["left", "right"])
def test_the_simulator_homes_where_the_source_says(arm):
    np.testing.assert_allclose(robot.HOME[arm], np.radians(SOURCE["home_deg"][arm]))
    assert yumi.LIMITS.contains(robot.HOME[arm])
    assert robot.ABB_ORDER == yumi.ABB_JOINTS


def test_the_home_poses_mirror_each_other():
    left, right = (np.array(SOURCE["home_deg"][a]) for a in ("left", "right"))
    flips = [yumi.ABB_JOINTS.index(n) for n in (1, 7)]  # the sagittal mirror flips ABB joints 1 and 7
    np.testing.assert_allclose(right[flips], -left[flips])
    keep = [i for i in range(yumi.DOF) if i not in flips]
    np.testing.assert_allclose(right[keep], left[keep])


@pytest.mark.parametrize("side", ["l", "r"])
def test_the_committed_urdf_carries_the_source_limits(side):
    tree = ET.parse(REPO / "assets" / "yumi" / "yumi.urdf")
    joints = {j.get("name"): j.find("limit") for j in tree.getroot().iter("joint")}
    for k, n in enumerate(yumi.ABB_JOINTS):
        limit = joints[f"yumi_joint_{n}_{side}"]
        got = [float(limit.get(key)) for key in ("lower", "upper", "velocity")]
        want = [yumi.LIMITS.lower[k], yumi.LIMITS.upper[k], yumi.LIMITS.max_velocity[k]]
        np.testing.assert_allclose(got, want, atol=1e-5, err_msg=f"joint {n}: run assets/yumi/generate.py")
