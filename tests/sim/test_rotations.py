"""Quaternions through SciPy's Rotation: the numbers the hand-written code gave, pinned.

The simulator used its own quat_mul / quat_inv / quat_from_matrix (grasp.py), a shortest-arc
quaternion and quaternion-to-matrix (cable.py) and ltodo.topology.curves.random_rotation. They now
call ``scipy.spatial.transform.Rotation``; the values below were printed by the old code (commit
6b91b91). Quaternions are (x, y, z, w) in pybullet and in SciPy; q and -q are the same rotation, so
quaternions are compared up to sign.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ltodo.topology import curves
from services.simulator.world import cable, grasp


def _same_rotation(q, expected) -> None:
    q, expected = np.asarray(q, float), np.asarray(expected, float)
    sign = 1.0 if float(q @ expected) >= 0 else -1.0
    np.testing.assert_allclose(sign * q, expected, atol=1e-12)


@pytest.mark.parametrize(
    ("axis", "old"),
    [
        ([1.0, 0.0, 0.0], [0.7071067811865475, 0.7071067811865476, 0.0, 0.0]),
        ([0.6, 0.8, 0.0], [0.31622776601683794, 0.9486832980505138, 0.0, 0.0]),
        ([0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 0.0]),
        ([-1.0, 0.0, 0.0], [-0.7071067811865475, 0.7071067811865476, 0.0, 0.0]),
        ([0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]),  # no horizontal direction: along y
    ],
)
def test_grasp_orientation_pins_the_old_quaternions(axis, old):
    _same_rotation(grasp.grasp_orientation(np.array(axis)), old)


def test_pinch_frame_product_pins_the_old_numbers():
    # create_pinch's parent frame: q_capsule^-1 * q_gripper (old: quat_mul(quat_inv(a), b))
    a = np.array([0.1, -0.2, 0.3, 0.9]) / np.linalg.norm([0.1, -0.2, 0.3, 0.9])
    b = np.array([-0.5, 0.5, 0.5, 0.5])
    q = (Rotation.from_quat(a).inv() * Rotation.from_quat(b)).as_quat()
    _same_rotation(q, [-0.2564945880212886, 0.7694837640638656, 0.359092423229804, 0.46169025843831935])
    q = (Rotation.from_quat(a) * Rotation.from_quat(b)).as_quat()  # old quat_mul(a, b)
    _same_rotation(q, [-0.6668859288553501, 0.15389675281277315, 0.5642880936468349, 0.4616902584383194])


def test_matrix_to_quaternion_pins_the_old_numbers():
    # trace < 0 branch of the old quat_from_matrix (a half turn about (1, 0, 1) / sqrt 2)
    m = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
    _same_rotation(Rotation.from_matrix(m).as_quat(), [0.7071067811865475, 0.0, 0.7071067811865476, 0.0])


def test_capsule_quaternions_pin_the_old_numbers():
    axes = np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 0.6, 0.8], [0, 0, -1.0], [0.48, -0.6, 0.64]])
    old = [
        [0.0, 0.0, 0.0, 1.0],
        [0.0, 0.7071067811865475, 0.0, 0.7071067811865475],
        [-0.31622776601683794, 0.0, 0.0, 0.9486832980505139],
        [1.0, 0.0, 0.0, 0.0],  # straight down: the half turn about x
        [0.3312945782245396, 0.2650356625796317, 0.0, 0.9055385138137416],
    ]
    q = cable._quat_z_to(axes)
    for got, want in zip(q, old, strict=True):
        _same_rotation(got, want)
    np.testing.assert_allclose(cable._z_axes(q), axes, atol=1e-12)  # +z lands on each axis
    np.testing.assert_allclose(
        cable._rotation(q[4]),
        [
            [0.8595121951219512, 0.17560975609756094, 0.4799999999999999],
            [0.17560975609756094, 0.7804878048780488, -0.6],
            [-0.4799999999999999, 0.6, 0.64],
        ],
        atol=1e-12,
    )


def test_random_rotation_pins_the_old_matrix():
    # The same draws from the generator give the same view as before (seeded topology tests rely on it).
    np.testing.assert_allclose(
        curves.random_rotation(np.random.default_rng(7)),
        [
            [-0.8135870310884095, -0.16876697255563752, -0.5564115849073885],
            [-0.17334347679545967, -0.8430314404705326, 0.5091660136248695],
            [-0.5550028665666595, 0.5107011840132971, 0.6566247929755678],
        ],
        atol=1e-12,
    )
