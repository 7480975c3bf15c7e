"""Pinch and cage grasps, the two ways a gripper holds a cable (stack-notes.md, "Pinch and cage").

- Pinch: a world JOINT_FIXED constraint on the nearest capsule; its pivot is the gripper point in
  the capsule's frame and its frames are chosen so the grasp starts without a jump. Each step the
  constraint's world target is moved with ``changeConstraint`` to the gripper pose, *led* by a few
  steps of the gripper's motion (a moved target trails by about 1.7 mm at 0.1 m/s otherwise).
- Cage: a dynamic 0.3 kg body of four capsule bars (radius 3 mm) around the cable at
  +-(cable radius + 6 mm), bar friction 0.1, no collision with the table or the robot, driven the
  same way through a world JOINT_FIXED. The cable slides through the 16 mm window but cannot escape.

A gripper pose comes from an arm's tool-centre point or from a *virtual gripper* (a free point moved
by :meth:`GraspSet.move`), so tests can grasp and pull without inverse kinematics. The grasp frame:
z is the approach direction (down), y runs along the cable, x is the fingers' closing direction.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

PINCH, CAGE = "pinch", "cage"
LEAD_STEPS = 4
PINCH_FORCE = 500.0
CAGE_FORCE = 200.0
CAGE_MASS = 0.3
CAGE_BAR_RADIUS = 0.003
CAGE_BAR_GAP = 0.006  # bar axes sit at cable radius + this from the cable axis (16 mm window for 10 mm)
CAGE_FRICTION = 0.1


# The simulator keeps its own quaternion arithmetic instead of SciPy's Rotation: the two agree to
# about 1e-16 (tests/sim/test_rotations.py pins both), but physics amplifies the last bit. Measured:
# with SciPy here the integration scene (overhand seed 1) saw a different knot verdict on its
# second frame and was no longer untangled in 12 actions, and every simulator benchmark figure was
# measured with this arithmetic. Everything outside the physics uses SciPy.
def quat_mul(a, b) -> np.ndarray:
    """Hamilton product of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_inv(q) -> np.ndarray:
    """Inverse of a unit (x, y, z, w) quaternion."""
    return np.array([-q[0], -q[1], -q[2], q[3]])


