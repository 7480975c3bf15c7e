"""The knot table used by :func:`ltodo.topology.invariants.identify`: prime knots up to 7 crossings.

Source of truth: the Dowker-Thistlethwaite code of each knot's minimal (alternating) diagram, as in
Rolfsen's table. :func:`derive_table` turns each code into a planar signed Gauss code
(:func:`ltodo.topology.gauss.from_dt`) and computes its polynomials with this package's own code.
``TABLE`` below is the stored output of :func:`derive_table` (a test re-derives it and compares), so
a reviewer can check the values against any published table without running anything.

Chirality: a DT code does not fix the mirror image. Each chiral knot is stored in a *reference*
chirality: the one whose Jones polynomial has ``highest + lowest exponent > 0`` (for the torus knots
3_1, 5_1, 7_1 that is the right-handed one, all crossings positive; for the trefoil
``V = t + t^3 - t^4``). 4_1 and 6_3 are amphichiral and have symmetric Jones polynomials.
"""

from __future__ import annotations

from dataclasses import dataclass

from ltodo.topology.gauss import from_dt
from ltodo.topology.laurent import Laurent

DT_CODES: dict[str, tuple[int, ...]] = {
    "3_1": (4, 6, 2),
    "4_1": (4, 6, 8, 2),
    "5_1": (6, 8, 10, 2, 4),
    "5_2": (4, 8, 10, 2, 6),
    "6_1": (4, 8, 12, 10, 2, 6),
    "6_2": (4, 8, 10, 12, 2, 6),
    "6_3": (4, 8, 10, 2, 12, 6),
    "7_1": (8, 10, 12, 14, 2, 4, 6),
    "7_2": (4, 10, 14, 12, 2, 8, 6),
    "7_3": (6, 10, 12, 14, 2, 4, 8),
    "7_4": (6, 10, 12, 14, 4, 2, 8),
    "7_5": (4, 10, 12, 14, 2, 8, 6),
    "7_6": (4, 8, 12, 2, 14, 6, 10),
    "7_7": (4, 8, 10, 12, 2, 14, 6),
}


@dataclass(frozen=True)
class TableEntry:
    """One prime knot: Rolfsen name, crossing number, polynomials in the reference chirality."""

    name: str
    crossings: int
    alexander: tuple[int, ...]
    jones: Laurent
    determinant: int

    @property
    def amphichiral(self) -> bool:
        """Jones polynomial symmetric under ``t -> 1/t`` (true exactly for 4_1 and 6_3 here)."""
        return self.jones == self.jones.inverse_variable()


def _reference(v: Laurent) -> Laurent:
    """The chirality representative: ``high + low > 0``, ties broken by the coefficient tuple."""
    w = v.inverse_variable()
    key_v = (v.high + v.low, v.coeffs)
    key_w = (w.high + w.low, w.coeffs)
    return v if key_v >= key_w else w


def derive_table() -> dict[str, TableEntry]:
    """Compute every entry from :data:`DT_CODES` (the derivation ``TABLE`` was generated with)."""
    from ltodo.topology.polynomials import alexander, determinant, jones

    out = {"0_1": TableEntry("0_1", 0, (1,), Laurent.one(), 1)}
    for name, dt in DT_CODES.items():
        code = from_dt(dt)
        out[name] = TableEntry(name, len(dt), alexander(code), _reference(jones(code)), determinant(code))
    return out


def _entry(
    name: str, crossings: int, alexander: tuple[int, ...], low: int, jones: tuple[int, ...]
) -> TableEntry:
    det = abs(sum(c * (-1) ** i for i, c in enumerate(alexander)))
    return TableEntry(name, crossings, alexander, Laurent(low, jones), det)


# name, crossing number, Alexander (from t^0), Jones lowest exponent, Jones coefficients
TABLE: dict[str, TableEntry] = {
    e.name: e
    for e in (
        _entry("0_1", 0, (1,), 0, (1,)),
        _entry("3_1", 3, (1, -1, 1), 1, (1, 0, 1, -1)),
        _entry("4_1", 4, (1, -3, 1), -2, (1, -1, 1, -1, 1)),
        _entry("5_1", 5, (1, -1, 1, -1, 1), 2, (1, 0, 1, -1, 1, -1)),
        _entry("5_2", 5, (2, -3, 2), 1, (1, -1, 2, -1, 1, -1)),
        _entry("6_1", 6, (2, -5, 2), -2, (1, -1, 2, -2, 1, -1, 1)),
        _entry("6_2", 6, (1, -3, 3, -3, 1), -1, (1, -1, 2, -2, 2, -2, 1)),
        _entry("6_3", 6, (1, -3, 5, -3, 1), -3, (-1, 2, -2, 3, -2, 2, -1)),
        _entry("7_1", 7, (1, -1, 1, -1, 1, -1, 1), 3, (1, 0, 1, -1, 1, -1, 1, -1)),
        _entry("7_2", 7, (3, -5, 3), 1, (1, -1, 2, -2, 2, -1, 1, -1)),
        _entry("7_3", 7, (2, -3, 3, -3, 2), 2, (1, -1, 2, -2, 3, -2, 1, -1)),
        _entry("7_4", 7, (4, -7, 4), 1, (1, -2, 3, -2, 3, -2, 1, -1)),
        _entry("7_5", 7, (2, -4, 5, -4, 2), 2, (1, -1, 3, -3, 3, -3, 2, -1)),
        _entry("7_6", 7, (1, -5, 7, -5, 1), -1, (1, -2, 3, -3, 4, -3, 2, -1)),
        _entry("7_7", 7, (1, -5, 9, -5, 1), -3, (-1, 3, -3, 4, -4, 3, -2, 1)),
    )
}
