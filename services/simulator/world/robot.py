"""The simulated YuMi: loads ``assets/yumi/yumi.urdf``, maps joints, applies setpoints, reads state.

Joint vectors are in the chain order of one arm (ABB joints 1, 2, 7, 3, 4, 5, 6), radians, like
every message on the bus. Setpoints are tracked with pybullet position control at each joint's
effort and maximum speed from the URDF; :meth:`Robot.reset` teleports (for tests and scenario
start). Both prismatic fingers of a gripper are driven (pybullet ignores URDF mimic tags).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ltodo import yumi

REPO = Path(__file__).resolve().parents[3]
YUMI_URDF = REPO / "assets" / "yumi" / "yumi.urdf"
TABLE_URDF = REPO / "assets" / "table.urdf"

ABB_ORDER = yumi.ABB_JOINTS  # (1, 2, 7, 3, 4, 5, 6)
ARMS = ("left", "right")
_SIDE = {"left": "l", "right": "r"}
# The executor's home, the usual YuMi ready pose: arms folded, each gripper in front of the body
# on its own side, pointing forward and down (one source: assets/yumi/yumi_limits.json).
HOME = {arm: q.copy() for arm, q in yumi.HOME.items()}
FINGER_OPEN = 0.025  # m per finger


@dataclass
class ArmState:
    """Measured state of one arm: joints (7,), velocities (7,), finger opening (m), TCP pose."""

    position: np.ndarray
    velocity: np.ndarray
    opening: float
    tcp_position: np.ndarray
    tcp_orientation: np.ndarray


class Robot:
    """Handles of the loaded YuMi in one pybullet client."""

    def __init__(self, client: int, urdf: Path = YUMI_URDF) -> None:
        import pybullet as p

        self.client = client
        self.body = p.loadURDF(
            str(urdf),
            [0, 0, 0],
            useFixedBase=True,
            flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=client,
        )
        by_name = {}
        self.link_names: dict[int, str] = {-1: "world"}
        self.effort: dict[int, float] = {}
        self.max_speed: dict[int, float] = {}
        for j in range(p.getNumJoints(self.body, physicsClientId=client)):
            info = p.getJointInfo(self.body, j, physicsClientId=client)
            by_name[info[1].decode()] = j
            self.link_names[j] = info[12].decode()
            self.effort[j] = float(info[10])
            self.max_speed[j] = float(info[11])
        self.joints = {arm: [by_name[f"yumi_joint_{n}_{_SIDE[arm]}"] for n in ABB_ORDER] for arm in ARMS}
        self.fingers = {
            arm: [by_name[f"gripper_{_SIDE[arm]}_joint"], by_name[f"gripper_{_SIDE[arm]}_joint_m"]]
            for arm in ARMS
        }
        self.tcp_link = {arm: by_name[f"gripper_{_SIDE[arm]}_tcp_joint"] for arm in ARMS}
        self.finger_links = {
            arm: [*self.fingers[arm], by_name[f"yumi_link_7_{_SIDE[arm]}_joint"]] for arm in ARMS
        }
        self.lower = {}
        self.upper = {}
        for arm in ARMS:
            # Setpoints are checked against the exact limits of the one source (yumi_limits.json),
            # not the URDF's: it prints them to 5 decimals (138 deg -> 2.40855, below the
            # executor's 2.4085544), and a setpoint at the limit was refused as outside it.
            self.lower[arm] = np.asarray(yumi.LIMITS.lower, dtype=float).copy()
            self.upper[arm] = np.asarray(yumi.LIMITS.upper, dtype=float).copy()
        for j in range(-1, p.getNumJoints(self.body, physicsClientId=client)):
            p.changeDynamics(self.body, j, lateralFriction=0.6, physicsClientId=client)
        self.targets = {arm: HOME[arm].copy() for arm in ARMS}
        self.finger_targets = {arm: FINGER_OPEN for arm in ARMS}
        self.reset(HOME["left"], HOME["right"])

    def reset(self, left: np.ndarray, right: np.ndarray) -> None:
        """Teleport both arms (and hold them there); fingers keep their targets."""
        import pybullet as p

        for arm, q in (("left", left), ("right", right)):
            q = self._check(arm, q)
            for j, v in zip(self.joints[arm], q, strict=True):
                p.resetJointState(self.body, j, float(v), 0.0, physicsClientId=self.client)
            for j in self.fingers[arm]:
                p.resetJointState(self.body, j, self.finger_targets[arm], 0.0, physicsClientId=self.client)
            self.targets[arm] = q.copy()
        self.apply()

    def _check(self, arm: str, q) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (7,):
            raise ValueError(f"{arm} arm needs 7 joint values, got {q.shape[0]}")
        if not np.all(np.isfinite(q)):
            raise ValueError(f"{arm} arm joint values must be finite")
        tol = 1e-9
        if np.any(q < self.lower[arm] - tol) or np.any(q > self.upper[arm] + tol):
            bad = [i for i in range(7) if not self.lower[arm][i] - tol <= q[i] <= self.upper[arm][i] + tol]
            raise ValueError(f"{arm} arm joints {bad} (chain indices) outside their limits")
        return q

    def set_targets(self, left=None, right=None) -> None:
        """New position setpoints; ``None`` keeps an arm's last target."""
        if left is not None:
            self.targets["left"] = self._check("left", left)
        if right is not None:
            self.targets["right"] = self._check("right", right)
        self.apply()

    def set_fingers(self, arm: str, opening_per_finger: float) -> None:
        self.finger_targets[arm] = float(np.clip(opening_per_finger, 0.0, FINGER_OPEN))
        self.apply()

    def apply(self) -> None:
        """Send the current targets to pybullet's motors (persist until changed)."""
        import pybullet as p

        for arm in ARMS:
            for j, v in zip(self.joints[arm], self.targets[arm], strict=True):
                p.setJointMotorControl2(
                    self.body,
                    j,
                    p.POSITION_CONTROL,
                    targetPosition=float(v),
                    force=self.effort[j] * 4,
                    maxVelocity=self.max_speed[j],
                    positionGain=0.3,
                    velocityGain=1.0,
                    physicsClientId=self.client,
                )
            for j in self.fingers[arm]:
                p.setJointMotorControl2(
                    self.body,
                    j,
                    p.POSITION_CONTROL,
                    targetPosition=self.finger_targets[arm],
                    force=20.0,
                    maxVelocity=0.05,
                    physicsClientId=self.client,
                )

    def state(self, arm: str) -> ArmState:
        import pybullet as p

        js = p.getJointStates(self.body, self.joints[arm], physicsClientId=self.client)
        fs = p.getJointStates(self.body, self.fingers[arm], physicsClientId=self.client)
        tcp = p.getLinkState(
            self.body, self.tcp_link[arm], computeForwardKinematics=True, physicsClientId=self.client
        )
        return ArmState(
            np.array([s[0] for s in js]),
            np.array([s[1] for s in js]),
            float(sum(s[0] for s in fs)),
            np.array(tcp[4]),
            np.array(tcp[5]),
        )

    def tcp_pose(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        s = self.state(arm)
        return s.tcp_position, s.tcp_orientation


def deg(values) -> np.ndarray:
    return np.array([math.radians(v) for v in values])