def quat_from_matrix(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix."""
    m = r
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.array(q)
    return q / np.linalg.norm(q)


def grasp_orientation(cable_axis: np.ndarray) -> np.ndarray:
    """Top-down grasp frame for a cable running along ``cable_axis``: z down, y along the cable."""
    y = np.array([cable_axis[0], cable_axis[1], 0.0])
    if np.linalg.norm(y) < 1e-6:
        y = np.array([0.0, 1.0, 0.0])
    y /= np.linalg.norm(y)
    z = np.array([0.0, 0.0, -1.0])
    x = np.cross(y, z)
    return quat_from_matrix(np.column_stack([x, y, z]))


@dataclass
class Grasp:
    """One active grasp: what holds which capsule of which cable."""

    kind: str
    cable: int
    capsule: int
    constraint: int
    cage_body: int | None = None
    last_target: np.ndarray | None = None


@dataclass
class VirtualGripper:
    """A free gripper point: moves towards ``target`` at ``speed`` m/s each step."""

    position: np.ndarray
    orientation: np.ndarray
    target: np.ndarray
    speed: float = 0.1
    previous: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def advance(self, dt: float) -> None:
        self.previous = self.position.copy()
        d = self.target - self.position
        dist = float(np.linalg.norm(d))
        step = self.speed * dt
        self.position = self.target.copy() if dist <= step else self.position + d / dist * step


def cage_offsets(radius: float) -> list[tuple[list[float], list[float]]]:
    """Bar frames (position, quaternion) in the grasp frame: two bars along x above and below the
    cable (z = +-d), two along z beside it (x = +-d), with d = cable radius + 6 mm."""
    d = radius + CAGE_BAR_GAP
    along_x = [0.0, 0.7071067811865476, 0.0, 0.7071067811865476]  # capsule z -> x
    along_z = [0.0, 0.0, 0.0, 1.0]
    return [
        ([0.0, 0.0, d], along_x),
        ([0.0, 0.0, -d], along_x),
        ([d, 0.0, 0.0], along_z),
        ([-d, 0.0, 0.0], along_z),
    ]


def create_pinch(client: int, capsule_body: int, point: np.ndarray, orientation: np.ndarray) -> int:
    """World JOINT_FIXED holding ``capsule_body`` so that the gripper frame stays where it is."""
    import pybullet as p

    pos, orn = p.getBasePositionAndOrientation(capsule_body, physicsClientId=client)
    inv_pos, inv_orn = p.invertTransform(pos, orn)
    pivot, _ = p.multiplyTransforms(inv_pos, inv_orn, point.tolist(), [0, 0, 0, 1])
    parent_orn = quat_mul(quat_inv(orn), orientation)
    cid = p.createConstraint(
        capsule_body,
        -1,
        -1,
        -1,
        p.JOINT_FIXED,
        [0, 0, 0],
        list(pivot),
        point.tolist(),
        parentFrameOrientation=parent_orn.tolist(),
        childFrameOrientation=orientation.tolist(),
        physicsClientId=client,
    )
    p.changeConstraint(
        cid, point.tolist(), orientation.tolist(), maxForce=PINCH_FORCE, physicsClientId=client
    )
    return cid


def create_cage(
    client: int,
    cable_radius: float,
    point: np.ndarray,
    orientation: np.ndarray,
    ignore: list[tuple[int, int]],
) -> tuple[int, int]:
    """The cage body at ``point`` (grasp frame ``orientation``) and its world JOINT_FIXED driver."""
    import pybullet as p

    bar_len = 2 * (cable_radius + CAGE_BAR_GAP) + 2 * CAGE_BAR_RADIUS
    offsets = cage_offsets(cable_radius)
    shapes = p.createCollisionShapeArray(
        [p.GEOM_CAPSULE] * 4,
        radii=[CAGE_BAR_RADIUS] * 4,
        lengths=[bar_len] * 4,
        collisionFramePositions=[o[0] for o in offsets],
        collisionFrameOrientations=[o[1] for o in offsets],
        physicsClientId=client,
    )
    visual = p.createVisualShapeArray(
        [p.GEOM_CAPSULE] * 4,
        radii=[CAGE_BAR_RADIUS] * 4,
        lengths=[bar_len] * 4,
        visualFramePositions=[o[0] for o in offsets],
        visualFrameOrientations=[o[1] for o in offsets],
        rgbaColors=[[0.9, 0.6, 0.1, 1.0]] * 4,
        physicsClientId=client,
    )
    body = p.createMultiBody(
        CAGE_MASS,
        shapes,
        visual,
        basePosition=point.tolist(),
        baseOrientation=orientation.tolist(),
        physicsClientId=client,
    )
    p.changeDynamics(
        body, -1, lateralFriction=CAGE_FRICTION, linearDamping=0.0, angularDamping=0.0, physicsClientId=client
    )
    for other, link in ignore:
        p.setCollisionFilterPair(body, other, -1, link, 0, physicsClientId=client)
    orn = orientation.tolist()
    cid = p.createConstraint(
        body, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], point.tolist(), childFrameOrientation=orn,
        physicsClientId=client,
    )  # fmt: skip
    p.changeConstraint(cid, point.tolist(), orientation.tolist(), maxForce=CAGE_FORCE, physicsClientId=client)
    return body, cid


def drive(
    client: int, grasp: Grasp, position: np.ndarray, orientation: np.ndarray, previous: np.ndarray
) -> None:
    """Move a grasp's constraint target to the gripper pose, led by ``LEAD_STEPS`` of its motion."""
    import pybullet as p

    lead = position + LEAD_STEPS * (position - previous)
    force = PINCH_FORCE if grasp.kind == PINCH else CAGE_FORCE
    p.changeConstraint(
        grasp.constraint, lead.tolist(), orientation.tolist(), maxForce=force, physicsClientId=client
    )
    grasp.last_target = lead
