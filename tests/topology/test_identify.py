"""Knot names and the knotted verdict on curves whose knot type is known by construction."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from ltodo.topology.curves import (
    add_fingers,
    add_kinks,
    bridge_unknot,
    coil,
    connected_sum,
    figure_eight,
    lissajous,
    open_at_outermost,
    plat_knot,
    random_rotation,
    rotate,
    rotation_z,
    torus_knot,
)
from ltodo.topology.diagram import close_above, crossings_from_polyline
from ltodo.topology.gauss import GaussCode, from_dt
from ltodo.topology.invariants import KnotType, identify, is_knotted, match_table
from ltodo.topology.laurent import Laurent
from ltodo.topology.table import DT_CODES, TABLE

KNOTS = {
    "3_1": lambda: torus_knot(2, 3),
    "5_1": lambda: torus_knot(2, 5),
    "7_1": lambda: torus_knot(2, 7, n=900),
    "4_1": figure_eight,
}


def _name(curve: np.ndarray) -> str | None:
    return identify(crossings_from_polyline(curve, closed=True)).name


@pytest.mark.parametrize("name", list(KNOTS))
def test_parametric_knots(name):
    k = identify(crossings_from_polyline(KNOTS[name](), closed=True))
    assert k.name == name
    assert k.knotted and is_knotted(crossings_from_polyline(KNOTS[name](), closed=True))
    assert k.determinant == TABLE[name].determinant


@pytest.mark.parametrize("name", list(KNOTS))
def test_parametric_knots_turned_scaled_and_noisy(name):
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    base = KNOTS[name]()
    for _ in range(3):
        curve = rotate(base, rotation_z(rng.uniform(0, 2 * np.pi))) * rng.uniform(0.01, 100.0)
        curve = curve + rng.normal(scale=0.003 * np.abs(curve).max(), size=curve.shape)
        curve[:, :2] += rng.uniform(-1e3, 1e3, size=2)
        assert _name(curve) == name


@pytest.mark.parametrize("name", list(KNOTS))
def test_parametric_knots_seen_from_any_direction(name):
    rng = np.random.default_rng(7)
    for _ in range(4):
        assert _name(rotate(KNOTS[name](), random_rotation(rng))) == name


@pytest.mark.parametrize("name", list(KNOTS))
def test_extra_twists_and_overlaps_do_not_change_the_name(name):
    rng = np.random.default_rng(17)
    for _ in range(2):
        curve = add_kinks(KNOTS[name](), 4, rng, size=0.08)
        curve = add_fingers(curve, 3, rng, reach=1.2)
        d = crossings_from_polyline(rotate(curve, random_rotation(rng)), closed=True)
        assert d.n_crossings > TABLE[name].crossings
        assert identify(d).name == name


def test_lissajous_knots_have_a_stable_name():
    for params in [(3, 2, 7, 0.1, 0.7), (3, 2, 5, 1.5, 0.2)]:
        curve = lissajous(*params)
        names = {_name(rotate(curve, random_rotation(np.random.default_rng(s)))) for s in range(4)}
        names.add(_name(curve))
        assert len(names) == 1
        (name,) = names
        assert name is not None and name != "0_1"
        # Lamm: Lissajous knots have Arf invariant 0, i.e. determinant = +-1 mod 8 (so not 3_1 or 4_1)
        assert TABLE[name].determinant % 8 in (1, 7)


@pytest.mark.parametrize(
    ("a", "b", "expected"),
    [("3_1", "4_1", "3_1#4_1"), ("3_1", "3_1", "3_1#3_1"), ("4_1", "5_1", "4_1#5_1")],
)
def test_connected_sums(a, b, expected):
    curve = connected_sum(KNOTS[a](), KNOTS[b]())
    k = identify(crossings_from_polyline(curve, closed=True))
    assert k.name == expected
    assert k.factors == tuple(expected.split("#"))
    rng = np.random.default_rng(5)
    assert _name(rotate(curve, random_rotation(rng))) == expected


def test_granny_and_square_knots_differ_in_chirality_only():
    left = torus_knot(2, 3)
    right = left * np.array([1, 1, -1])
    granny = identify(crossings_from_polyline(connected_sum(left, left), closed=True))
    square = identify(crossings_from_polyline(connected_sum(left, right), closed=True))
    assert granny.name == square.name == "3_1#3_1"
    assert sorted(granny.chirality) in ([-1, -1], [1, 1])
    assert sorted(square.chirality) == [-1, 1]


def test_mirror_images_get_the_same_name():
    for name, dt in DT_CODES.items():
        code = from_dt(dt)
        k, m = identify(code), identify(code.mirror())
        assert k.name == m.name == name
        if TABLE[name].amphichiral:
            assert k.chirality == m.chirality == (0,)
        else:
            assert k.chirality == tuple(-c for c in m.chirality) != (0,)
    curve = torus_knot(2, 5)
    mirrored = curve * np.array([1, 1, -1])
    assert _name(mirrored) == _name(curve) == "5_1"


def test_right_handed_trefoil_chirality_is_reference():
    trefoil = GaussCode((0, 1, 2, 0, 1, 2), (True, False, True, False, True, False), (1, 1, 1))
    assert identify(trefoil).chirality == (1,)
    assert identify(trefoil.mirror()).chirality == (-1,)


# open cables, closed above ------------------------------------------------------------------------


def test_open_overhand_closed_above_is_a_trefoil():
    cable = open_at_outermost(torus_knot(2, 3))
    assert crossings_from_polyline(cable).n_crossings == 3
    k = identify(close_above(cable))
    assert k.name == "3_1" and is_knotted(close_above(cable))
    rng = np.random.default_rng(2)
    for _ in range(3):
        turned = rotate(cable, rotation_z(rng.uniform(0, 2 * np.pi)))
        assert identify(close_above(turned)).name == "3_1"


def test_open_figure_eight_closed_above():
    assert identify(close_above(open_at_outermost(figure_eight()))).name == "4_1"


def test_straight_cable_is_unknotted():
    line = np.column_stack([np.linspace(0, 1, 50), np.zeros(50), np.zeros(50)])
    k = identify(close_above(line))
    assert k.name == "0_1" and not k.knotted
    assert not is_knotted(close_above(line))


@pytest.mark.parametrize("z", [0.0, 0.2])
def test_flat_loop_is_unknotted(z):
    t = np.linspace(-1.2, 1.2 + 2 * np.pi, 300)
    loop = np.column_stack([np.cos(t) + 0.3 * t, np.sin(t), z * np.sin(t)])  # one loop, one crossing
    d = close_above(loop)
    assert d.n_crossings >= 1
    assert identify(d).name == "0_1" and not is_knotted(d)


@pytest.mark.parametrize("turns", [3.0, 6.5, 12.0])
def test_coil_is_a_trap_many_crossings_but_unknotted(turns):
    d = close_above(coil(turns=turns))
    assert d.n_crossings >= 2 * int(turns)
    assert not is_knotted(d)
    assert identify(d).name == "0_1"


# unknots that Reidemeister I/II cannot simplify ---------------------------------------------------


def _hard_unknot(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rotate(bridge_unknot(rng, wiggles=12, n=2000), random_rotation(rng))


def _unknot_torus(q: int, seed: int) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    curve = np.stack(
        [(2 + np.cos(q * t)) * np.cos(t), (2 + np.cos(q * t)) * np.sin(t), np.sin(q * t)], axis=1
    )
    return rotate(curve, random_rotation(np.random.default_rng(seed)))


# seeds picked so that R1/R2/nugatory removal leaves 8 to 27 crossings
HARD_UNKNOTS = {
    "bridge-7": lambda: _hard_unknot(7),
    "bridge-17": lambda: _hard_unknot(17),
    "bridge-31": lambda: _hard_unknot(31),
    "bridge-38": lambda: _hard_unknot(38),
    "T(1,7)": lambda: _unknot_torus(7, 3),
}


@pytest.mark.parametrize("label", list(HARD_UNKNOTS))
def test_unknots_that_r1_r2_cannot_simplify(label):
    d = crossings_from_polyline(HARD_UNKNOTS[label](), closed=True)
    k = identify(d)
    assert k.crossings >= 5, "the construction should leave crossings that R1/R2 cannot remove"
    assert k.name == "0_1"
    assert not is_knotted(d)


# table matching ----------------------------------------------------------------------------------


def test_unknown_knots_are_not_guessed():
    # 8_19 = T(3, 4) is not in the table and not a sum of table knots
    k = identify(crossings_from_polyline(torus_knot(3, 4), closed=True))
    assert k.name is None and k.label == "unknown"
    assert k.knotted and k.factors == () and k.chirality is None
    # a knot with trivial Alexander polynomial but nontrivial Jones is knotted and unknown
    fake = match_table((1,), Laurent.from_terms({1: 1, 3: 1, 4: -1, 5: 1, 2: -1}), crossings=11)
    assert fake.name is None and fake.knotted


def test_polynomials_of_a_table_knot_in_too_few_crossings_are_not_named():
    entry = TABLE["7_4"]
    k = match_table(entry.alexander, entry.jones, crossings=6)
    assert k.name is None


def test_knot_type_fields():
    k = identify(from_dt(DT_CODES["5_2"]))
    assert isinstance(k, KnotType)
    assert (k.name, k.factors, k.determinant, k.crossings) == ("5_2", ("5_2",), 7, 5)
    assert k.alexander == (2, -3, 2)
    assert k.candidates == ("5_2",)


def test_identify_rejects_open_and_virtual_diagrams():
    with pytest.raises(ValueError, match="close it first"):
        identify(crossings_from_polyline(coil()))
    virtual = GaussCode((0, 1, 2, 0, 1, 2), (True, False, True, False, True, False), (1, 1, -1))
    with pytest.raises(ValueError, match="not planar"):
        identify(virtual)
    with pytest.raises(ValueError, match="expected a closed Diagram"):
        is_knotted("3_1")


# Conway notations of the prime knots up to 7 crossings (all are 2-bridge knots).
CONWAY = {
    "3_1": (3,),
    "4_1": (2, 2),
    "5_1": (5,),
    "5_2": (3, 2),
    "6_1": (4, 2),
    "6_2": (3, 1, 2),
    "6_3": (2, 1, 1, 2),
    "7_1": (7,),
    "7_2": (5, 2),
    "7_3": (4, 3),
    "7_4": (3, 1, 3),
    "7_5": (3, 2, 2),
    "7_6": (2, 2, 1, 2),
    "7_7": (2, 1, 1, 1, 2),
}


def test_conway_table_covers_every_prime_knot_up_to_seven_crossings():
    assert set(CONWAY) == {name for name in DT_CODES if name != "0_1"}
    assert all(sum(c) == int(name[0]) for name, c in CONWAY.items())


@pytest.mark.parametrize("name", list(CONWAY))
def test_every_prime_knot_up_to_seven_crossings_is_named_in_messy_diagrams(name):
    """A 3-D 4-plat of the knot seen from random directions, with kinks and fingers added: diagrams
    with more crossings than the knot needs (nothing a table lookup of the plan could match), and
    the name must come out right every time."""
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    base = plat_knot(CONWAY[name])
    most = 0
    for _ in range(3):
        curve = rotate(base, random_rotation(rng))
        curve = add_fingers(add_kinks(curve, 2, rng, 0.15), 2, rng, 1.0)
        diagram = crossings_from_polyline(curve, closed=True)
        most = max(most, diagram.n_crossings)
        assert identify(diagram).name == name
    assert most > int(name[0])


def test_plat_knot_rejects_bad_notation():
    with pytest.raises(ValueError, match="positive"):
        plat_knot((3, 0))
    with pytest.raises(ValueError, match="positive"):
        plat_knot(())
