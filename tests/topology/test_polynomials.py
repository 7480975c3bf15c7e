"""Alexander, Kauffman bracket and Jones polynomials: known values, the derived table, fast vs slow."""

from __future__ import annotations

import pytest

from ltodo.topology.curves import torus_knot
from ltodo.topology.diagram import crossings_from_polyline
from ltodo.topology.gauss import GaussCode, dt_unsigned, from_dt, planar_sign_assignments
from ltodo.topology.laurent import Laurent
from ltodo.topology.polynomials import (
    alexander,
    bracket_bruteforce,
    determinant,
    jones,
    jones_from_bracket,
    kauffman_bracket,
)
from ltodo.topology.simplify import simplify
from ltodo.topology.table import DT_CODES, TABLE, derive_table
from tests.topology.reference import alexander_bareiss, random_codes

RIGHT_TREFOIL = GaussCode((0, 1, 2, 0, 1, 2), (True, False, True, False, True, False), (1, 1, 1))

# Published values, to check the derivation (determinants as given in the brief; Alexander from Rolfsen)
KNOWN_DETERMINANT = {
    "0_1": 1, "3_1": 3, "4_1": 5, "5_1": 5, "5_2": 7, "6_1": 9, "6_2": 11, "6_3": 13,
    "7_1": 7, "7_2": 11, "7_3": 13, "7_4": 15, "7_5": 17, "7_6": 19, "7_7": 21,
}  # fmt: skip
KNOWN_ALEXANDER = {
    "3_1": (1, -1, 1),
    "4_1": (1, -3, 1),
    "5_1": (1, -1, 1, -1, 1),
    "5_2": (2, -3, 2),
    "6_1": (2, -5, 2),
    "6_2": (1, -3, 3, -3, 1),
    "6_3": (1, -3, 5, -3, 1),
    "7_1": (1, -1, 1, -1, 1, -1, 1),
    "7_2": (3, -5, 3),
    "7_3": (2, -3, 3, -3, 2),
    "7_4": (4, -7, 4),
    "7_5": (2, -4, 5, -4, 2),
    "7_6": (1, -5, 7, -5, 1),
    "7_7": (1, -5, 9, -5, 1),
}


def test_trefoil_values():
    assert alexander(RIGHT_TREFOIL) == (1, -1, 1)
    assert determinant(RIGHT_TREFOIL) == 3
    # the right-handed (positive) trefoil: V = t + t^3 - t^4; bracket -A^5 - A^-3 + A^-7
    assert jones(RIGHT_TREFOIL) == Laurent.from_terms({1: 1, 3: 1, 4: -1})
    assert kauffman_bracket(RIGHT_TREFOIL) == Laurent.from_terms({5: -1, -3: -1, -7: 1})
    assert jones(RIGHT_TREFOIL.mirror()) == Laurent.from_terms({-1: 1, -3: 1, -4: -1})


def test_figure_eight_values():
    fig8 = from_dt(DT_CODES["4_1"])
    assert alexander(fig8) == (1, -3, 1)
    assert determinant(fig8) == 5
    assert jones(fig8) == Laurent.from_terms({-2: 1, -1: -1, 0: 1, 1: -1, 2: 1})


def test_crossing_free_and_kinks():
    empty = GaussCode((), (), ())
    assert alexander(empty) == (1,)
    assert jones(empty).is_one()
    for sign in (1, -1):
        kink = GaussCode((0, 0), (True, False), (sign,))
        assert alexander(kink) == (1,)
        assert jones(kink).is_one()
        assert kauffman_bracket(kink) == Laurent.monomial(3 * sign, -1)  # (-A^3)^writhe


@pytest.mark.parametrize("name", list(DT_CODES))
def test_table_determinants_and_alexander(name):
    entry = TABLE[name]
    assert entry.determinant == KNOWN_DETERMINANT[name]
    assert entry.alexander == KNOWN_ALEXANDER[name]
    # |V(-1)| is the determinant too; V(1) = 1 for every knot; span(V) = crossings (alternating knots)
    assert abs(entry.jones(-1)) == entry.determinant
    assert entry.jones(1) == 1
    assert entry.jones.span == entry.crossings


def test_table_is_derived_from_the_dt_codes():
    assert derive_table() == TABLE


def test_table_entries_are_distinct():
    assert len({e.alexander for e in TABLE.values()}) == len(TABLE)
    assert {n for n, e in TABLE.items() if e.amphichiral} == {"0_1", "4_1", "6_3"}


@pytest.mark.parametrize("name", list(DT_CODES))
def test_dt_codes_have_one_planar_realisation_up_to_mirror(name):
    crossing, over = dt_unsigned(DT_CODES[name])
    assert len(planar_sign_assignments(crossing, over)) == 1  # with the first sign fixed to +1


def test_bracket_dynamic_programme_matches_brute_force():
    codes = random_codes(seed=11, count=60, max_crossings=10)
    assert max(c.n for c in codes) >= 8
    for code in codes:
        assert kauffman_bracket(code) == bracket_bruteforce(code), code


def test_bracket_matches_brute_force_on_table_knots_and_mirrors():
    for dt in DT_CODES.values():
        code = from_dt(dt)
        for c in (code, code.mirror(), code.reverse()):
            assert kauffman_bracket(c) == bracket_bruteforce(c)


def test_jones_is_an_invariant_of_the_simplified_diagram():
    for code in random_codes(seed=12, count=40, max_crossings=22, min_crossings=6):
        v = jones(code)
        assert jones(simplify(code)) == v
        assert jones(code.reverse()) == v
        assert jones(code.mirror()) == v.inverse_variable()
        assert v(1) == 1
        assert abs(v(-1)) == determinant(code)


def test_alexander_matches_dense_bareiss_reference():
    for code in random_codes(seed=13, count=40, max_crossings=14, min_crossings=2):
        assert alexander(code) == alexander_bareiss(code), code
        assert alexander(code.mirror()) == alexander(code)


def test_jones_from_bracket_rejects_non_knot_exponents():
    with pytest.raises(ValueError, match="multiple of 4"):
        jones_from_bracket(Laurent.from_terms({0: 1, 2: 1}), 0)


def test_brute_force_refuses_large_diagrams():
    with pytest.raises(ValueError, match="too slow"):
        bracket_bruteforce(crossings_from_polyline(torus_knot(3, 10), closed=True).gauss_code())


def test_bracket_state_cap():
    code = crossings_from_polyline(torus_knot(5, 7, n=3000), closed=True).gauss_code()
    with pytest.raises(ValueError, match="too complex"):
        kauffman_bracket(code, max_states=10)
