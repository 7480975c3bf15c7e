"""Ground truth agrees with the rendered images: crossings, visibility, endpoints, ids."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from services.simulator.world import CableParams, World
from services.simulator.world import truth as truth_mod
from services.simulator.world.cable import Cable

# the states of tests/topology/test_end_under_strand.py
FIXTURES = Path(__file__).parents[1] / "topology" / "fixtures"


def owner(truth, seg_value: int) -> tuple[int, int] | None:
    """(cable, capsule) of a segmentation value, or None."""
    uid = seg_value & ((1 << 24) - 1)
    for c in truth.cables:
        if c.body_ids[0] <= uid <= c.body_ids[-1]:
            return c.index, uid - c.segment_id_base
    return None


def check_crossings_against_segmentation(world, name: str, seed: int) -> int:
    world.load(name, seed)
    frame = world.capture()
    truth = world.ground_truth(frame)
    assert truth.crossings, "scene without crossings"
    for c in truth.cables:
        assert c.body_ids == list(range(c.segment_id_base, c.segment_id_base + len(c.body_ids)))
    for x in truth.crossings:
        u, v = np.rint(x.pixel).astype(int)
        assert 0 <= u < world.camera.width and 0 <= v < world.camera.height
        hit = owner(truth, int(frame.segmentation[v, u]))
        assert hit is not None, x
        cable, capsule = hit
        assert cable == x.over_cable, x  # the over strand is what the camera sees there
        assert x.over_segment - 1 <= capsule <= x.over_segment + 2, (x, capsule)
        # centres interpolated over 2 cm segments understate the true gap (2 radii at contact)
        assert x.height_gap > truth.cables[x.under_cable].radius
    return len(truth.crossings)


@pytest.mark.parametrize(("name", "seed"), [("knot_distractors", 0), ("multi3", 1), ("two_knots", 0)])
def test_crossings_agree_with_segmentation(world, name, seed):
    assert check_crossings_against_segmentation(world, name, seed) >= 2


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(2, 8))
@pytest.mark.parametrize("name", ["overhand", "figure8", "multi4", "unseen", "loops"])
def test_crossings_agree_with_segmentation_many(world, name, seed):
    check_crossings_against_segmentation(world, name, seed)


def test_visibility_endpoints_and_pixels(world):
    world.load("knot_distractors", 0)
    frame = world.capture()
    truth = world.ground_truth(frame)
    for c in truth.cables:
        assert np.array_equal(c.endpoint_a, c.pixels[0]) and np.array_equal(c.endpoint_b, c.pixels[-1])
        assert c.visible.mean() > 0.8
        # a visible point is seen as its own cable in the segmentation (within one capsule)
        for k in np.nonzero(c.visible)[0]:
            u, v = np.rint(c.pixels[k]).astype(int)
            hit = owner(truth, int(frame.segmentation[v, u]))
            assert hit is not None and hit[0] == c.index and abs(hit[1] - k) <= 1, (c.index, k, hit)
    # every under-crossing hides at least one centreline point near it... of some crossing
    hidden = sum(int((~c.visible).sum()) for c in truth.cables)
    assert hidden >= 1


def test_truth_json_round_numbers(world):
    world.load("multi2", 0)
    data = world.ground_truth().to_json()
    assert data["format"] == "ltodo-sim-truth/1"
    assert data["knot_type_source"] in ("ltodo.topology", "services.simulator.world.invariant")
    assert len(data["cables"]) == 2 and all(c["adapter_pixel"] is not None for c in data["cables"])
    assert data["camera"]["width"] == 1032


def test_knot_type_uses_ltodo_topology_when_available():
    pytest.importorskip("ltodo.topology.invariants")
    t = np.linspace(0, 2 * np.pi, 300, endpoint=False)
    curve = np.column_stack([np.sin(t) + 2 * np.sin(2 * t), np.cos(t) - 2 * np.cos(2 * t), -np.sin(3 * t)])
    assert truth_mod.knot_type(np.roll(curve, -150, axis=0)[4:-4]) == "3_1"
    assert truth_mod.KNOT_TYPE_SOURCE == "ltodo.topology"


@pytest.mark.parametrize("name", ["figure8_seed0_dilation2", "figure8_seed0_standing3"])
def test_knot_type_counts_an_end_capsule_that_runs_under_a_strand(name):
    """Regression (untangling-feasibility.md's "detection miss"): a figure8 state whose tail's last
    capsule runs under a strand, its centre short of it in plan and its end beyond. Closing the
    capsule centres above said 4_1; the whole axis, centres and both ends, is the unknot (and is
    what the knot detection finds). The chain is respawned on the state's joint points."""
    state = json.loads((FIXTURES / f"{name}.json").read_text())
    joints = np.asarray(state["joints_m"], dtype=float)
    with World(robot=False) as w:
        params = CableParams(length=(len(joints) - 1) * 0.02)
        w.cables.append(Cable.spawn(w.client, joints, params, np.random.default_rng(0)))
        cable = w.cables[0]
        axis = cable.axis_points(w.client)
        centres = cable.centres(w.client)
        assert np.array_equal(axis[1:-1], centres) and len(axis) == len(centres) + 2
        # the chain's two ends (to within the joint points' spacing error, under 0.1 mm)
        assert np.allclose(axis[[0, -1]], joints[[0, -1]], atol=2e-4)
        truth = w.ground_truth()
        assert truth_mod.knot_type(truth.cables[0].centreline) == "4_1"  # the centres alone
        assert truth.cables[0].knot_type == "0_1"
