"""Every scenario settles into a healthy scene with the intended knot types; seeds reproduce."""

from __future__ import annotations

import numpy as np
import pytest

from services.simulator.world import SCENARIOS, ScenarioError, invariant
from services.simulator.world.layout import Workspace

INTENDED = {
    "loops": {"0_1"},
    "overhand": {"3_1"},
    "figure8": {"4_1"},
    "two_knots": {"3_1#3_1", "3_1#4_1"},
    "knot_distractors": {"3_1", "4_1"},
    "multi2": {"0_1"},
    "multi3": {"0_1"},
    "multi4": {"0_1"},
    "tie_b1": {"0_1"},  # the knot-tying tiers: the cable of interest is still to be knotted
    "tie_b2": {"0_1"},
    "tie_b3": {"0_1"},
    "unseen": {"0_1", "3_1", "4_1"},
}
CABLES = {"multi2": 2, "multi3": 3, "multi4": 4}

MAX_SPEED = 0.02  # m/s after settling
MAX_GAP = 0.0015  # m, stretched joint
MAX_PENETRATION = 0.001  # m


def check_scene(world, name: str, seed: int) -> None:
    info = world.load(name, seed)
    checks = world.checks()
    assert checks.max_speed < MAX_SPEED, checks
    assert checks.max_joint_gap < MAX_GAP, checks
    assert checks.max_penetration < MAX_PENETRATION, checks
    lines = world.centrelines()
    # independent check of the knot type of every cable, on its whole 3D axis (centres and ends)
    types = [invariant.knot_type(c.axis_points(world.client)) for c in world.cables]
    assert types == info.knot_types
    truth = world.ground_truth()
    assert [c.knot_type for c in truth.cables] == types
    assert types[0] in INTENDED[name]
    assert all(t == "0_1" for t in types[1:])  # distractors and multi-cable cables are unknotted
    if name in CABLES:
        assert len(lines) == CABLES[name]
        assert all(c.adapter is not None for c in world.cables)
    ws = Workspace()
    for c in lines:
        assert ws.contains(c[:, :2], margin=-0.021)
        assert np.all(c[:, 2] > 0) and np.all(c[:, 2] < 0.06)


def test_registry_has_every_tier():
    assert set(SCENARIOS) == set(INTENDED) | {"unseen"}


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_scenario_settles_with_intended_knot(world, name):
    check_scene(world, name, 0)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(1, 9))
@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_scenario_many_seeds(world, name, seed):
    check_scene(world, name, seed)


def test_same_seed_same_scene_different_seed_differs(world):
    world.load("knot_distractors", 5)
    a = world.centrelines()
    ta = world.ground_truth().to_json()
    world.load("knot_distractors", 5)
    b = world.centrelines()
    tb = world.ground_truth().to_json()
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x, y)  # bit-identical
    assert ta == tb
    world.load("knot_distractors", 6)
    c = world.centrelines()
    assert len(c) != len(a) or any(
        x.shape != y.shape or not np.allclose(x, y) for x, y in zip(a, c, strict=False)
    )


def test_same_seed_same_scene_in_two_worlds():
    from services.simulator.world import World

    with World() as w1, World() as w2:
        w1.load("overhand", 11)
        w2.load("overhand", 11)
        w1.step(50)
        w2.step(50)
        assert np.array_equal(w1.centrelines()[0], w2.centrelines()[0])


def test_unknown_scenario_and_bad_seed(world):
    with pytest.raises(ScenarioError, match="unknown scenario 'nope'"):
        world.load("nope", 0)
    with pytest.raises(ScenarioError, match="seed"):
        world.load("overhand", -1)
