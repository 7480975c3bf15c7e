"""Signed Gauss codes: validation, planarity, DT codes, closing an open sequence above."""

from __future__ import annotations

import numpy as np
import pytest

from ltodo.topology.curves import open_at_outermost, random_walk, torus_knot
from ltodo.topology.diagram import close_above, crossings_from_polyline
from ltodo.topology.gauss import GaussCode, close_open_code, dt_unsigned, from_dt, open_code_is_planar
from ltodo.topology.invariants import alexander, jones

TREFOIL = GaussCode((0, 1, 2, 0, 1, 2), (True, False, True, False, True, False), (1, 1, 1))


def test_basic_properties():
    assert TREFOIL.n == 3
    assert TREFOIL.writhe == 3
    assert TREFOIL.over_visit(1) == 4 and TREFOIL.under_visit(1) == 1
    assert TREFOIL.partner(0) == 3
    assert TREFOIL.pd()[0] == (2, 0, 3, 5)  # (u_in, o_out, u_out, o_in) for a positive crossing


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (((0,), (True,), (1,)), "needs 2 visits"),
        (((0, 0), (True, True), (1,)), "visited over twice"),
        (((0, 2), (True, False), (1,)), "outside 0..0"),
        (((0, 0), (True, False), (2,)), "must be \\+1 or -1"),
    ],
)
def test_invalid_codes(args, message):
    with pytest.raises(ValueError, match=message):
        GaussCode(*args)


def test_planarity():
    assert TREFOIL.is_planar()
    assert GaussCode((), (), ()).is_planar()
    # the word 1 2 1 2 breaks Gauss's parity condition: no plane curve has it
    assert not GaussCode((0, 1, 0, 1), (True, True, False, False), (1, -1)).is_planar()
    # a trefoil code with one sign flipped is a virtual knot
    assert not GaussCode(TREFOIL.crossing, TREFOIL.over, (1, 1, -1)).is_planar()
    assert TREFOIL.mirror().is_planar()
    assert TREFOIL.reverse().is_planar()


def test_faces_of_a_circle_and_trefoil():
    assert GaussCode((), (), ()).faces()[1] == 2
    assert TREFOIL.faces()[1] == 5


def test_canonical_and_without():
    code = GaussCode((2, 0, 1, 2, 0, 1), (True, False, True, False, True, False), (1, -1, 1))
    canon = code.canonical()
    assert canon.crossing == (0, 1, 2, 0, 1, 2)
    assert canon.signs == (1, 1, -1)
    smaller = TREFOIL.without({1})
    assert smaller.n == 2 and smaller.crossing == (0, 1, 0, 1)


def test_dt_code_of_trefoil():
    crossing, over = dt_unsigned((4, 6, 2))
    assert crossing == (0, 2, 1, 0, 2, 1)  # crossing i joins labels 2i+1 and dt[i]
    assert over == (False, True, False, True, False, True)
    assert from_dt((4, 6, 2)).is_planar()
    with pytest.raises(ValueError, match="permutation"):
        dt_unsigned((4, 4, 2))


def _open_sequence(points):
    d = crossings_from_polyline(points)
    return tuple(v.crossing for v in d.visits), tuple(v.over for v in d.visits), d.signs


def test_combinatorial_closure_matches_geometric_closure():
    rng = np.random.default_rng(21)
    checked = 0
    for _ in range(30):
        walk = random_walk(rng, int(rng.integers(150, 400)), n=500)
        crossing, over, signs = _open_sequence(walk)
        assert open_code_is_planar(crossing, over, signs)
        closed, origin = close_open_code(crossing, over, signs)
        assert closed.is_planar()
        assert [o for o in origin if o >= 0] == list(range(len(crossing)))
        geometric = close_above(walk)
        assert alexander(closed) == alexander(geometric)
        assert jones(closed) == jones(geometric)
        checked += closed.n > len(signs)  # the closing arc had to cross something
    assert checked >= 4


def test_combinatorial_closure_of_a_spiral_crosses_every_turn():
    t = np.linspace(0, 6 * np.pi, 400)
    spiral = np.stack([t * np.cos(t), t * np.sin(t), 0.1 * t], axis=1)  # centre to outside, no crossing
    crossing, over, signs = _open_sequence(spiral)
    assert crossing == ()
    closed, _ = close_open_code(crossing, over, signs)
    assert closed.n == 0  # the free ends bound the same face: the arc can go round without crossing
    # with a strand across the spiral the ends are separated
    bar = np.array([[0.5, 0.0, 5.0], [25.0, 0.0, 5.0]])
    curve = np.vstack([spiral, spiral[-1] + np.array([0, 0, 1.0]), bar[::-1] + np.array([0, 1e-3, 0])])
    crossing, over, signs = _open_sequence(curve)
    closed, _ = close_open_code(crossing, over, signs)
    assert closed.is_planar()
    assert alexander(closed) == alexander(close_above(curve))


def test_closure_of_an_open_overhand_is_a_trefoil():
    crossing, over, signs = _open_sequence(open_at_outermost(torus_knot(2, 3)))
    closed, _ = close_open_code(crossing, over, signs)
    assert alexander(closed) == (1, -1, 1)


def test_closure_rejects_non_planar_sequences():
    with pytest.raises(ValueError, match="cannot be drawn in the plane"):
        close_open_code((0, 1, 0, 1, 2, 2), (True, True, False, False, True, False), (1, 1, 1))
