"""Potential knots (appendix 7.3.4) with input indices, confidences, and the exact verdict."""

from __future__ import annotations

import numpy as np
import pytest

from ltodo.topology import curves
from ltodo.topology.knots import analyze_knots, knot_verdict, potential_knots
from tests.topology.state_cases import (
    false_positive_walk,
    figure_eight,
    from_polyline,
    seq,
    series,
    trefoil,
    walk_then_knot,
)


def spans(text: str) -> list[tuple[int, int, int, int]]:
    return [(k.first, k.last, k.start, k.end) for k in analyze_knots(seq(text)).knots]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("", []),
        ("O0 U0", []),  # trivial loop
        ("U0 O1 U1 O0", []),  # R1 twist inside a loop
        ("O0 O1 U1 U0", []),  # R2 bigon
        ("O0 U1 U0 O1", []),  # clasp: 1 opens under, closes over, but nothing over in between
        ("U0 O1 U2 O0 U1 O2", [(0, 3, 0, 5)]),  # overhand: the tail threads loop 0
        ("U0 O1 U2 O0 U1 O2 U3 O4 U5 O3 U4 O5", [(0, 3, 0, 5), (6, 9, 6, 11)]),  # two knots in series
        ("O9 U9 U0 O1 U2 O0 U1 O2", [(2, 5, 2, 7)]),  # indices into the input, past the cancelled loop
        ("U9 U0 O1 U2 O0 U1 O2 O9", [(0, 7, 0, 7)]),  # overhand inside a loop: one knot region
        ("O9 U0 O1 U2 O0 U1 O2 U9", [(1, 4, 1, 6)]),  # the loop passes over: the region is the knot
        ("O7 O8 U0 O1 U2 O0 U1 O2 U8 U7", [(2, 5, 2, 7)]),  # R2 pair around the knot
    ],
)
def test_potential_knots_on_hand_made_sequences(text, expected):
    assert spans(text) == expected


def test_the_three_conditions():
    assert potential_knots(seq("U0 U1 O0 O1")) == [(1, 3)]  # (0, 2) has only an under in between
    assert potential_knots([]) == []
    assert potential_knots(seq("O0 O1 U0 U1")) == []  # first visits over
    # but U0 U1 O0 O1 is an R2 bigon: nothing is left after cancellation
    assert analyze_knots(seq("U0 U1 O0 O1")).knots == ()


def test_without_geometry_the_verdict_is_unknown_and_candidates_are_kept():
    a = analyze_knots(seq("U0 O1 U2 O0 U1 O2"))
    assert a.verdict.knotted is None and "heading" in a.verdict.reason
    assert a.knots == a.candidates and a.knots[0].knotted is None


def test_confidence_is_the_product_over_the_knots_crossings():
    a = analyze_knots(seq("O9 U9 U0 O1 U2 O0 U1 O2", confidence=0.9))
    (k,) = a.knots
    assert k.crossing_ids == (0, 1, 2)
    assert k.confidence == pytest.approx(0.9**3)


@pytest.mark.parametrize(("make", "name"), [(trefoil, "3_1"), (figure_eight, "4_1")])
def test_exact_verdict_on_known_knots(make, name):
    a = analyze_knots(from_polyline(make()))
    assert a.verdict.knotted and a.verdict.knot_type == name
    (k,) = a.knots
    assert k.knot_type == name and k.start <= k.first < k.last <= k.end


def test_two_knots_in_series_are_found_separately():
    a = analyze_knots(from_polyline(series(trefoil(), figure_eight())))
    assert a.verdict.knot_type == "3_1#4_1"
    assert [k.knot_type for k in a.knots] == ["3_1", "4_1"]
    assert a.knots[0].end < a.knots[1].start


@pytest.mark.parametrize("seed", range(4))
def test_any_view_of_a_trefoil_and_a_figure_eight(seed):
    rng = np.random.default_rng(seed)
    for closed, name in [(curves.torus_knot(2, 3, 400), "3_1"), (curves.figure_eight(400), "4_1")]:
        view = curves.open_at_outermost(curves.rotate(closed, curves.random_rotation(rng)))
        a = analyze_knots(from_polyline(view))
        assert a.verdict.knot_type == name
        assert a.knots and all(k.knotted for k in a.knots)


def test_kinks_are_cancelled_and_the_knot_stays():
    rng = np.random.default_rng(3)
    kinked = curves.add_kinks(trefoil(600), 3, rng, size=0.15, closed=False)
    crossings = from_polyline(kinked)
    a = analyze_knots(crossings)
    assert len(crossings) > 6 and len(a.cancellation) == 6
    assert a.verdict.knot_type == "3_1" and len(a.knots) == 1


@pytest.mark.parametrize("seed", [7, 28])
def test_false_potential_knots_of_an_unknot_are_rejected(seed):
    # a dropped cable whose crossing sequence meets the 7.3.4 conditions after R1/R2 cancellation
    a = analyze_knots(from_polyline(false_positive_walk(seed)))
    assert a.candidates, "the heuristic alone would report a knot here"
    assert a.verdict.knotted is False and a.verdict.knot_type == "0_1"
    assert a.knots == ()
    assert all(k.knotted is False for k in a.candidates)


def test_coil_is_an_unknot_with_many_crossings():
    a = analyze_knots(from_polyline(curves.coil(n=400)))
    assert len(a.crossings) > 20 and a.verdict.knotted is False and a.knots == ()


def test_knot_verdict_of_an_empty_sequence():
    assert knot_verdict([]).knot_type == "0_1"


def test_a_false_potential_knot_before_a_real_one_is_rejected_alone():
    a = analyze_knots(from_polyline(walk_then_knot(false_positive_walk(7), trefoil())))
    assert a.verdict.knot_type == "3_1"
    assert [k.knot_type for k in a.candidates] == ["0_1", "3_1"]
    (k,) = a.knots
    assert k.knot_type == "3_1" and k.first > a.candidates[0].end
