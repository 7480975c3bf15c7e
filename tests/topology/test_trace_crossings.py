"""Crossings of 2-D traces: both visits, vertices, re-sampling, near-parallel strands, merging."""

from __future__ import annotations

import numpy as np
import pytest

from ltodo.topology import curves
from ltodo.topology.cable_state import analyze_traces
from ltodo.topology.trace_crossings import (
    CrossingParameters,
    crossings_from_trace,
    crossings_from_traces,
    self_crossings,
    with_probabilities,
)
from tests.topology.state_cases import to_pixels, trefoil, z_classifier


def test_every_crossing_is_visited_twice_with_its_own_heading():
    z = np.array([[0.0, 0], [100, 100], [100, 0], [0, 100]])
    a, b = crossings_from_trace(z)
    assert a.id == b.id == 0 and a.cable == b.cable == a.other_cable == 0
    assert a.index == pytest.approx(0.5) and b.index == pytest.approx(2.5)
    assert a.segment == 0 and b.segment == 2
    assert a.xy == b.xy and a.xy == pytest.approx((50, 50))
    assert a.heading == pytest.approx((2**-0.5, 2**-0.5)) and b.heading == pytest.approx(
        (-(2**-0.5), 2**-0.5)
    )
    assert a.arc < b.arc


def test_crossing_exactly_at_vertices_is_counted_once():
    # both strands have a vertex at the crossing point (50, 50)
    path = np.array([[0.0, 50], [50, 50], [100, 50], [100, 0], [50, 0], [50, 50], [50, 100]])
    visits = crossings_from_trace(path)
    assert len(visits) == 2 and visits[0].xy == pytest.approx((50, 50))
    # a vertex lying on the other strand's segment (T-shaped pass through)
    path = np.array([[0.0, 50], [100, 50], [100, 0], [50, 0], [50, 50], [50, 100]])
    assert len(crossings_from_trace(path)) == 2


def test_touching_at_a_vertex_without_passing_through_is_no_crossing():
    path = np.array([[0.0, 50], [100, 50], [100, 0], [50, 0], [50, 50], [20, 0]])  # comes down, goes back up
    assert crossings_from_trace(path) == ()


def test_resampling_along_the_same_segments_changes_nothing():
    px, _ = to_pixels(trefoil(120))
    dense = np.concatenate(
        [np.linspace(p, q, 5, endpoint=False) for p, q in zip(px[:-1], px[1:], strict=True)]
    )
    dense = np.vstack([dense, px[-1:]])
    a, b = crossings_from_trace(px), crossings_from_trace(dense)
    assert len(a) == len(b) == 6
    assert [v.id for v in a] == [v.id for v in b]
    for u, v in zip(a, b, strict=True):
        assert u.xy == pytest.approx(v.xy, abs=1e-4)
        assert v.index == pytest.approx(u.index * 5, abs=1e-4)


@pytest.mark.parametrize("n", [90, 150, 400, 1000])
def test_smooth_resampling_gives_the_same_crossings(n):
    px, _ = to_pixels(trefoil(2000))
    sub = curves.resample(np.column_stack([px, np.zeros(len(px))]), n, closed=False)[:, :2]
    visits = crossings_from_trace(sub)
    assert len(visits) == 6
    ref = np.array([v.xy for v in crossings_from_trace(px)])
    for v in visits:
        assert np.min(np.hypot(*(ref - v.xy).T)) < 3.0


def test_near_parallel_strands_cross_once():
    a = np.array([[0.0, 0.0], [1000.0, 0.0]])
    b = np.array([[0.0, -1e-3], [1000.0, 1e-3]])  # crossing angle ~2e-6 rad
    visits = crossings_from_traces([a, b])
    assert [len(v) for v in visits] == [1, 1]
    assert visits[0][0].xy == pytest.approx((500.0, 0.0), abs=1.0)  # ill-conditioned along x


def test_collinear_overlap_is_no_crossing():
    a = np.array([[0.0, 0.0], [100.0, 0.0]])
    b = np.array([[20.0, 10.0], [30.0, 0.0], [60.0, 0.0], [70.0, 10.0]])  # lies on a for 30 px, same side
    assert [len(v) for v in crossings_from_traces([a, b])] == [0, 0]
    c = np.array(
        [[20.0, 10.0], [30.0, 0.0], [60.0, 0.0], [70.0, -10.0]]
    )  # lies on a, leaves on the other side
    assert [len(v) for v in crossings_from_traces([a, c])] == [1, 1]


