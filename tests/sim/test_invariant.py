"""The independent knot invariant on curves whose type is known."""

from __future__ import annotations

import numpy as np
import pytest

from services.simulator.world import invariant

T = np.linspace(0, 2 * np.pi, 400, endpoint=False)
TREFOIL = np.column_stack([np.sin(T) + 2 * np.sin(2 * T), np.cos(T) - 2 * np.cos(2 * T), -np.sin(3 * T)])
FIGURE8 = np.column_stack(
    [(2 + np.cos(2 * T)) * np.cos(3 * T), (2 + np.cos(2 * T)) * np.sin(3 * T), np.sin(4 * T)]
)
CINQUEFOIL = np.column_stack(
    [np.cos(2 * T) * (3 + np.cos(5 * T)), np.sin(2 * T) * (3 + np.cos(5 * T)), np.sin(5 * T)]
)


def cut(curve: np.ndarray, at: int, gap: int = 5) -> np.ndarray:
    """Open a closed curve at index ``at`` (an outer lobe keeps the knot)."""
    return np.roll(curve, -at, axis=0)[gap:-gap]


@pytest.mark.parametrize(
    ("curve", "at", "name"),
    [(TREFOIL, 200, "3_1"), (TREFOIL * [1, 1, -1], 200, "3_1"), (FIGURE8, 0, "4_1"), (CINQUEFOIL, 0, "5_1")],
)
def test_knots_cut_at_an_outer_lobe(curve, at, name):
    assert invariant.knot_type(cut(curve, at)) == name


def test_unknots():
    circle = np.column_stack([np.cos(T), np.sin(T), 0 * T])
    assert invariant.knot_type(cut(circle, 0)) == "0_1"
    # a curl (one crossing) and a straight line
    s = np.linspace(0, 4 * np.pi, 300)
    curl = np.column_stack([s - 1.5 * np.sin(s), -1.5 * np.cos(s), np.sin(s)])
    assert len(invariant.closed_diagram(curl)) >= 1
    assert invariant.knot_type(curl) == "0_1"
    assert invariant.knot_type(np.array([[0.0, 0, 0], [1, 0, 0]])) == "0_1"


def test_flipping_one_trefoil_crossing_unknots_it():
    open_trefoil = cut(TREFOIL, 200).copy()
    crossings = invariant.closed_diagram(open_trefoil)
    assert len(crossings) == 3
    # lift the under strand of one crossing above the over strand
    k = int(crossings[0].under)
    open_trefoil[k - 2 : k + 3, 2] = 5.0
    assert invariant.knot_type(open_trefoil) == "0_1"


def test_connected_sums():
    a = cut(TREFOIL, 200)
    rot = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    b = cut(FIGURE8, 0) @ rot.T + [0, -7.5, 0]
    c = cut(TREFOIL, 200) @ np.diag([1, -1, 1]) + [0, -7, 0]
    assert invariant.knot_type(np.vstack([a, b])) == "3_1#4_1"
    assert invariant.knot_type(np.vstack([a, c])) == "3_1#3_1"


def test_bad_input():
    with pytest.raises(ValueError):
        invariant.knot_type(np.zeros((3, 2)))
    with pytest.raises(ValueError):
        invariant.knot_type(np.array([[0.0, 0, 0], [np.nan, 0, 0]]))


def test_agrees_with_ltodo_topology_when_present():
    diagram = pytest.importorskip("ltodo.topology.diagram")
    invariants = pytest.importorskip("ltodo.topology.invariants")
    for curve, at in ((TREFOIL, 200), (FIGURE8, 0)):
        pts = cut(curve, at)
        assert invariants.identify(diagram.close_above(pts)).label == invariant.knot_type(pts)
