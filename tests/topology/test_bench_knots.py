"""The scoring and failure-mode rules of ``ltodo bench knots`` on hand-made cases (no simulator)."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.knots import (
    detection_outcome,
    match_found,
    no_cancellation,
    trace_faults,
    true_knot_crossings,
)
from ltodo.topology.crossing import Crossing
from ltodo.topology.knots import analyze_knots


def _line(*corners: tuple[float, float], step: float = 5.0) -> np.ndarray:
    """A polyline through ``corners`` sampled every ``step`` px (like a centreline)."""
    pts = []
    for a, b in zip(corners[:-1], corners[1:], strict=True):
        a, b = np.asarray(a, float), np.asarray(b, float)
        n = max(int(np.linalg.norm(b - a) / step), 1)
        pts += [a + (b - a) * t for t in np.arange(n) / n]
    return np.array([*pts, np.asarray(corners[-1], float)])


def test_true_knot_crossings_drop_curls_and_bigons():
    # overhand 0 1 2 0 1 2 (alternating), a curl 3 before it, a bigon 4 5 (over-over / under-under)
    order = [(3, True), (3, False), (0, True), (1, False), (2, True), (0, False), (1, True), (2, False)]
    order += [(4, True), (5, True), (5, False), (4, False)]
    visits = [(float(k), cid, over) for k, (cid, over) in enumerate(order)]
    core, trivial = true_knot_crossings(visits)
    assert core == {0, 1, 2}
    assert trivial == {3, 4, 5}
    # order along the cable is by the parameter, not by list order
    core2, _ = true_knot_crossings(list(reversed(visits)))
    assert core2 == core
    assert true_knot_crossings([]) == (frozenset(), frozenset())


def test_a_fake_knot_has_no_knot_crossings():
    # the trefoil 0 1 2 0 1 2 with crossing 2 flipped: R2 takes 1 and 2, then R1 takes 0
    order = [(0, True), (1, False), (2, False), (0, False), (1, True), (2, True)]
    core, trivial = true_knot_crossings([(float(k), c, o) for k, (c, o) in enumerate(order)])
    assert core == frozenset()
    assert trivial == {0, 1, 2}


@pytest.mark.parametrize(
    "knotted, first, correct, modes",
    [
        (False, None, True, set()),
        (False, frozenset({0}), False, {"B"}),
        (True, None, False, {"A"}),
        (True, frozenset({0, 1, 2}), True, set()),
        (True, frozenset({1}), True, set()),  # overlaps the true knot, holds no trivial loop
        (True, frozenset({0, 1, 2, 3}), False, {"E"}),  # holds a curl too: not isolated
        (True, frozenset({3}), False, {"B", "E"}),  # only the curl: a knot in the wrong place
        (True, frozenset(), False, {"B"}),  # only spurious crossings
    ],
)
def test_detection_outcome(knotted, first, correct, modes):
    assert detection_outcome(knotted, first, frozenset({0, 1, 2}), frozenset({3})) == (correct, modes)


def test_match_found_takes_nearest_unused_within_tolerance():
    true_xy = {10: (0.0, 0.0), 11: (5.0, 0.0), 12: (100.0, 100.0)}
    found = [(0, (4.0, 0.0)), (1, (1.0, 0.0)), (2, (50.0, 50.0))]
    # found 0 takes 11 (nearest), found 1 then takes 10, found 2 matches nothing
    assert match_found(found, true_xy) == {0: 11, 1: 10}


STRAIGHT = _line((0, 0), (300, 0))
HAIRPIN = _line((0, 0), (300, 0), (300, 40), (0, 40))  # two parallel legs 40 px apart


def test_a_faithful_trace_has_no_fault():
    path = STRAIGHT + np.array([0.0, 3.0])
    f = trace_faults(path[::3], STRAIGHT)
    assert f.modes() == set()


def test_a_trace_that_stops_halfway_skipped_part_of_the_cable():
    assert trace_faults(_line((0, 0), (150, 0)), STRAIGHT).modes() == {"F"}


def test_a_trace_that_turns_back_retraces():
    f = trace_faults(_line((0, 0), (200, 0), (200, 2), (60, 2)), STRAIGHT)
    assert "C" in f.modes()
    # the tracer's own RETRACE stop counts too, even when it dropped the retraced points
    assert trace_faults(_line((0, 0), (300, 0)), STRAIGHT, retrace_stop=True).modes() == {"C"}


def test_a_shortcut_to_the_parallel_leg_is_a_jump():
    path = _line((0, 0), (150, 0), (150, 40), (0, 40))
    f = trace_faults(path, HAIRPIN)
    assert [k for k, _ in f.errors] == ["jump"]
    assert f.modes() == {"F", "H"}
    # the same error between two close crossings is G instead
    g = trace_faults(path, HAIRPIN, crossings_xy=np.array([[150.0, 10.0], [160.0, 30.0]]))
    assert g.modes() == {"F", "G"}


def test_running_onto_another_cable_is_an_error():
    other = _line((100, 60), (300, 60))
    path = _line((0, 0), (100, 0), (100, 60), (300, 60))
    f = trace_faults(path, STRAIGHT, [other])
    assert "off" in [k for k, _ in f.errors]
    assert {"F", "H"} <= f.modes()


def test_crossing_flicker_is_not_a_fault():
    # a loop: the trace passes its own earlier strand at a crossing; nearest-point flips briefly
    own = _line((0, 0), (200, 0), (200, 80), (100, 80), (100, -60), step=4.0)
    f = trace_faults(own.copy(), own, crossings_xy=np.array([[100.0, 0.0]]))
    assert f.modes() == set()


def test_no_cancellation_keeps_every_visit():
    curl = [Crossing(0, True), Crossing(0, False)]
    assert len(analyze_knots(curl).cancellation) == 0
    with no_cancellation():
        assert len(analyze_knots(curl).cancellation) == 2
    assert len(analyze_knots(curl).cancellation) == 0  # restored
