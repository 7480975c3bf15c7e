"""Cage and pinch points (appendix 7.3.5): search ranges, graspability, stepping on, pull directions."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from ltodo.topology.correction import correct_crossings
from ltodo.topology.grasps import GraspParameters, cable_pixels, cage_pinch_points, rasterize_traces
from ltodo.topology.knots import analyze_knots
from ltodo.topology.trace_crossings import crossings_from_trace
from tests.topology.state_cases import to_pixels, trefoil, z_classifier


@pytest.fixture(scope="module")
def knot_scene():
    px, z = to_pixels(trefoil(300))
    visits = crossings_from_trace(px)
    crossings = correct_crossings(visits, z_classifier(z)(visits))
    (knot,) = analyze_knots(crossings).knots
    mask = rasterize_traces([px], (440, 600))
    return px, crossings, knot, mask


def test_pinch_and_cage_lie_in_their_search_ranges(knot_scene):
    px, crossings, knot, mask = knot_scene
    pinch, cage = cage_pinch_points(px, mask, crossings, knot)
    idx = [c.trace_index for c in crossings]
    i, j = knot.first, knot.last
    assert not crossings[i].over and crossings[j].over
    u1 = max(k for k in range(i, j) if not crossings[k].over)
    u2 = min(k for k in range(j + 1, len(crossings)) if not crossings[k].over)
    assert idx[u1] <= pinch.trace_index <= idx[u2]
    ck = min(k for k in range(i + 1, j + 1) if not crossings[k].over)
    assert idx[i] <= cage.trace_index <= idx[ck]
    assert pinch.kind == "pinch" and cage.kind == "cage" and pinch.graspable and cage.graspable
    params = GraspParameters()
    for g in (pinch, cage):
        assert g.pixel == pytest.approx(tuple(px[g.trace_index]))
        assert min(math.dist(g.pixel, c.xy) for c in crossings) >= params.min_crossing_distance
        assert params.min_cable_pixels <= g.cable_pixels <= params.max_cable_pixels
        assert math.hypot(*g.pull_direction) == pytest.approx(1.0)
    assert math.dist(pinch.pixel, cage.pixel) >= params.min_cage_pinch_distance
    away = np.subtract(cage.pixel, pinch.pixel)
    assert np.dot(away, cage.pull_direction) > 0
    assert pinch.pull_direction == pytest.approx(tuple(-np.array(cage.pull_direction)))


def test_pinch_steps_on_along_the_trace_when_nothing_is_graspable(knot_scene):
    px, crossings, knot, mask = knot_scene
    idx = [c.trace_index for c in crossings]
    u2 = min(k for k in range(knot.last + 1, len(crossings)) if not crossings[k].over)
    lo = max(k for k in range(knot.first, knot.last) if not crossings[k].over)
    cluttered = mask.copy()
    for p in px[math.ceil(idx[lo]) : math.floor(idx[u2]) + 1]:
        x, y = int(round(p[0])), int(round(p[1]))
        cluttered[max(y - 12, 0) : y + 12, max(x - 12, 0) : x + 12] = True  # a pile of cable
    pinch, _ = cage_pinch_points(px, cluttered, crossings, knot)
    assert pinch.graspable and pinch.trace_index > idx[u2]


def test_nothing_graspable_anywhere_is_reported(knot_scene):
    px, crossings, knot, mask = knot_scene
    pinch, cage = cage_pinch_points(px, np.ones_like(mask), crossings, knot)
    assert not pinch.graspable and not cage.graspable
    assert pinch.cable_pixels == 400


def test_cable_pixels_counts_the_window_and_clips_at_the_border():
    mask = np.zeros((50, 50), dtype=bool)
    mask[20:25, :] = True  # a horizontal strand 5 px wide
    assert cable_pixels(mask, (25, 22), 20) == 100
    assert cable_pixels(mask, (0, 22), 20) == 50
    assert cable_pixels(mask, (25, 45), 20) == 0
    assert cable_pixels(mask, (500, 500), 20) == 0


def test_rasterized_trace_is_a_strand_of_the_given_width():
    mask = rasterize_traces([np.array([[10.0, 20.0], [90.0, 20.0]])], (40, 100), width=5.0)
    assert mask[:, 50].sum() == 5 and mask[20, 10] and not mask[20, 95]


def test_bad_arguments_are_refused(knot_scene):
    px, crossings, knot, mask = knot_scene
    with pytest.raises(ValueError, match="do not fit"):
        cage_pinch_points(px, mask, crossings[:3], knot)
    with pytest.raises(ValueError, match="trace_index"):
        cage_pinch_points(px, mask, [replace(c, trace_index=math.nan) for c in crossings], knot)
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        cage_pinch_points(px, mask[None], crossings, knot)
