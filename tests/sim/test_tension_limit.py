"""Pulls stop on rising tension: the world lets go of a cable stretched past its limit.

Pulling both ends of a knotted cable 1.2 m apart tightens the knot until the chain would tear
(joint gaps of 90+ mm without the limit, measured). With the stretch limit every grasp on the
cable lets go first, the chain stays intact and the knot is still there.
"""

from __future__ import annotations

import numpy as np

from services.simulator.world.world import PhysicsParams, World


def _pull_apart(params: PhysicsParams) -> tuple[World, float]:
    w = World(physics=params, robot=False)
    w.load("overhand", 0)
    c = w.centrelines()[0]
    a, b = c[5], c[-6]
    w.grasp("va", "pinch", point=a)
    w.grasp("vb", "pinch", point=b)
    d = (b - a)[:2] / np.linalg.norm((b - a)[:2])
    w.move_grasp("va", a - np.array([*d * 1.2, 0.0]) + [0, 0, 0.01], speed=0.1)
    w.move_grasp("vb", b + np.array([*d * 1.2, 0.0]) + [0, 0, 0.01], speed=0.1)
    worst = 0.0
    for _ in range(0, 4000, 10):
        w.step(10)
        worst = max(worst, w.checks().max_joint_gap)
        if not w.grasps:
            break
    return w, worst


def test_a_pull_on_a_tightening_knot_lets_go_before_the_chain_tears():
    params = PhysicsParams()
    w, worst = _pull_apart(params)
    try:
        assert w.slips == 1 and not w.grasps
        # checked every 5 steps: the gap can overshoot the limit by what 5 steps of pull add
        assert worst < 0.010, f"joint gap reached {worst * 1000:.1f} mm"
        w.step(250)
        assert w.ground_truth().cables[0].knot_type == "3_1"
    finally:
        w.close()


def test_without_the_limit_the_same_pull_tears_the_chain():
    w, worst = _pull_apart(PhysicsParams(stretch_limit=0.0))
    try:
        assert w.slips == 0
        assert worst > 0.010, f"joint gap only {worst * 1000:.1f} mm: the control pull no longer tears"
    finally:
        w.close()
