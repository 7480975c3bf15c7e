"""Reidemeister I/II and nugatory removal: what it removes, what it keeps, and that the knot stays."""

from __future__ import annotations

import numpy as np
import pytest

from ltodo.topology.curves import add_kinks, figure_eight, torus_knot
from ltodo.topology.diagram import close_above, crossings_from_polyline
from ltodo.topology.gauss import GaussCode, from_dt
from ltodo.topology.polynomials import alexander, jones
from ltodo.topology.simplify import removable_crossings, simplify
from ltodo.topology.table import DT_CODES
from tests.topology.reference import random_codes


def test_kink_is_removed():
    assert simplify(GaussCode((0, 0), (True, False), (1,))).n == 0
    # wrapping round the end of the sequence counts as consecutive too
    code = GaussCode(
        (0, 1, 2, 0, 1, 2, 3, 3), (True, False, True, False, True, False, True, False), (1, 1, 1, -1)
    )
    assert removable_crossings(code) == {3}


def test_bigon_is_removed():
    # a trefoil with a finger of cable pushed over another strand (from add_fingers): crossings 2
    # and 3 are joined by an over-over edge (visits 2, 3) and an under-under edge (visits 7, 8)
    code = GaussCode(
        (0, 1, 2, 3, 4, 0, 1, 2, 3, 4),
        (True, False, True, True, True, False, True, False, False, False),
        (-1, -1, -1, 1, -1),
    )
    assert code.is_planar()
    assert removable_crossings(code) == {2, 3}
    assert simplify(code) == from_dt(DT_CODES["3_1"]).mirror().canonical() or simplify(code).n == 3


def test_alternating_bigon_is_kept():
    # the clasp of the trefoil: the edges between two crossings are over-under, not removable
    trefoil = from_dt(DT_CODES["3_1"])
    assert removable_crossings(trefoil) == set()


@pytest.mark.parametrize("name", list(DT_CODES))
def test_minimal_diagrams_are_left_alone(name):
    code = from_dt(DT_CODES[name])
    assert simplify(code).n == code.n


def test_nugatory_crossing_between_two_summands_is_removed():
    trefoil = from_dt(DT_CODES["3_1"])
    fig8 = from_dt(DT_CODES["4_1"])
    # trefoil and figure-eight codes one after the other, joined through an extra crossing c
    a = [c + 1 for c in trefoil.crossing]
    b = [c + 4 for c in fig8.crossing]
    crossing = (0, *a, 0, *b)
    over = (True, *trefoil.over, False, *fig8.over)
    code = GaussCode(crossing, over, (1, *trefoil.signs, *fig8.signs))
    assert code.is_planar()
    assert removable_crossings(code) == {0}
    assert alexander(simplify(code)) == alexander(code)


def test_simplified_diagram_keeps_the_knot():
    for code in random_codes(seed=31, count=60, max_crossings=24, min_crossings=4):
        small = simplify(code)
        assert small.is_planar()
        assert small.n <= code.n
        assert alexander(small) == alexander(code)
        assert jones(small) == jones(code)


def test_diagram_simplification_keeps_geometry():
    rng = np.random.default_rng(4)
    curve = add_kinks(torus_knot(2, 3), 4, rng, size=0.1)
    d = crossings_from_polyline(curve, closed=True)
    assert d.n_crossings >= 6
    small = simplify(d)
    assert small.n_crossings == 3
    kept = {v.xy for v in small.visits}
    assert kept <= {v.xy for v in d.visits}
    assert len(small.labels) == 3
    assert simplify(crossings_from_polyline(figure_eight(), closed=True)).n_crossings == 4


def test_simplify_rejects_other_types_and_open_diagrams():
    with pytest.raises(ValueError, match="Diagram or a GaussCode"):
        simplify([1, 2])
    with pytest.raises(ValueError, match="close it first"):
        simplify(crossings_from_polyline(np.array([[0.0, 0, 0], [1, 0, 0]])))
    assert simplify(close_above(np.array([[0.0, 0, 0], [1, 0, 0]]))).n_crossings == 0
