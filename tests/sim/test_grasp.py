"""Pinch and cage grasps: pinch drags, cage lets the cable slide but never escape; knots survive pulls."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from services.simulator.world import GraspError, invariant
from services.simulator.world.grasp import CAGE_BAR_GAP


def capsule_centre(world, cable: int, capsule: int) -> np.ndarray:
    body = world.cables[cable].bodies[capsule]
    return np.array(p.getBasePositionAndOrientation(body, physicsClientId=world.client)[0])


def tangent(line: np.ndarray, k: int) -> np.ndarray:
    t = line[min(k + 1, len(line) - 1)] - line[max(k - 1, 0)]
    t[2] = 0
    return t / np.linalg.norm(t)


def test_pinch_drags_the_cable(world):
    world.load("loops", 3)
    line = world.centrelines()[0]
    k = len(line) // 2
    start = line[k].copy()
    world.grasp("v", "pinch", start)
    up = start + [0, 0, 0.04]
    world.move_grasp("v", up, speed=0.1)
    target = up + 0.15 * np.array([1.0, 0.5, 0.0]) / np.linalg.norm([1.0, 0.5])
    errors = []
    for waypoint in (up, target):
        world.move_grasp("v", waypoint, speed=0.1)
        for _ in range(500):
            world.step(1)
            errors.append(np.linalg.norm(capsule_centre(world, 0, k) - world.gripper_position("v")))
    assert np.allclose(world.gripper_position("v"), target)
    assert max(errors) < 0.003  # the grasped point follows within a few mm
    assert np.linalg.norm(capsule_centre(world, 0, k) - target) < 0.002
    assert world.checks().max_joint_gap < 0.002
    world.release("v")
    world.step(250)
    assert capsule_centre(world, 0, k)[2] < 0.01  # fell back onto the table
    assert not world.grasps and not world.virtual


def test_cage_lets_the_cable_slide_but_never_escape(world):
    world.load("loops", 3)
    line = world.centrelines()[0]
    k = len(line) // 2
    radius = world.cables[0].params.radius
    g = world.grasp("v", "cage", line[k])
    assert g.cage_body is not None
    start = world.gripper_position("v").copy()
    lifted = start + [0, 0, 0.03]
    along = lifted + 0.2 * tangent(line, k)
    worst = 0.0
    for waypoint in (lifted, along):
        world.move_grasp("v", waypoint, speed=0.2)
        for _ in range(400):
            world.step(1)
            _ci, _k, dist = world.nearest_capsule(world.gripper_position("v"))
            worst = max(worst, dist)
    # the cable axis stays inside the window (bar surfaces at cable radius + 3 mm from the centre)
    assert worst < CAGE_BAR_GAP + 0.0016
    cage_moved = np.linalg.norm(world.gripper_position("v") - start)
    cable_moved = np.linalg.norm(capsule_centre(world, 0, k) - line[k])
    assert cage_moved > 0.19
    assert cable_moved < cage_moved - 0.05  # slid through the cage
    _ci, now_k, _ = world.nearest_capsule(world.gripper_position("v"))
    assert abs(now_k - k) >= 2
    # sideways pull: the cable is dragged along, still caged
    side = world.gripper_position("v") + 0.1 * np.array([-tangent(line, k)[1], tangent(line, k)[0], 0.0])
    world.move_grasp("v", side, speed=0.2)
    for _ in range(200):
        world.step(1)
        _ci, _k, dist = world.nearest_capsule(world.gripper_position("v"))
        worst = max(worst, dist)
    assert worst < CAGE_BAR_GAP + 0.0016, worst
    assert radius > 0
    world.release("v")
    world.step(10)
    assert g.cage_body not in [
        p.getBodyUniqueId(i, physicsClientId=world.client)
        for i in range(p.getNumBodies(physicsClientId=world.client))
    ]


def _pull_ends(world, distance: float) -> None:
    line = world.centrelines()[0]
    centre = line.mean(axis=0)
    for name, k in (("a", 0), ("b", len(line) - 1)):
        world.grasp(name, "pinch", line[k])
        out = line[k] - centre
        out[2] = 0
        world.move_grasp(name, line[k] + distance * out / np.linalg.norm(out), speed=0.05)
    world.step(int(distance / 0.05 * world.physics.rate) + 100)
    for name in ("a", "b"):
        world.release(name)
    world.step(200)


def test_a_knot_survives_a_gentle_pull_of_the_ends(world):
    world.load("overhand", 2)
    _pull_ends(world, 0.08)
    line = world.centrelines()[0]
    assert invariant.knot_type(line) == "3_1"
    assert world.checks().max_joint_gap < 0.002


def test_a_loose_loop_does_not_become_a_knot(world):
    world.load("loops", 0)
    _pull_ends(world, 0.08)
    assert invariant.knot_type(world.centrelines()[0]) == "0_1"


def test_grasp_errors(world):
    world.load("loops", 3)
    with pytest.raises(GraspError, match="no cable within"):
        world.grasp("v", "pinch", [0.45, 0.0, 0.5])
    with pytest.raises(GraspError, match="kind"):
        world.grasp("v", "squeeze", world.centrelines()[0][3])
    with pytest.raises(GraspError, match="point"):
        world.grasp("left", "pinch", world.centrelines()[0][3])
    with pytest.raises(GraspError, match="no cable within"):
        world.grasp("left", "pinch")  # home: the tool point is far above the table
    world.grasp("v", "pinch", world.centrelines()[0][3])
    with pytest.raises(GraspError, match="already holds"):
        world.grasp("v", "cage", world.centrelines()[0][3])
    with pytest.raises(GraspError, match="joint setpoints"):
        world.move_grasp("left", [0.4, 0, 0.1])
    with pytest.raises(GraspError, match="no virtual gripper"):
        world.move_grasp("w", [0.4, 0, 0.1])
    world.release("v")
    world.release("v")  # releasing an open gripper is a no-op


def _ik(world, arm: str, target: np.ndarray, orientation, seed: int = 0) -> np.ndarray:
    """Repeated damped IK with random restarts (stack-notes: one call is inaccurate); teleports the
    arm to the best solution and returns its 7 joints."""
    robot = world.robot
    pc = {"physicsClientId": world.client}
    movable = [
        j for j in range(p.getNumJoints(robot.body, **pc)) if p.getJointInfo(robot.body, j, **pc)[2] != 4
    ]
    index = [movable.index(j) for j in robot.joints[arm]]
    other = "right" if arm == "left" else "left"
    keep = robot.state(other).position
    rng = np.random.default_rng(seed)
    best, best_err = None, np.inf
    for restart in range(40):
        q = robot.state(arm).position if restart == 0 else rng.uniform(robot.lower[arm], robot.upper[arm])
        for _ in range(15):
            qs = {arm: q, other: keep}
            robot.reset(qs["left"], qs["right"])
            sol = p.calculateInverseKinematics(
                robot.body, robot.tcp_link[arm], target.tolist(), list(orientation),
                jointDamping=[0.01] * len(movable), maxNumIterations=100, residualThreshold=1e-6,
                physicsClientId=world.client,
            )  # fmt: skip
            q = np.clip(np.array(sol)[index], robot.lower[arm], robot.upper[arm])
        qs = {arm: q, other: keep}
        robot.reset(qs["left"], qs["right"])
        pos, orn = robot.tcp_pose(arm)
        err = np.linalg.norm(pos - target) + 0.05 * (1 - abs(float(np.dot(orn, orientation))))
        if err < best_err:
            best, best_err = q, err
        if err < 0.001:
            break
    qs = {arm: best, other: keep}
    robot.reset(qs["left"], qs["right"])
    return best


def test_arm_pinch_at_the_tool_point_follows_the_arm(world):
    from services.simulator.world.grasp import grasp_orientation

    world.load("loops", 3)
    line = world.centrelines()[0]
    k = int(np.argmin(np.linalg.norm(line[:, :2] - [0.4, 0.2], axis=1)))  # within the left arm's reach
    orientation = grasp_orientation(tangent(line, k))
    q = _ik(world, "left", line[k], orientation)
    tcp, _ = world.robot.tcp_pose("left")
    assert np.linalg.norm(tcp - line[k]) < 0.005
    world.set_joint_targets(left=q)
    world.grasp("left", "pinch")
    assert world.robot_state()["left"]["grasp"] == "pinch"
    lifted = line[k] + [0, 0, 0.06]
    q_up = _ik(world, "left", lifted, orientation)
    world.reset_joints(q, world.robot.state("right").position)
    world.set_joint_targets(left=q_up)
    world.step(300)
    tcp, _ = world.robot.tcp_pose("left")
    assert np.linalg.norm(tcp - lifted) < 0.005
    grasped = world.grasps["left"]
    assert np.linalg.norm(capsule_centre(world, 0, grasped.capsule) - tcp) < 0.02
    assert capsule_centre(world, 0, grasped.capsule)[2] > 0.04
    world.release("left")
    assert world.robot_state()["left"]["grasp"] == "open"
