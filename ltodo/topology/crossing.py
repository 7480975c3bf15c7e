"""The labelled crossing visit every cable-state stage passes along (the proto's ``Crossing``).

A cable's state (appendix 7.3.2) is the sequence ``X = (c_1, ..., c_n)`` of crossing *visits* in trace
order: each physical crossing is visited twice, once by the strand on top (``over``) and once by the
strand below. :class:`Crossing` is one visit; the modules :mod:`~ltodo.topology.correction`,
:mod:`~ltodo.topology.cancellation`, :mod:`~ltodo.topology.knots` and :mod:`~ltodo.topology.grasps`
take and return sequences of them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

_NAN2 = (math.nan, math.nan)


@dataclass(frozen=True)
class Crossing:
    """One visit of a crossing, with its over/under label.

    Attributes:
        id: physical crossing id, shared by the two visits of one crossing.
        over: this visit's strand passes over the other strand.
        confidence: probability that ``over`` is right (``1.0`` for labels known from geometry).
        xy: crossing point, pixels (``x`` right, ``y`` down) or table units; NaN when not known.
        heading: unit direction of travel at this visit (fixes the crossing's sign); NaN when not known.
        trace_index: fractional index along the trace: ``k + t`` lies on the segment from trace point
            ``k`` to ``k + 1`` at fraction ``t`` in ``[0, 1)``; NaN when not known.
        cable: index of the traced cable this visit lies on.
    """

    id: int
    over: bool
    confidence: float = 1.0
    xy: tuple[float, float] = _NAN2
    heading: tuple[float, float] = _NAN2
    trace_index: float = math.nan
    cable: int = 0

    @property
    def has_geometry(self) -> bool:
        """Both ``xy`` and ``heading`` are finite (needed for the crossing's sign)."""
        return all(math.isfinite(v) for v in (*self.xy, *self.heading)) and math.hypot(*self.heading) > 0

    def record(self) -> dict[str, object]:
        """The ``{"id", "over", "confidence", "xy", "heading"}`` record of the CLI and
        :func:`~ltodo.topology.diagram.diagram_from_sequence` (NaN becomes ``None``)."""

        def finite(v: float) -> float | None:
            return v if math.isfinite(v) else None

        out: dict[str, object] = {
            "id": self.id,
            "over": self.over,
            "confidence": self.confidence,
            "xy": [finite(v) for v in self.xy],
            "heading": [finite(v) for v in self.heading],
        }
        if math.isfinite(self.trace_index):
            out["trace_index"] = self.trace_index
        return out


def visits_by_id(crossings: Sequence[Crossing]) -> dict[int, list[int]]:
    """Positions of each id's visits; raises ``ValueError`` unless every id occurs exactly twice."""
    where: dict[int, list[int]] = {}
    for k, c in enumerate(crossings):
        where.setdefault(c.id, []).append(k)
    for cid, ks in where.items():
        if len(ks) != 2:
            raise ValueError(
                f"crossing id {cid!r} occurs {len(ks)} times (visits {ks}); every id must occur twice"
            )
    return where
