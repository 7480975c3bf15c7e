"""``ltodo.viz.overlay``: the pixels under each mark take the mark's colour, the input image is never
modified, and bad input (wrong shape, NaN points, out-of-range numbers) raises a clear ValueError."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from ltodo.viz import overlay as ov

GREY = (60, 60, 60)
STYLE = ov.Style()


@pytest.fixture
def canvas():
    return np.full((200, 300, 3), GREY, np.uint8)


def _close(pixel, colour, tol=40) -> bool:
    return float(np.abs(np.asarray(pixel, int) - np.asarray(colour, int)).max()) <= tol


def test_trace_is_coloured_from_start_to_end(canvas):
    pts = np.array([[20.0, 100.0], [150.0, 100.0], [280.0, 100.0]])
    out = ov.draw_trace(canvas, pts)
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(-1, 1), STYLE.colormap)[:, 0, ::-1]
    start, end = lut[0], lut[255]
    assert _close(out[100, 22], start, 50) and not _close(out[100, 22], end, 50)
    assert _close(out[100, 278], end, 50) and not _close(out[100, 278], start, 50)
    assert _close(out[100, 150], lut[128], 60)
    # the colour moves steadily along the colour map: each sample is nearest its own place in it
    for x in (40, 90, 150, 210, 260):
        nearest = int(np.abs(lut.astype(int) - out[100, x].astype(int)).sum(axis=1).argmin())
        assert abs(nearest - 255 * (x - 20) / 260) < 30, (x, nearest)
    assert np.array_equal(out[:90], canvas[:90]) and np.array_equal(
        out[111:], canvas[111:]
    )  # only near the line


def test_trace_colour_follows_arc_length_not_point_count(canvas):
    dense = np.column_stack([np.r_[np.linspace(20, 60, 40), [280.0]], np.full(41, 100.0)])
    out = ov.draw_trace(canvas, dense)  # 40 points in the first 40 px, then one long segment
    lut = ov.trace_colours(256)
    nearest = int(np.abs(lut.astype(int) - out[100, 50].astype(int)).sum(axis=1).argmin())
    assert nearest < 60  # 30 px of 260 along: early in the colour map, not at 40/41 of it


def test_endpoints_are_boxed(canvas):
    out = ov.draw_endpoints(canvas, np.array([[100.0, 50.0]]))
    r = STYLE.endpoint_size // 2
    assert _close(out[50, 100 + r], STYLE.endpoint_colour) and _close(out[50 - r, 100], STYLE.endpoint_colour)
    assert np.array_equal(out[50, 100], canvas[50, 100])  # the box is hollow: the endpoint stays visible
    assert np.array_equal(ov.draw_endpoints(canvas, np.zeros((0, 2))), canvas)


@pytest.mark.parametrize(("over", "colour", "letter"), [(True, "over", "O"), (False, "under", "U")])
def test_crossings_are_ringed_in_the_over_or_under_colour(canvas, over, colour, letter):
    out = ov.draw_crossings(canvas, [ov.CrossingMark((100.0, 100.0), over, 0.87)])
    want = getattr(STYLE, f"{colour}_colour")
    r = STYLE.crossing_radius
    for dx, dy in ((r, 0), (-r, 0), (0, r), (0, -r)):
        assert _close(out[100 + dy, 100 + dx], want), (dx, dy, out[100 + dy, 100 + dx])
    assert np.array_equal(out[100, 100], canvas[100, 100])  # the crossing itself stays visible
    # the label is the letter and the confidence, drawn to the right of the ring
    label = np.full_like(canvas, GREY)
    ov._text(label, f"{letter} 0.87", (100 + r + 2, 100 - r // 2), STYLE, want)
    region = (slice(70, 110), slice(100 + r + 5, 200))  # right of the ring and its outline
    assert np.array_equal(out[region], label[region])


def test_over_under_and_confidence_change_the_label(canvas):
    a = ov.draw_crossings(canvas, [ov.CrossingMark((100.0, 100.0), True, 0.9)])
    b = ov.draw_crossings(canvas, [ov.CrossingMark((100.0, 100.0), False, 0.9)])
    c = ov.draw_crossings(canvas, [ov.CrossingMark((100.0, 100.0), True, 0.6)])
    d = ov.draw_crossings(canvas, [ov.CrossingMark((100.0, 100.0), None, 0.5)])
    assert not np.array_equal(a, b) and not np.array_equal(a, c)
    assert _close(d[100, 100 + STYLE.crossing_radius], STYLE.unknown_colour)


def test_knot_crossings_are_highlighted_and_boxed(canvas):
    pts = np.array([[100.0, 100.0], [160.0, 120.0]])
    out = ov.draw_knots(canvas, [ov.KnotMark(pts, "3_1", 0.8)])
    pad = STYLE.crossing_radius + 6
    for x, y in pts.astype(int):
        assert _close(out[y, x + pad], STYLE.knot_colour) and _close(out[y - pad, x], STYLE.knot_colour)
    lo = pts.min(axis=0) - pad - 4
    assert _close(out[110, int(lo[0])], STYLE.knot_colour)  # the box's left edge
    assert not np.array_equal(out[: int(lo[1]) - 1], canvas[: int(lo[1]) - 1])  # label above the box


def test_cage_and_pinch_points_have_distinct_markers(canvas):
    cage = ov.draw_grasps(canvas, [ov.GraspMark("cage", (100.0, 100.0))])
    pinch = ov.draw_grasps(canvas, [ov.GraspMark("pinch", (100.0, 100.0))])
    h = STYLE.marker_size // 2
    assert _close(cage[100 + h, 100 + h], STYLE.cage_colour)  # a square has corners
    assert np.array_equal(pinch[100 + h, 100 + h], canvas[100 + h, 100 + h])  # a diamond does not
    assert _close(pinch[100, 100 + h], STYLE.pinch_colour)  # it has points on the axes
    pulled = ov.draw_grasps(canvas, [ov.GraspMark("cage", (100.0, 100.0), pull=(0.0, -3.0))])
    tip = 100 - STYLE.arrow_length + 3
    assert _close(pulled[tip, 100], STYLE.cage_colour) and np.array_equal(cage[tip, 100], canvas[tip, 100])


def test_planned_grasp_arrow_follows_the_angle_and_names_the_arm(canvas):
    angle = math.radians(30)
    out = ov.draw_planned(canvas, ov.PlannedMark("left", "pinch", (150.0, 110.0), angle))
    r = 0.75 * STYLE.arrow_length / 2
    d = np.array([math.cos(angle), math.sin(angle)])
    for sign in (1, -1):  # along the closing axis both ways (a parallel gripper is symmetric)
        x, y = np.rint(np.array([150.0, 110.0]) + sign * r * d).astype(int)
        assert _close(out[y, x], STYLE.grasp_colour), (sign, out[y, x])
    x, y = np.rint(np.array([150.0, 110.0]) + r * np.array([-d[1], d[0]])).astype(int)
    assert np.array_equal(out[y, x], canvas[y, x])  # nothing across it
    right = ov.draw_planned(canvas, ov.PlannedMark("right", "pinch", (150.0, 110.0), angle))
    assert not np.array_equal(out, right)  # the arm's name is written


def test_grasp_in_image_turns_a_base_yaw_into_an_image_angle():
    # an overhead camera whose image x is base x and image y is base -y (1 px per mm)
    def project(points):
        p = np.asarray(points)
        return np.column_stack([500 + 1000 * p[:, 0], 400 - 1000 * p[:, 1]])

    g = ov.grasp_in_image(project, (0.1, 0.2, 0.05), 0.0, "right", "cage")
    assert g.pixel == pytest.approx((600.0, 200.0)) and g.yaw == pytest.approx(0.0)
    assert g.arm == "right" and g.role == "cage"
    assert ov.grasp_in_image(project, (0, 0, 0), math.pi / 2, "left").yaw == pytest.approx(-math.pi / 2)
    with pytest.raises(ValueError, match="not finite"):
        ov.grasp_in_image(project, (0, math.nan, 0), 0.0, "left")


def test_draw_composes_everything_and_never_touches_the_input(canvas):
    before = canvas.copy()
    scene = ov.Scene(
        traces=[np.array([[20.0, 20.0], [280.0, 180.0]])],
        endpoints=np.array([[20.0, 20.0], [280.0, 180.0]]),
        crossings=[ov.CrossingMark((150.0, 100.0), True, 0.9, id=3)],
        knots=[ov.KnotMark(np.array([[150.0, 100.0]]), "3_1")],
        grasps=[ov.GraspMark("pinch", (100.0, 70.0))],
        planned=[ov.PlannedMark("right", "pinch", (200.0, 130.0), 1.0)],
    )
    out = ov.draw(canvas, scene)
    assert out is not canvas and np.array_equal(canvas, before)
    keywords = {
        k: getattr(scene, k) for k in ("traces", "endpoints", "crossings", "knots", "grasps", "planned")
    }
    assert np.array_equal(ov.draw_overlay(canvas, **keywords), out)
    assert _close(out[100, 150 + STYLE.crossing_radius], STYLE.over_colour)
    for fn, arg in [
        (ov.draw_trace, scene.traces[0]),
        (ov.draw_endpoints, scene.endpoints),
        (ov.draw_crossings, scene.crossings),
        (ov.draw_knots, scene.knots),
        (ov.draw_grasps, scene.grasps),
        (ov.draw_planned, scene.planned[0]),
    ]:
        drawn = fn(canvas, arg)
        assert np.array_equal(canvas, before) and not np.array_equal(drawn, canvas), fn.__name__


@pytest.mark.parametrize(
    ("image", "why"),
    [
        (np.zeros((10, 10), np.uint8), r"\(H, W, 3\)"),
        (np.zeros((10, 10, 4), np.uint8), r"\(H, W, 3\)"),
        (np.zeros((0, 10, 3), np.uint8), r"\(H, W, 3\)"),
        (np.zeros((10, 10, 3), np.float32), "uint8"),
    ],
)
def test_a_bad_image_is_refused(image, why):
    with pytest.raises(ValueError, match=why):
        ov.draw_trace(image, np.array([[1.0, 1.0], [5.0, 5.0]]))


def test_bad_marks_are_refused_by_name_and_change_nothing(canvas):
    before = canvas.copy()
    nan_trace = np.array([[1.0, 1.0], [np.nan, 5.0], [9.0, 9.0]])
    cases = [
        (lambda: ov.draw_trace(canvas, nan_trace), "trace point 1 is not finite"),
        (lambda: ov.draw_trace(canvas, np.zeros((4, 3))), r"\(N, 2\)"),
        (lambda: ov.draw_knots(canvas, [ov.KnotMark(np.zeros((0, 2)))]), "at least 1"),
        (lambda: ov.draw_trace(canvas, "abc"), "must be numbers"),
        (lambda: ov.draw_endpoints(canvas, np.array([[np.inf, 1.0]])), "endpoints point 0 is not finite"),
        (lambda: ov.draw_crossings(canvas, [ov.CrossingMark((1.0, 1.0), True, 1.5)]), "confidence"),
        (lambda: ov.draw_crossings(canvas, [ov.CrossingMark((np.nan, 1.0), True, 0.9)]), "not finite"),
        (lambda: ov.draw_crossings(canvas, [ov.CrossingMark((1.0, 1.0), "yes", 0.9)]), "over must be"),
        (lambda: ov.draw_knots(canvas, [ov.KnotMark(np.zeros((0, 2)))]), "knots\\[0\\].crossings"),
        (lambda: ov.draw_grasps(canvas, [ov.GraspMark("grab", (1.0, 1.0))]), "'cage' or 'pinch'"),
        (lambda: ov.draw_planned(canvas, ov.PlannedMark("left", "cage", (1.0, 1.0), math.nan)), "yaw"),
        (
            lambda: ov.draw(
                canvas,
                ov.Scene(
                    traces=[np.array([[1.0, 1.0], [50.0, 50.0]])],
                    crossings=[ov.CrossingMark((1, 1), True, 2)],
                ),
            ),
            "crossings\\[0\\].confidence",
        ),
        (lambda: ov.draw(canvas, ov.Scene(traces=[np.ones((3, 2)), nan_trace])), "traces\\[1\\] point 1"),
    ]
    for call, why in cases:
        with pytest.raises(ValueError, match=why):
            call()
        assert np.array_equal(canvas, before)


def test_an_empty_trace_draws_nothing_and_one_point_is_a_dot(canvas):
    assert np.array_equal(ov.draw_trace(canvas, np.zeros((0, 2))), canvas)
    assert np.array_equal(ov.draw(canvas, ov.Scene(traces=[np.zeros((0, 2))])), canvas)
    dot = ov.draw_trace(canvas, np.array([[50.0, 60.0]]))
    assert _close(dot[60, 50], ov.trace_colours(1)[0])


def test_far_off_image_points_are_clipped_not_an_error(canvas):
    out = ov.draw_trace(canvas, np.array([[-1e12, 100.0], [1e12, 100.0]]))
    assert not np.array_equal(out[100], canvas[100])  # the visible part of the line is drawn


def test_marks_from_topology_results():
    from ltodo.topology.crossing import Crossing
    from ltodo.topology.knots import PotentialKnot

    visits = [
        Crossing(0, False, 0.9, (10.0, 20.0)),
        Crossing(1, True, 0.7, (30.0, 40.0)),
        Crossing(0, True, 0.9, (10.0, 20.0)),
        Crossing(2, True, 0.8),  # no pixel (from a 3-D polyline): left out
        Crossing(1, False, 0.7, (30.0, 40.0)),
    ]
    marks = ov.crossing_marks(visits)
    assert marks == [
        ov.CrossingMark((10.0, 20.0), False, 0.9, 0),
        ov.CrossingMark((30.0, 40.0), True, 0.7, 1),
    ]
    knot = PotentialKnot(0, 2, 0, 4, (0, 1, 2), 0.63, True, "3_1")
    (mark,) = ov.knot_marks([knot], visits)
    assert mark.label == "3_1" and mark.confidence == pytest.approx(0.63)
    assert mark.crossings.tolist() == [[10.0, 20.0], [30.0, 40.0]]
    assert ov.knot_marks([PotentialKnot(0, 1, 0, 1, (2,), 0.8, None, None)], visits) == []


def test_both_visits_of_a_crossing_get_their_own_label_line(canvas):
    one = ov.draw_crossings(canvas, [ov.CrossingMark((100.0, 100.0), True, 0.9)])
    both = ov.draw_crossings(
        canvas, [ov.CrossingMark((100.0, 100.0), True, 0.9), ov.CrossingMark((100.0, 100.0), False, 0.9)]
    )
    r = STYLE.crossing_radius
    label_row = (slice(80, 98), slice(100 + r + 5, 200))
    assert np.array_equal(both[label_row], one[label_row])  # the first label is not overwritten
    below = (slice(100, 115), slice(100 + r + 5, 200))
    assert np.array_equal(one[below], canvas[below]) and not np.array_equal(both[below], canvas[below])
