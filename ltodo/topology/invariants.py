"""Is the cable knotted, and which knot is it? Invariants of a closed diagram and table look-up.

Entry points take a closed :class:`~ltodo.topology.diagram.Diagram` (e.g. from
:func:`~ltodo.topology.diagram.close_above`) or a :class:`~ltodo.topology.gauss.GaussCode`. Each first
simplifies the diagram (:mod:`ltodo.topology.simplify`: R1, R2, nugatory crossings), then computes
exact polynomials (:mod:`ltodo.topology.polynomials`; variable conventions are documented there: the
Jones polynomial is in ``t`` with the right-handed trefoil ``t + t^3 - t^4``, and a mirror image has
``V(1/t)``).

What the answers rest on:

* :func:`is_knotted` says "unknot" only when both the Alexander polynomial is 1 and the Jones
  polynomial is 1. A nontrivial Alexander or Jones polynomial *proves* the knot is nontrivial. That a
  knot with trivial Jones polynomial is the unknot is the open Jones unknot conjecture, verified by
  computer for all knots up to 24 crossings, so the answer is safe for diagrams of up to 24 crossings
  after simplification and is accepted here up to 30 (and beyond: no counterexample is known).
* :func:`identify` names a knot when its Alexander and Jones polynomials equal those of a prime knot
  up to 7 crossings (either chirality) or of a connected sum of such knots, and no other combination
  matches. Polynomials do not determine knots in general: a knot of 8 or more crossings that shares
  both polynomials with a table entry or product (``10_132`` and ``5_1`` is the classic pair) gets
  the table name. For a knot that *is* a table knot or a sum of them the answer is its true name,
  or ``None`` if another combination had the same polynomials (none is known to). Anything else is
  ``name=None`` (unknown), never a nearest guess.
* If the input curve passes through itself in 3-D (two strands at exactly the same height where
  they cross in plan), its knot type is not defined; the diagram's tie rule then picks one
  resolution, which need not agree between two views of the same curve.
"""

from __future__ import annotations

from dataclasses import dataclass

from ltodo.topology.diagram import Diagram
from ltodo.topology.gauss import GaussCode
from ltodo.topology.laurent import Laurent
from ltodo.topology.polynomials import alexander as _alexander
from ltodo.topology.polynomials import jones as _jones
from ltodo.topology.polynomials import kauffman_bracket as _bracket
from ltodo.topology.simplify import simplify
from ltodo.topology.table import TABLE, TableEntry

KnotLike = Diagram | GaussCode

_PRIMES: tuple[TableEntry, ...] = tuple(e for e in TABLE.values() if e.crossings > 0)


@dataclass(frozen=True)
class KnotType:
    """What :func:`identify` found.

    Attributes:
        name: Rolfsen name: ``"0_1"`` (unknot), ``"3_1"``, or a connected sum ``"3_1#4_1"`` with the
            factors in table order; ``None`` when no table knot or sum matches (see ``candidates``).
        factors: the prime factors (empty for the unknot and when unknown).
        chirality: per factor, ``+1`` for the table's reference chirality, ``-1`` for its mirror
            image, ``0`` for an amphichiral factor (4_1, 6_3); ``None`` when unknown or ambiguous.
            The reference is the image whose Jones polynomial has ``highest + lowest exponent > 0``;
            for 3_1, 5_1, 7_1 that is the right-handed knot (all crossings positive).
        knotted: False only for the unknot (see the module docstring for what that rests on).
        alexander: normalised Alexander polynomial, coefficients from ``t^0``.
        determinant: ``|Delta(-1)|``.
        jones: Jones polynomial in ``t``.
        crossings: crossings left after simplification (an upper bound on the crossing number).
        candidates: every table name whose polynomials match; more than one means ambiguous.
    """

    name: str | None
    factors: tuple[str, ...]
    chirality: tuple[int, ...] | None
    knotted: bool
    alexander: tuple[int, ...]
    determinant: int
    jones: Laurent
    crossings: int
    candidates: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        """``name``, or ``"unknown"``."""
        return self.name if self.name is not None else "unknown"


def _closed_code(item: KnotLike) -> GaussCode:
    if isinstance(item, Diagram):
        code = item.gauss_code()
    elif isinstance(item, GaussCode):
        code = item
    else:
        raise ValueError(f"expected a closed Diagram or a GaussCode, got {type(item).__name__}")
    if not code.is_planar():
        raise ValueError("the diagram is not planar (its Gauss code cannot be drawn in the plane)")
    return code


