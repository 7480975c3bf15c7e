"""Crossings from polylines: correctness against brute force, degenerate geometry, signs, heights,
closing above, several cables, crossing sequences and input validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ltodo.topology.curves import coil, figure_eight, random_walk, torus_knot
from ltodo.topology.diagram import (
    close_above,
    crossings_from_polyline,
    crossings_from_polylines,
    diagram_from_sequence,
)
from ltodo.topology.invariants import identify


def _flat(xy, z=None):
    pts = np.array(xy, dtype=float)
    return np.column_stack([pts, np.zeros(len(pts)) if z is None else np.asarray(z, dtype=float)])


def _brute_force_pairs(points: np.ndarray, closed: bool) -> set[tuple[int, int]]:
    """Every pair of non-adjacent segments that properly cross, by the O(N^2) textbook test."""
    pts = points[:, :2]
    segs = [(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts) if closed else len(pts) - 1)]
    m = len(segs)

    def orient(a, b, c):
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    out = set()
    for i in range(m):
        for j in range(i + 2, m):
            if closed and i == 0 and j == m - 1:
                continue
            (a, b), (c, d) = segs[i], segs[j]
            if orient(a, b, c) * orient(a, b, d) < 0 and orient(c, d, a) * orient(c, d, b) < 0:
                out.add((i, j))
    return out


def _pairs(diagram) -> set[tuple[int, int]]:
    seg: dict[int, list[int]] = {}
    for v in diagram.visits:
        seg.setdefault(v.crossing, []).append(v.segment)
    return {tuple(sorted(s)) for s in seg.values()}


@pytest.mark.parametrize("seed", range(5))
def test_crossings_match_brute_force_on_random_walks(seed):
    rng = np.random.default_rng(seed)
    walk = random_walk(rng, 60, n=250)
    for closed in (False, True):
        d = crossings_from_polyline(walk, closed=closed)
        assert _pairs(d) == _brute_force_pairs(walk, closed)


def test_every_crossing_is_visited_twice_once_over():
    d = crossings_from_polyline(figure_eight(), closed=True)
    assert len(d.visits) == 2 * d.n_crossings
    for c in range(d.n_crossings):
        visits = [v for v in d.visits if v.crossing == c]
        assert len(visits) == 2
        assert sorted(v.over for v in visits) == [False, True]
        a, b = visits
        assert a.xy == pytest.approx(b.xy, abs=1e-6)
    positions = [v.position for v in d.visits]
    assert positions == sorted(positions)
    assert [v.crossing for v in d.visits][:1] == [0]  # numbered by first visit


def test_sign_and_over_from_geometry():
    # east-bound strand high, then a north-bound strand low: under passes right to left -> +1
    pts = _flat([(0, 0), (2, 0), (2, -1), (1, -1), (1, 1)], z=[1, 1, 0, 0, 0])
    d = crossings_from_polyline(pts)
    assert d.n_crossings == 1
    first, second = d.visits
    assert first.over and not second.over
    assert d.signs == (1,)
    assert first.heading == pytest.approx((1.0, 0.0), abs=1e-6)
    assert second.heading == pytest.approx((0.0, 1.0), abs=1e-6)
    assert first.xy == pytest.approx((1.0, 0.0))
    assert first.z == pytest.approx(1.0) and second.z == pytest.approx(0.0)
    assert first.segment == 0 and second.segment == 3
    # the same drawing with the heights swapped flips over/under and the sign
    d2 = crossings_from_polyline(pts * np.array([1, 1, -1]))
    assert not d2.visits[0].over and d2.signs == (-1,)


def test_equal_heights_put_the_later_strand_on_top():
    d = crossings_from_polyline(_flat([(0, 0), (2, 0), (2, -1), (1, -1), (1, 1)]))
    assert [v.over for v in d.visits] == [False, True]


@pytest.mark.parametrize(
    ("xy", "expected"),
    [
        ([(0, 0), (2, 0), (2, 2), (1, 2), (1, 0), (1, -1)], 1),  # passes through a vertex on a segment
        ([(0, 0), (1, 1), (2, 2), (2, 0), (1, 1), (0, 2)], 1),  # both strands have a vertex there
        ([(0, 0), (0, 0), (2, 0), (2, 0), (2, 2), (1, 2), (1, -1), (1, -1)], 1),  # duplicated points
        ([(0, 0), (4, 0), (4, 1), (3, 1), (3, 0), (1, 0), (1, -1)], {1, 3}),  # collinear overlap, crosses
        ([(0, 0), (4, 0), (4, 1), (3, 1), (3, 0), (1, 0), (1, 1)], {0, 2}),  # collinear overlap, bounces
        ([(0, 0), (2, 0), (2, 2), (1, 2), (1, 0), (0.5, 2)], {0, 2}),  # touches a segment at a vertex
    ],
)
def test_degenerate_geometry_gives_consistent_crossings(xy, expected):
    d = crossings_from_polyline(_flat(xy))
    allowed = {expected} if isinstance(expected, int) else expected
    assert d.n_crossings in allowed
    # and the knot type of the closed-above cable is the unknot however the tie was resolved
    assert identify(close_above(_flat(xy))).name == "0_1"
    # headings are those of the perturbed segments, so even exactly parallel strands (collinear
    # overlaps) give a crossing sequence with well-defined signs
    seq = [{"id": v.crossing, "over": v.over, "heading": v.heading, "xy": v.xy} for v in d.visits]
    assert diagram_from_sequence(seq).n_crossings >= d.n_crossings


def test_pixel_grid_trace_of_a_trefoil():
    curve = torus_knot(2, 3, n=300)
    pixels = np.round(curve * 40.0)  # integer coordinates: many exact coincidences
    assert identify(crossings_from_polyline(pixels, closed=True)).name == "3_1"


def test_vertical_segments_are_handled():
    pts = _flat([(0, 0), (2, 0), (2, -1), (1, -1), (1, 0), (1, 0), (1, 1)], z=[1, 1, 0, 0, 0, 2, 2])
    d = crossings_from_polyline(pts)
    assert d.n_crossings in (1,)
    assert all(np.isfinite(v.heading).all() for v in d.visits)


def test_cable_seen_end_on_has_no_crossings():
    z = np.linspace(0.0, 1.0, 200)
    vertical = np.column_stack([np.zeros(200), np.zeros(200), z])
    assert crossings_from_polyline(vertical).n_crossings == 0
    assert identify(close_above(vertical)).name == "0_1"
    # a hanging piece with sub-micrometre jitter in plan on a 1 m drawing: merged, not a tangle
    rng = np.random.default_rng(0)
    hanging = vertical + np.column_stack([rng.normal(scale=1e-9, size=(200, 2)), np.zeros(200)])
    cable = np.vstack(
        [np.column_stack([np.linspace(-1, 0, 50)[:-1], np.zeros(49), np.ones(49)]), hanging[::-1]]
    )
    assert crossings_from_polyline(cable).n_crossings == 0


def test_close_above_adds_an_over_arc():
    # a U shape with the tails crossing nothing; closing the ends crosses the middle strand
    pts = _flat([(0, 0), (0, 2), (2, 2), (2, 0), (1, 0), (1, 3)], z=[0, 0, 0, 0, 0, 0])
    open_d = crossings_from_polyline(pts)
    closed_d = close_above(pts)
    assert not open_d.closed and closed_d.closed
    arc = [v for v in closed_d.visits if v.closure]
    assert arc and all(v.over and v.z == math.inf and v.segment == -1 for v in arc)
    assert closed_d.n_crossings == open_d.n_crossings + len(arc)
    assert arc[0].position > max(v.position for v in closed_d.visits if not v.closure)


def test_open_diagram_has_no_gauss_code():
    with pytest.raises(ValueError, match="close it first"):
        crossings_from_polyline(coil()).gauss_code()


def test_two_thousand_points_close_with_many_crossings():
    """The 2000-point walk whose time ``ltodo bench knots`` reports (the speed target lives there)."""
    walk = random_walk(np.random.default_rng(3), 800, n=2000)
    assert close_above(walk).n_crossings > 20


def test_several_cables():
    a = _flat([(0, 0), (4, 0)], z=[1, 1])
    b = _flat([(1, -1), (1, 1), (3, 1), (3, -1)], z=[0, 0, 0, 0])
    link = crossings_from_polylines([a, b])
    assert link.n_crossings == 2
    assert link.between(0, 1) == [0, 1]
    assert link.between(0, 0) == []
    assert all(v.over for v in link.cables[0]) and not any(v.over for v in link.cables[1])
    assert [v.cable for v in link.cables[1]] == [1, 1]
    assert link.signs == (1, -1)
    loop = _flat([(0, 0), (2, 0), (2, -1), (1, -1), (1, 1)])
    link2 = crossings_from_polylines([loop, a + np.array([0, 0.5, 0])])
    assert link2.cable_diagram(0).n_crossings == 1


@pytest.mark.parametrize(
    ("points", "message"),
    [
        (np.zeros((5, 2)), "shape \\(N, 3\\)"),
        (np.zeros((1, 3)), "at least 2 points"),
        (np.array([[0, 0, 0], [1, np.nan, 0]]), "NaN"),
        (np.array([["a", "b", "c"], ["d", "e", "f"]]), "numeric"),
    ],
)
def test_polyline_validation(points, message):
    with pytest.raises(ValueError, match=message):
        crossings_from_polyline(points)


def test_closed_polyline_needs_three_points():
    with pytest.raises(ValueError, match="at least 3"):
        crossings_from_polyline(np.zeros((2, 3)), closed=True)


def test_several_cables_validation():
    with pytest.raises(ValueError, match="non-empty sequence"):
        crossings_from_polylines([])
    with pytest.raises(ValueError, match=r"polylines\[1\]"):
        crossings_from_polylines([np.zeros((3, 3)), np.zeros((3, 2))])


# crossing sequences ------------------------------------------------------------------------------


def _trefoil_sequence():
    d = close_above(crossings_free_overhand())
    return [{"id": f"c{v.crossing}", "over": v.over, "heading": v.heading, "xy": v.xy} for v in d.visits]


def crossings_free_overhand():
    from ltodo.topology.curves import open_at_outermost

    return open_at_outermost(torus_knot(2, 3))


def test_sequence_round_trip_keeps_signs_and_labels():
    seq = _trefoil_sequence()
    d = diagram_from_sequence(seq, closure="none")
    assert d.n_crossings == 3 and d.closed
    assert d.labels == ("c0", "c1", "c2")
    assert identify(d).name == "3_1"
    d2 = diagram_from_sequence(seq)  # "above" on an already closed sequence adds nothing
    assert d2.n_crossings == 3
    assert d.sequence()[0]["id"] == 0


def test_sequence_of_an_open_cable_is_closed_above():
    walk = random_walk(np.random.default_rng(8), 300, n=600)
    open_d = crossings_from_polyline(walk)
    seq = [{"id": v.crossing, "over": v.over, "heading": v.heading, "xy": v.xy} for v in open_d.visits]
    d = diagram_from_sequence(seq)
    assert d.closed
    added = [v for v in d.visits if math.isnan(v.xy[0])]
    assert len(added) == 2 * (d.n_crossings - open_d.n_crossings) > 0
    assert all(v.closure == v.over for v in added)
    assert d.labels[open_d.n_crossings :] == (None,) * (d.n_crossings - open_d.n_crossings)
    assert identify(d).alexander == identify(close_above(walk)).alexander


def _visit(cid, over, heading=(1.0, 0.0), xy=(0.0, 0.0)):
    return {"id": cid, "over": over, "heading": list(heading), "xy": list(xy)}


@pytest.mark.parametrize(
    ("seq", "message"),
    [
        ([_visit(0, True, (1, 0)), _visit(0, False, (0, 1)), _visit(0, True)], "occurs 3 times"),
        ([_visit(0, True, (1, 0))], "occurs 1 times"),
        ([_visit(0, True, (1, 0)), _visit(0, True, (0, 1))], "both visits \\(0, 1\\) are over"),
        ([_visit(0, False, (1, 0)), _visit(0, False, (0, 1))], "are under"),
        ([_visit(0, True, (1, 0)), {"id": 0, "over": False, "xy": [0, 0]}], "missing field 'heading'"),
        ([_visit(0, True, (math.nan, 0)), _visit(0, False, (0, 1))], "NaN"),
        ([_visit(0, True, (1, 0), (0, math.inf)), _visit(0, False, (0, 1))], "NaN or infinite"),
        ([_visit(0, True, (1, 0)), _visit(0, False, (2, 0))], "parallel"),
        ([_visit(0, True, (0, 0)), _visit(0, False, (0, 1))], "zero vector"),
        ([_visit(0, "yes", (1, 0)), _visit(0, False, (0, 1))], "'over' must be true or false"),
        ([_visit(1.5, True, (1, 0)), _visit(1.5, False, (0, 1))], "'id' must be an int or a str"),
        ([_visit(0, True, (1, 0, 0)), _visit(0, False, (0, 1))], "two numbers"),
        ([_visit(0, True, "ab"), _visit(0, False, (0, 1))], "two numbers"),
        (["not a mapping"], "expected a mapping"),
        ({"id": 0}, "sequence of"),
    ],
)
def test_sequence_validation(seq, message):
    with pytest.raises(ValueError, match=message):
        diagram_from_sequence(seq)


def test_sequence_rejects_non_planar_closed_codes():
    seq = [
        _visit(0, True, (1, 0)),
        _visit(1, True, (1, 0)),
        _visit(0, False, (0, 1)),
        _visit(1, False, (0, 1)),
    ]
    with pytest.raises(ValueError, match="not a planar closed diagram"):
        diagram_from_sequence(seq, closure="none")
    with pytest.raises(ValueError, match="closure must be"):
        diagram_from_sequence(seq, closure="below")
