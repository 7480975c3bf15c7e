"""Potential knots (appendix 7.3.4) and the exact knot verdict of a crossing sequence.

:func:`analyze_knots` runs the whole cable-state analysis of one cable's labelled visits:

1. cancellation (:func:`ltodo.topology.cancellation.cancel`) gives ``X'``;
2. **potential knots** on ``X'``: every crossing whose first visit ``c_i`` is under, whose second
   visit ``c_j`` is over, with at least one over visit strictly between them (the three conditions
   of 7.3.4, :func:`potential_knots`);
3. each potential knot's **region**: the smallest stretch of ``X'`` containing ``c_i .. c_j`` that
   contains both visits of every crossing it touches (so it shares no crossing with the rest of the
   cable); overlapping regions are merged. In an overhand knot the loop ``c_i .. c_j`` is threaded by
   the tail after it, so the region runs to the tail's last crossing;
4. the **exact verdict**: the whole cable closed by an arc above everything (7.3.1), built with
   :func:`~ltodo.topology.diagram.diagram_from_sequence` and named by
   :func:`~ltodo.topology.invariants.identify`; and each region's own exact type (its stretch of
   cable alone, closed above). If the whole cable is the unknot every potential knot is rejected
   (exact). Otherwise a region whose own type is the unknot is rejected too: it shares no crossing
   with the rest of the cable, so in the usual case (its ends can be joined without crossing the
   rest) it is a connected summand and contributes nothing. That step is a localisation
   heuristic, not a proof; if it would reject every region of a knotted cable, all are kept.

Indices: :attr:`PotentialKnot.first` and :attr:`~PotentialKnot.last` (``c_i`` and ``c_j``) and the
region :attr:`~PotentialKnot.start` .. :attr:`~PotentialKnot.end` are indices into the *input*
sequence (inclusive), found through :attr:`Cancellation.kept`.

Confidence of a knot: the product, over the distinct crossings left in its region in ``X'``, of each
crossing's label confidence (the smaller of its two visits'; they are equal after correction) - the
probability, under independent labels, that every over/under label the knot rests on is right.

The exact steps need each visit's heading (the crossing signs); for sequences without geometry
(NaN headings) the verdicts are ``None`` and the potential knots are reported unverified.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from ltodo.topology.cancellation import Cancellation, cancel
from ltodo.topology.crossing import Crossing, visits_by_id
from ltodo.topology.diagram import diagram_from_sequence
from ltodo.topology.invariants import identify


@dataclass(frozen=True)
class KnotVerdict:
    """The exact answer for a cable closed above.

    Attributes:
        knotted: ``None`` when it could not be computed (no geometry, or an inconsistent sequence).
        knot_type: Rolfsen name (``"0_1"``, ``"3_1"``, ``"3_1#4_1"``) or ``None`` when unknown.
        reason: why it is unknown (empty otherwise).
    """

    knotted: bool | None
    knot_type: str | None
    reason: str = ""


@dataclass(frozen=True)
class PotentialKnot:
    """A potential knot ``K_ij`` and its region, as indices into the input sequence.

    Attributes:
        first: index of ``c_i``, the undercrossing that opens the knot.
        last: index of ``c_j``, the overcrossing of the same crossing that closes it.
        start: first index of the knot's region (``<= first``).
        end: last index of the knot's region (``>= last``).
        crossing_ids: the crossings left in the region after cancellation.
        confidence: product of those crossings' label confidences.
        knotted: exact verdict for the region closed above (``None``: not computed).
        knot_type: its Rolfsen name (``None``: unknown or not computed).
    """

    first: int
    last: int
    start: int
    end: int
    crossing_ids: tuple[int, ...]
    confidence: float
    knotted: bool | None
    knot_type: str | None


@dataclass(frozen=True)
class KnotAnalysis:
    """Everything :func:`analyze_knots` found for one cable.

    Attributes:
        crossings: the input sequence.
        cancellation: ``X'`` (with indices into the input).
        verdict: exact verdict for the whole cable closed above.
        candidates: every potential knot meeting the 7.3.4 conditions (one per region).
        knots: the candidates kept after the exact check (all candidates when it could not be run).
    """

    crossings: tuple[Crossing, ...]
    cancellation: Cancellation
    verdict: KnotVerdict
    candidates: tuple[PotentialKnot, ...]
    knots: tuple[PotentialKnot, ...]


def knot_verdict(crossings: Sequence[Crossing]) -> KnotVerdict:
    """Exact type of the cable with this crossing sequence, closed by an arc above everything."""
    if not crossings:
        return KnotVerdict(False, "0_1")
    if not all(c.has_geometry for c in crossings):
        return KnotVerdict(None, None, "a visit has no heading/xy, so the crossing signs are unknown")
    try:
        kt = identify(diagram_from_sequence([c.record() for c in crossings]))
    except ValueError as exc:
        return KnotVerdict(None, None, str(exc))
    return KnotVerdict(kt.knotted, kt.name)


def potential_knots(crossings: Sequence[Crossing]) -> list[tuple[int, int]]:
    """The pairs ``(i, j)`` of positions in ``crossings`` (normally ``X'``) meeting 7.3.4.

    ``c_i`` is under, ``c_j`` is the over visit of the same crossing, ``i < j``, and some visit
    strictly between them is over. Sorted by ``i``.

    >>> U, O = False, True
    >>> seq = [Crossing(0, U), Crossing(1, O), Crossing(2, U), Crossing(0, O), Crossing(1, U), Crossing(2, O)]
    >>> potential_knots(seq)   # an overhand knot
    [(0, 3), (2, 5)]
    """
    where = visits_by_id(crossings)
    out = []
    for i, j in where.values():
        if crossings[i].over or not crossings[j].over:
            continue
        if any(crossings[k].over for k in range(i + 1, j)):
            out.append((i, j))
    return sorted(out)


def _close_region(lo: int, hi: int, partner: Sequence[int]) -> tuple[int, int]:
    while True:
        new_lo = min(lo, *(partner[k] for k in range(lo, hi + 1)))
        new_hi = max(hi, *(partner[k] for k in range(lo, hi + 1)))
        if (new_lo, new_hi) == (lo, hi):
            return lo, hi
        lo, hi = new_lo, new_hi


def analyze_knots(crossings: Sequence[Crossing]) -> KnotAnalysis:
    """Cancellation, potential knots and exact verdicts for one cable (see the module docstring).

    Args:
        crossings: the labelled visits of one cable in trace order (normally the output of
            :func:`ltodo.topology.correction.correct_crossings`), each id exactly twice.

    Raises:
        ValueError: if an id does not occur exactly twice.
    """
    crossings = tuple(crossings)
    canc = cancel(crossings)
    xs = list(canc.crossings)
    verdict = knot_verdict(crossings)
    pairs = potential_knots(xs)  # type: ignore[arg-type]
    where = visits_by_id(xs)  # type: ignore[arg-type]
    partner = [0] * len(xs)
    for a, b in where.values():
        partner[a], partner[b] = b, a
    regions: list[list[int]] = []  # [lo, hi, i, j] in X' positions
    for i, j in pairs:
        lo, hi = _close_region(i, j, partner)
        if regions and lo <= regions[-1][1]:
            prev = regions[-1]
            prev[0], prev[1] = _close_region(min(prev[0], lo), max(prev[1], hi), partner)
        else:
            regions.append([lo, hi, i, j])
    # a later merge can swallow earlier regions: merge until disjoint
    merged: list[list[int]] = []
    for r in sorted(regions):
        if merged and r[0] <= merged[-1][1]:
            m = merged[-1]
            m[0], m[1] = _close_region(m[0], max(m[1], r[1]), partner)
        else:
            merged.append(r)
    candidates = []
    for lo, hi, i, j in merged:
        part = xs[lo : hi + 1]
        ids = tuple(dict.fromkeys(c.id for c in part))
        conf = math.prod(min(c.confidence for c in part if c.id == cid) for cid in ids)
        local = knot_verdict(part)  # type: ignore[arg-type]
        kept = canc.kept
        candidates.append(
            PotentialKnot(kept[i], kept[j], kept[lo], kept[hi], ids, conf, local.knotted, local.knot_type)
        )
    if verdict.knotted is False:
        knots: list[PotentialKnot] = []
    else:
        knots = [k for k in candidates if k.knotted is not False]
        if verdict.knotted and not knots:
            knots = list(candidates)
    return KnotAnalysis(crossings, canc, verdict, tuple(candidates), tuple(knots))
