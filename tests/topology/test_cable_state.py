"""The whole cable-state pipeline from pixel traces and per-visit over probabilities."""

from __future__ import annotations

import numpy as np
import pytest

from ltodo.topology.cable_state import analyze_crossings, analyze_traces
from ltodo.topology.crossing import Crossing
from tests.topology.state_cases import figure_eight, from_polyline, series, to_pixels, trefoil, z_classifier


def test_trefoil_trace_with_a_noisy_classifier():
    px, z = to_pixels(trefoil(300))
    state = analyze_traces([px], z_classifier(z, p=0.8))
    a = state.analysis
    assert a.verdict.knot_type == "3_1" and len(a.knots) == 1
    post = 0.8 * 0.8 / (0.8 * 0.8 + 0.2 * 0.2)
    assert all(c.confidence == pytest.approx(post) for c in state.crossings)
    assert a.knots[0].confidence == pytest.approx(post**3)
    pinch, cage = state.grasps
    assert pinch.graspable and cage.graspable


def test_knots_in_series_from_traces():
    px, z = to_pixels(series(trefoil(), figure_eight()))
    state = analyze_traces([px], z_classifier(z))
    assert state.analysis.verdict.knot_type == "3_1#4_1"
    assert [k.knot_type for k in state.analysis.knots] == ["3_1", "4_1"]


def test_a_classifier_object_gets_the_image_and_the_trace():
    px, z = to_pixels(trefoil(200))
    seen = {}

    class Fake:
        def p_over(self, image, trace, visits):
            seen["image"], seen["n"] = image.shape, len(visits)
            return np.asarray(z_classifier(z)(visits))

    state = analyze_traces([px], Fake(), image=np.zeros((10, 10, 3), dtype=np.uint8))
    assert seen == {"image": (10, 10, 3), "n": 6}
    assert state.analysis.verdict.knotted


def test_crossings_with_another_cable_stay_out_of_the_knot_analysis():
    px, z = to_pixels(trefoil(300))
    other = np.array([[px[:, 0].min() - 20, 200.0], [px[:, 0].max() + 20, 210.0]])
    state = analyze_traces([px, other], z_classifier(z))
    assert len(state.visits[0]) > 6 and len(state.crossings) == 6
    assert state.analysis.verdict.knot_type == "3_1"
    pinch, cage = state.grasps
    xs = [v.xy for v in state.visits[0] if v.other_cable == 1]
    assert min(np.hypot(*(np.subtract(xs, pinch.pixel)).T)) >= 15


def test_labelled_crossings_without_a_trace_give_no_grasps():
    state = analyze_crossings(from_polyline(trefoil()))
    assert state.analysis.verdict.knot_type == "3_1" and state.grasps is None


def test_contradictory_labels_are_corrected_before_the_analysis():
    good = from_polyline(trefoil())
    bad = list(good)
    bad[0] = Crossing(bad[0].id, not bad[0].over, 0.6, bad[0].xy, bad[0].heading, bad[0].trace_index)
    state = analyze_crossings(bad)
    assert [c.over for c in state.crossings] == [c.over for c in good]
    assert state.analysis.verdict.knot_type == "3_1"


def test_wrong_cable_index():
    with pytest.raises(ValueError, match="cable 3"):
        analyze_traces([np.array([[0.0, 0.0], [1.0, 1.0]])], [], cable=3)
