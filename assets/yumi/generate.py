"""Write ``yumi.urdf`` from the published YuMi (IRB 14000) kinematics table.

The table (joint origins, rpy, limits, maximum speeds) is the public kinematics of the BSD-licensed
description by Orebro University, quoted in ``shared/reference/stack-notes.md``. The limits and
speeds are read from ``yumi_limits.json`` beside this file, the one source the Python library and
the executor read as well (``tests/test_robot_constants.py`` checks that they agree); geometry and masses
are the project's own: every link is a capsule-like pair of standard primitives (a cylinder from the
link origin to the next joint plus a sphere at each end), so the file stays plain URDF that any
parser (pybullet, the Rust executor's) reads. Run ``python assets/yumi/generate.py`` after changing
the table; ``tests/sim/test_assets.py`` checks that the committed file is up to date.

Frames: ``world`` is the robot base frame, z up, x forward (towards the workspace). The base plate
spans z 0..0.1; the body frame sits at z = 0.1. Chain order of one arm is ABB joints 1, 2, 7, 3, 4,
5, 6 (``yumi_joint_1_r``, ``yumi_joint_2_r``, ``yumi_joint_7_r``, ...), every axis local z. Each
gripper has two prismatic fingers (0..0.025 m each, opening = 2 q) and a fixed tool-centre-point
link ``gripper_<side>_tcp`` 0.13 m past the gripper base, between the finger tips.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
OUT = HERE / "yumi.urdf"
LIMITS = {j["abb"]: j for j in json.loads((HERE / "yumi_limits.json").read_text())["joints"]}

PI = math.pi
# (ABB joint number, origin xyz, rpy); joint 1's origin is the right arm's; the left arm's is
# mirrored below. Limits and speeds come from yumi_limits.json (LIMITS).
ORIGINS = [
    (1, (0.05355, -0.0725, 0.41492), (-0.9795, -0.5682, -2.3155)),
    (2, (0.03, 0.0, 0.1), (PI / 2, 0.0, 0.0)),
    (7, (-0.03, 0.17283, 0.0), (-PI / 2, 0.0, 0.0)),
    (3, (-0.04188, 0.0, 0.07873), (PI / 2, -PI / 2, 0.0)),
    (4, (0.0405, 0.16461, 0.0), (-PI / 2, 0.0, 0.0)),
    (5, (-0.027, 0.0, 0.10039), (PI / 2, 0.0, 0.0)),
    (6, (0.027, 0.029, 0.0), (-PI / 2, 0.0, 0.0)),
]
# (ABB joint number, origin xyz, rpy, lower deg, upper deg, max speed deg/s) in chain order
CHAIN = [
    (abb, xyz, rpy, LIMITS[abb]["lower_deg"], LIMITS[abb]["upper_deg"], LIMITS[abb]["max_speed_deg_s"])
    for abb, xyz, rpy in ORIGINS
]
LEFT_JOINT_1 = ((0.05355, 0.0725, 0.41492), (0.9781, -0.5716, 2.3180))
FLANGE_TO_GRIPPER = ((0.0, 0.0, 0.007), (0.0, 0.0, PI))
FINGER_ORIGIN_Z = 0.0837
FINGER_Y = 0.0065
FINGER_TRAVEL = 0.025
TCP_Z = 0.13

# Per link (after joint k of the chain): capsule radius (m), mass (kg), effort (N m) of the joint.
LINKS = [(0.050, 1.6, 42.0), (0.048, 1.4, 42.0), (0.042, 1.1, 24.0), (0.040, 1.0, 24.0),
         (0.036, 0.8, 12.0), (0.032, 0.5, 6.0), (0.030, 0.2, 6.0)]  # fmt: skip
GREY = "0.85 0.85 0.87 1"
DARK = "0.25 0.25 0.28 1"


def _f(values) -> str:
    return " ".join(f"{float(v):.6g}" if abs(v) > 1e-12 else "0" for v in values)


def _rpy_aligning_z(v: np.ndarray) -> tuple[float, float, float]:
    """rpy of a frame whose z axis points along ``v`` (URDF fixed-axis roll-pitch-yaw).

    With roll 0, ``R = Rz(yaw) Ry(pitch)`` maps z to (cos yaw sin pitch, sin yaw sin pitch,
    cos pitch), so pitch and yaw follow from ``v`` directly; there is no gimbal-lock case (a
    direction in the link's x-y plane is pitch pi/2, which a full rotation-matrix decomposition
    gets wrong)."""
    z = v / np.linalg.norm(v)
    pitch = math.atan2(math.hypot(z[0], z[1]), z[2])
    yaw = math.atan2(z[1], z[0]) if math.hypot(z[0], z[1]) > 1e-12 else 0.0
    return 0.0, pitch, yaw


def _inertia_cylinder(mass: float, radius: float, length: float) -> tuple[float, float, float]:
    ixx = mass * (3 * radius**2 + length**2) / 12
    return ixx, ixx, mass * radius**2 / 2


def _capsule_link(name: str, end: tuple[float, float, float], radius: float, mass: float) -> str:
    """A link whose collision and visual are a cylinder from its origin to ``end`` with end spheres."""
    v = np.asarray(end, dtype=float)
    length = float(np.linalg.norm(v))
    parts = []
    if length > 1e-6:
        rpy = _rpy_aligning_z(v)
        mid = v / 2
        cyl = (
            f'<origin xyz="{_f(mid)}" rpy="{_f(rpy)}"/>'
            f'<geometry><cylinder radius="{radius}" length="{length:.6g}"/></geometry>'
        )
        parts.append((cyl, GREY))
        inertial_origin = f'<origin xyz="{_f(mid)}" rpy="{_f(rpy)}"/>'
        ixx, iyy, izz = _inertia_cylinder(mass, radius, length)
    else:
        inertial_origin = '<origin xyz="0 0 0"/>'
        ixx = iyy = izz = 0.4 * mass * radius**2
    for point in ((0.0, 0.0, 0.0), tuple(v)):
        parts.append((f'<origin xyz="{_f(point)}"/><geometry><sphere radius="{radius}"/></geometry>', GREY))
    body = [f'  <link name="{name}">']
    body.append(
        f'    <inertial>{inertial_origin}<mass value="{mass}"/>'
        f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/></inertial>'
    )
    for geom, colour in parts:
        body.append(
            f'    <visual>{geom}<material name="yumi_grey"><color rgba="{colour}"/></material></visual>'
        )
        body.append(f"    <collision>{geom}</collision>")
    body.append("  </link>")
    return "\n".join(body)


def _box_link(name: str, boxes: list[tuple[tuple, tuple, str]], mass: float, com: tuple) -> str:
    size = np.array(boxes[0][1], dtype=float)
    ixx = mass * (size[1] ** 2 + size[2] ** 2) / 12
    iyy = mass * (size[0] ** 2 + size[2] ** 2) / 12
    izz = mass * (size[0] ** 2 + size[1] ** 2) / 12
    body = [f'  <link name="{name}">']
    body.append(
        f'    <inertial><origin xyz="{_f(com)}"/><mass value="{mass}"/>'
        f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/></inertial>'
    )
    for centre, box, colour in boxes:
        geom = f'<origin xyz="{_f(centre)}"/><geometry><box size="{_f(box)}"/></geometry>'
        body.append(
            f'    <visual>{geom}<material name="m_{name}"><color rgba="{colour}"/></material></visual>'
        )
        body.append(f"    <collision>{geom}</collision>")
    body.append("  </link>")
    return "\n".join(body)


def _joint(name, kind, parent, child, xyz, rpy, axis=None, limit=None, extra="") -> str:
    out = [
        f'  <joint name="{name}" type="{kind}">',
        f'    <parent link="{parent}"/>',
        f'    <child link="{child}"/>',
    ]
    out.append(f'    <origin xyz="{_f(xyz)}" rpy="{_f(rpy)}"/>')
    if axis is not None:
        out.append(f'    <axis xyz="{_f(axis)}"/>')
    if limit is not None:
        lo, hi, effort, vel = limit
        out.append(
            f'    <limit lower="{lo:.6g}" upper="{hi:.6g}" effort="{effort:.6g}" velocity="{vel:.6g}"/>'
        )
        out.append('    <dynamics damping="0.5" friction="0"/>')
    if extra:
        out.append(extra)
    out.append("  </joint>")
    return "\n".join(out)


def _arm(side: str) -> list[str]:
    parts = []
    parent = "yumi_body"
    for k, (abb, xyz, rpy, lo, hi, speed) in enumerate(CHAIN):
        if k == 0 and side == "l":
            xyz, rpy = LEFT_JOINT_1
        link = f"yumi_link_{k + 1}_{side}"
        end = CHAIN[k + 1][1] if k + 1 < len(CHAIN) else FLANGE_TO_GRIPPER[0]
        radius, mass, effort = LINKS[k]
        parts.append(_capsule_link(link, end, radius, mass))
        parts.append(
            _joint(
                f"yumi_joint_{abb}_{side}",
                "revolute",
                parent,
                link,
                xyz,
                rpy,
                axis=(0, 0, 1),
                limit=(math.radians(lo), math.radians(hi), effort, math.radians(speed)),
            )
        )
        parent = link
    base = f"gripper_{side}_base"
    parts.append(_box_link(base, [((0, 0, 0.042), (0.06, 0.05, 0.084), DARK)], 0.25, (0, 0, 0.042)))
    parts.append(_joint(f"yumi_link_7_{side}_joint", "fixed", parent, base, *FLANGE_TO_GRIPPER))
    for finger, y, rpy, mimic in (("r", -FINGER_Y, (0, 0, 0), ""), ("l", FINGER_Y, (0, 0, PI), "_m")):
        link = f"gripper_{side}_finger_{finger}"
        parts.append(
            _box_link(link, [((-0.004, 0, 0.025), (0.008, 0.012, 0.05), DARK)], 0.02, (-0.004, 0, 0.025))
        )
        extra = f'    <mimic joint="gripper_{side}_joint" multiplier="1" offset="0"/>' if mimic else ""
        parts.append(
            _joint(
                f"gripper_{side}_joint{mimic}",
                "prismatic",
                base,
                link,
                (0, y, FINGER_ORIGIN_Z),
                rpy,
                axis=(-1, 0, 0),
                limit=(0.0, FINGER_TRAVEL, 20.0, 0.05),
                extra=extra,
            )
        )
    tcp = f"gripper_{side}_tcp"
    parts.append(
        f'  <link name="{tcp}">\n    <inertial><origin xyz="0 0 0"/><mass value="0.001"/>'
        '<inertia ixx="1e-8" ixy="0" ixz="0" iyy="1e-8" iyz="0" izz="1e-8"/></inertial>\n  </link>'
    )
    parts.append(_joint(f"gripper_{side}_tcp_joint", "fixed", base, tcp, (0, 0, TCP_Z), (0, 0, 0)))
    return parts


def urdf() -> str:
    """The complete URDF text."""
    parts = [
        '<?xml version="1.0"?>',
        "<!-- generated by assets/yumi/generate.py: do not edit -->",
        '<robot name="yumi">',
    ]
    parts.append(_box_link("world", [((-0.04, 0, 0.05), (0.3, 0.44, 0.1), DARK)], 5.0, (-0.04, 0, 0.05)))
    # The torso narrows upwards like the real one and its front stays behind the shoulders
    # (x = 0.03): at home the forearms hang beside its upper part (body frame z 0.1..0.29) and the
    # hands hover in front of it, so a single wide box would hold them.
    body_boxes = [
        ((-0.08, 0, 0.05), (0.22, 0.36, 0.1), GREY),
        ((-0.07, 0, 0.195), (0.2, 0.22, 0.19), GREY),
        ((-0.05, 0, 0.37), (0.16, 0.11, 0.16), GREY),
    ]
    parts.append(_box_link("yumi_body", body_boxes, 15.0, (-0.06, 0, 0.2)))
    parts.append(_joint("yumi_base_link_to_body", "fixed", "world", "yumi_body", (0, 0, 0.1), (0, 0, 0)))
    parts += _arm("r")
    parts += _arm("l")
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


def main() -> None:
    OUT.write_text(urdf())
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
