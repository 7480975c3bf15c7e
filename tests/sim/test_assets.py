"""The YuMi URDF: generated from the kinematics table, standard, matching the joint limits in ltodo."""

from __future__ import annotations

import importlib.util
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pybullet as p

from ltodo import yumi

ASSETS = Path(__file__).resolve().parents[2] / "assets"


def _generator():
    spec = importlib.util.spec_from_file_location("yumi_generate", ASSETS / "yumi" / "generate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_committed_urdf_is_up_to_date():
    assert (ASSETS / "yumi" / "yumi.urdf").read_text() == _generator().urdf()


def test_urdf_is_plain_and_matches_the_limits():
    root = ET.parse(ASSETS / "yumi" / "yumi.urdf").getroot()
    shapes = {g.tag for g in root.iter() if g.tag in ("box", "cylinder", "sphere", "capsule", "mesh")}
    assert shapes <= {"box", "cylinder", "sphere"}
    joints = {j.get("name"): j for j in root.iter("joint")}
    for side in "lr":
        for k, name in enumerate(yumi.JOINT_NAMES):
            j = joints[f"yumi_{name}_{side}"]
            assert j.get("type") == "revolute"
            lim = j.find("limit")
            assert float(lim.get("lower")) == np.float64(f"{yumi.LIMITS.lower[k]:.6g}")
            assert math.isclose(float(lim.get("upper")), yumi.LIMITS.upper[k], rel_tol=1e-5)
            assert math.isclose(float(lim.get("velocity")), yumi.LIMITS.max_velocity[k], rel_tol=1e-5)
            assert j.find("axis").get("xyz") == "0 0 1"
        m = joints[f"gripper_{side}_joint_m"]
        assert m.find("mimic").get("joint") == f"gripper_{side}_joint"
        assert float(joints[f"gripper_{side}_joint"].find("limit").get("upper")) == 0.025
    for link in root.iter("link"):
        inertial = link.find("inertial")
        assert inertial is not None and float(inertial.find("mass").get("value")) > 0, link.get("name")


def test_pybullet_loads_it_with_tool_points_and_fingers():
    from services.simulator.world.robot import HOME, Robot

    c = p.connect(p.DIRECT)
    try:
        robot = Robot(c)
        left, right = robot.state("left"), robot.state("right")
        assert np.allclose(left.position, HOME["left"]) and np.allclose(right.position, HOME["right"])
        assert left.opening == 0.05
        # home keeps the grippers above the body, out of the camera's view of the workspace
        assert left.tcp_position[0] < 0.15 and right.tcp_position[0] < 0.15
        assert left.tcp_position[1] * right.tcp_position[1] < 0  # one on each side
        # the tool point is 0.13 m past the gripper base along its z axis
        links = {p.getJointInfo(robot.body, j, physicsClientId=c)[12].decode(): j for j in range(23)}
        base = p.getLinkState(
            robot.body, links["gripper_l_base"], computeForwardKinematics=True, physicsClientId=c
        )
        z = np.array(p.getMatrixFromQuaternion(base[5])).reshape(3, 3)[:, 2]
        assert np.allclose(np.array(base[4]) + 0.13 * z, left.tcp_position, atol=1e-6)
    finally:
        p.disconnect(c)


def test_joint_setpoints_are_tracked(world):
    world.load("overhand", 0)
    rng = np.random.default_rng(0)
    left, right = yumi.random_targets(rng, 2, fraction=0.15)
    home = world.robot_state()
    step = 0.3  # rad from home, well inside the limits
    left = np.clip(home["left"]["position"] + step * np.sign(left), yumi.LIMITS.lower, yumi.LIMITS.upper)
    right = np.clip(home["right"]["position"] + step * np.sign(right), yumi.LIMITS.lower, yumi.LIMITS.upper)
    world.set_joint_targets(left, right)
    world.step(250)
    state = world.robot_state()
    assert np.abs(state["left"]["position"] - left).max() < 0.01
    assert np.abs(state["right"]["position"] - right).max() < 0.01
    world.reset_joints(home["left"]["position"], home["right"]["position"])
    assert np.allclose(world.robot_state()["left"]["position"], home["left"]["position"])
