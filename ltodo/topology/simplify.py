"""Knot-type preserving simplification of closed diagrams: Reidemeister I, II and nugatory crossings.

Why: the Jones polynomial costs grow with the number of crossings, and cable drawings are full of
crossings that change nothing (kinks, one strand lying across another). Removing them first makes
the invariants cheap and the remaining crossings are the ones that matter.

The moves work on the signed Gauss code of a *closed* planar diagram, on the sphere (moving an arc
across infinity does not change the knot). Each move only deletes crossings; the others keep their
over/under flags and signs. Why each deletion is valid:

* **Reidemeister I** - a crossing whose two visits are consecutive (cyclically). The edge between
  them is a loop; its two ends are neighbours in the rotation at the crossing, so the rest of the
  diagram lies on one side of the loop and the other side is an empty monogon: a kink.
* **Reidemeister II** - crossings ``a != b`` joined by two edges, one passing over at both ends
  and one passing under at both ends (appendix 7.3.3). The two edges form a closed curve ``J``
  through ``a`` and ``b``; at each of them the two remaining strand ends are neighbours in the
  rotation, so they leave on one side of ``J``. If the rest of the diagram leaves ``a`` and ``b`` on
  the same side, the other side is an empty bigon with one strand on top: a Reidemeister II move
  (and the two signs are opposite, which is checked). If not - possible only when the strands run
  in opposite directions, code ``a b ... b a ...`` - each of ``a``, ``b`` is nugatory (below) and
  they can be removed one after the other. Either way deleting both keeps the knot.
* **Nugatory crossing** (generalises I) - a crossing ``c`` such that no other crossing has exactly
  one visit strictly between the two visits of ``c``. The diagram is then two pieces joined only
  at ``c``; turning one piece over undoes ``c``, and the result is the connected sum of the two
  pieces, whose Gauss code is the old one with ``c`` deleted.

Reidemeister III and harder moves are not tried: the result is correct, not necessarily minimal.
"""

from __future__ import annotations

from typing import TypeVar

from ltodo.topology.diagram import Diagram, _renumber
from ltodo.topology.gauss import GaussCode

_Item = TypeVar("_Item", Diagram, GaussCode)


def removable_crossings(code: GaussCode) -> set[int]:
    """Ids of the crossings that R1, R2 and nugatory removal delete, applied until none applies."""
    seq = list(range(2 * code.n))  # surviving visit indices, in trace order
    removed: set[int] = set()
    changed = True
    while changed and seq:
        changed = False
        m = len(seq)
        crossing = [code.crossing[k] for k in seq]
        over = [code.over[k] for k in seq]
        # Reidemeister I
        for i in range(m):
            if crossing[i] == crossing[(i + 1) % m]:
                _drop(seq, removed, {crossing[i]}, code)
                changed = True
                break
        if changed:
            continue
        # Reidemeister II: an over-over edge and an under-under edge between the same two crossings
        edges: dict[frozenset[int], list[bool]] = {}
        for i in range(m):
            a, b = crossing[i], crossing[(i + 1) % m]
            if over[i] == over[(i + 1) % m]:
                kinds = edges.setdefault(frozenset((a, b)), [False, False])
                kinds[0 if over[i] else 1] = True
        for pair, (has_over, has_under) in edges.items():
            a, b = tuple(pair)
            if has_over and has_under and code.signs[a] != code.signs[b]:
                _drop(seq, removed, {a, b}, code)
                changed = True
                break
        if changed:
            continue
        # nugatory crossings
        first: dict[int, int] = {}
        span: dict[int, tuple[int, int]] = {}
        for i, c in enumerate(crossing):
            if c in first:
                span[c] = (first[c], i)
            else:
                first[c] = i
        for c, (lo, hi) in span.items():
            if all(lo < span[d][0] < hi and lo < span[d][1] < hi for d in set(crossing[lo + 1 : hi])):
                _drop(seq, removed, {c}, code)
                changed = True
                break
    return removed


def _drop(seq: list[int], removed: set[int], crossings: set[int], code: GaussCode) -> None:
    removed |= crossings
    seq[:] = [k for k in seq if code.crossing[k] not in crossings]


def simplify(item: _Item) -> _Item:
    """Remove R1 kinks, R2 bigons and nugatory crossings; same knot, fewer crossings.

    Takes a closed :class:`Diagram` (the surviving visits keep their geometry, crossings are
    renumbered by first visit) or a :class:`GaussCode` (returned in canonical numbering).

    >>> kink = GaussCode((0, 0), (True, False), (1,))
    >>> simplify(kink).n
    0
    """
    if isinstance(item, Diagram):
        code = item.gauss_code()
        gone = removable_crossings(code)
        visits = [v for v in item.visits if v.crossing not in gone]
        out = _renumber(visits, item.signs, closed=True)
        old_labels = item.labels or tuple(range(item.n_crossings))
        first_seen = list(dict.fromkeys(v.crossing for v in visits))
        return Diagram(out.visits, out.signs, True, tuple(old_labels[c] for c in first_seen))
    if isinstance(item, GaussCode):
        return item.without(removable_crossings(item))
    raise ValueError(f"simplify takes a Diagram or a GaussCode, got {type(item).__name__}")