def reduced_code(item: KnotLike) -> GaussCode:
    """The simplified, planar-checked Gauss code the invariants are computed on."""
    return simplify(_closed_code(item))


def alexander(item: KnotLike) -> tuple[int, ...]:
    """Normalised Alexander polynomial (``(1, -1, 1)`` for the trefoil), after simplification."""
    return _alexander(reduced_code(item))


def determinant(item: KnotLike) -> int:
    """Knot determinant ``|Delta(-1)|``."""
    return abs(sum(c * (-1) ** i for i, c in enumerate(alexander(item))))


def jones(item: KnotLike) -> Laurent:
    """Jones polynomial in ``t`` (writhe-normalised; right-handed trefoil ``t + t^3 - t^4``)."""
    return _jones(reduced_code(item))


def kauffman_bracket(item: KnotLike) -> Laurent:
    """Kauffman bracket in ``A`` of the diagram as given (not simplified: it is not an invariant)."""
    return _bracket(_closed_code(item))


def is_knotted(item: KnotLike) -> bool:
    """True unless the closed diagram is the unknot (Alexander = 1 and Jones = 1).

    The Jones polynomial is only computed when the Alexander polynomial is trivial.
    """
    code = reduced_code(item)
    if code.n == 0:
        return False
    if _alexander(code) != (1,):
        return True
    return not _jones(code).is_one()


def _alexander_factorisations(rem: Laurent, start: int) -> list[list[int]]:
    """Multisets (non-decreasing index lists) of table primes whose Alexander product is ``rem``."""
    if rem.is_one():
        return [[]]
    out = []
    for i in range(start, len(_PRIMES)):
        q = rem.divide_exact(Laurent(0, _PRIMES[i].alexander))
        if q is not None:
            out += [[i, *rest] for rest in _alexander_factorisations(q, i)]
    return out


def _chiralities(rem: Laurent, factors: list[int]) -> list[tuple[int, ...]]:
    """Chirality choices (per factor) whose Jones product is ``rem``."""
    if not factors:
        return [()] if rem.is_one() else []
    entry = _PRIMES[factors[0]]
    options = (
        [(0, entry.jones)] if entry.amphichiral else [(1, entry.jones), (-1, entry.jones.inverse_variable())]
    )
    out = []
    for chir, v in options:
        q = rem.divide_exact(v)
        if q is not None:
            out += [(chir, *rest) for rest in _chiralities(q, factors[1:])]
    return out


def match_table(alex: tuple[int, ...], jones_poly: Laurent, crossings: int) -> KnotType:
    """Name the knot with these polynomials (and at most ``crossings`` crossings), or say unknown."""
    det = abs(sum(c * (-1) ** i for i, c in enumerate(alex)))
    knotted = not (alex == (1,) and jones_poly.is_one())
    if not knotted:
        return KnotType("0_1", (), (), False, alex, det, jones_poly, crossings, ("0_1",))
    found: dict[tuple[str, ...], set[tuple[int, ...]]] = {}
    for factors in _alexander_factorisations(Laurent(0, alex), 0):
        if sum(_PRIMES[i].crossings for i in factors) > crossings:
            continue  # crossing number is additive for these (alternating) knots; cannot fit
        for chir in _chiralities(jones_poly, factors):
            pairs = sorted(zip(factors, chir, strict=True))
            key = tuple(_PRIMES[i].name for i, _ in pairs)
            found.setdefault(key, set()).add(tuple(c for _, c in pairs))
    names = tuple("#".join(k) for k in found)
    if len(found) != 1:
        return KnotType(None, (), None, True, alex, det, jones_poly, crossings, names)
    ((key, chirs),) = found.items()
    return KnotType(
        names[0],
        key,
        next(iter(chirs)) if len(chirs) == 1 else None,
        True,
        alex,
        det,
        jones_poly,
        crossings,
        names,
    )


def identify(item: KnotLike) -> KnotType:
    """Name the knot of a closed diagram (Rolfsen names up to 7 crossings and their sums).

    >>> from ltodo.topology.gauss import GaussCode
    >>> trefoil = GaussCode((0, 1, 2, 0, 1, 2), (True, False, True, False, True, False), (1, 1, 1))
    >>> k = identify(trefoil)
    >>> k.name, k.chirality, k.determinant, str(k.jones)
    ('3_1', (1,), 3, '-t^4 + t^3 + t')
    """
    code = reduced_code(item)
    return match_table(_alexander(code), _jones(code), code.n)