def _zigzag(k: int) -> np.ndarray:
    """A strand coming down onto y = 0 and jittering across it ``k`` times within 2 px."""
    pts = [[50.0, -50.0], [50.0, -1.0]]
    for i in range(k):
        pts.append([50.5 + 0.5 * i, 1.0 if i % 2 == 0 else -1.0])
    pts.append([pts[-1][0], 50.0 if k % 2 else -50.0])
    return np.array(pts)


@pytest.mark.parametrize(("k", "expected"), [(1, 1), (2, 0), (3, 1), (4, 0), (5, 1)])
def test_jitter_across_a_strand_is_merged_into_one_crossing_or_a_touch(k, expected):
    line = np.array([[0.0, 0.0], [100.0, 0.0]])
    visits = crossings_from_traces([line, _zigzag(k)])
    assert [len(v) for v in visits] == [expected, expected]
    raw = crossings_from_traces([line, _zigzag(k)], CrossingParameters(merge_distance=0.0))
    assert len(raw[0]) == k


def test_a_triple_point_is_three_crossings_not_merged():
    a = np.array([[0.0, 0.0], [100.0, 0.0]])
    b = np.array([[50.0, -50.0], [50.5, 50.0]])
    c = np.array([[0.0, -50.0], [100.0, 50.5]])
    visits = crossings_from_traces([a, b, c])
    assert [len(v) for v in visits] == [2, 2, 2]
    assert len({v.id for row in visits for v in row}) == 3


def test_a_loop_smaller_than_the_cable_is_noise():
    tiny = np.array([[0.0, 0.0], [10.0, 0.0], [12.0, 1.0], [11.0, 2.0], [11.0, -1.0], [11.0, -20.0]])
    assert crossings_from_trace(tiny) == ()
    assert len(crossings_from_trace(tiny, CrossingParameters(min_loop_radius=0.0))) == 2


def test_crossings_with_another_cable_have_one_visit_on_each():
    a = np.array([[0.0, 0.0], [100.0, 100.0], [100.0, 0.0], [0.0, 100.0]])
    b = np.array([[50.0, -10.0], [50.0, 110.0]])
    va, vb = crossings_from_traces([a, b])
    assert len(va) == 4 and len(vb) == 2
    assert len(self_crossings(va)) == 2 and self_crossings(vb) == ()
    shared = {v.id for v in va if v.other_cable == 1}
    assert shared == {v.id for v in vb} and all(v.other_cable == 0 for v in vb)
    firsts = list(dict.fromkeys(v.id for v in va))
    assert firsts == sorted(firsts)  # ids numbered by first visit


def test_probabilities_attach_per_visit():
    z = np.array([[0.0, 0], [100, 100], [100, 0], [0, 100]])
    v = with_probabilities(crossings_from_trace(z), [0.8, 0.3])
    assert [x.p_over for x in v] == [0.8, 0.3]
    with pytest.raises(ValueError, match="2 visits"):
        with_probabilities(v, [0.5])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        with_probabilities(v, [0.5, 1.5])


@pytest.mark.parametrize(
    ("trace", "match"),
    [
        (np.zeros((1, 2)), "at least 2"),
        (np.zeros((3, 3)), "shape"),
        (np.array([[0.0, 0.0], [np.nan, 1.0]]), "NaN"),
        (np.array([["a", "b"]]), "numeric"),
    ],
)
def test_bad_traces_are_refused(trace, match):
    with pytest.raises(ValueError, match=match):
        crossings_from_trace(trace)
    with pytest.raises(ValueError, match="non-empty"):
        crossings_from_traces([])


@pytest.mark.parametrize("seed", range(3))
def test_jittery_integer_traces_stay_valid_diagrams_of_the_knot(seed):
    px, z = to_pixels(trefoil(1500))  # a trace step of 0.3 px with 0.7 px noise: many tiny loops
    noisy = np.round(px + np.random.default_rng(seed).normal(0, 0.7, px.shape))
    raw = crossings_from_trace(noisy, CrossingParameters(merge_distance=0.0, min_loop_radius=0.0))
    clean = crossings_from_trace(noisy)
    assert len(clean) < len(raw)
    state = analyze_traces([noisy], z_classifier(z))
    assert state.analysis.verdict.knot_type == "3_1" and len(state.analysis.knots) == 1
