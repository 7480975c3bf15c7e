"""Where a pixel is relative to a traced cable: the parameterisation of appendix 7.4, and back.

A demonstration's pick and place pixels are only meaningful relative to the cable, so each is stored
as a position *along* the trace plus an offset *from* it, and re-expressed on the trace of a new
configuration. :func:`parameterise` computes, for one pixel ``p`` and one :class:`TraceContext`:

* the nearest point ``p_hat`` on the trace polyline (SciPy's cKDTree finds the nearest vertices,
  then the point is projected onto their segments, so the arc length is continuous, not quantised to
  the trace's step) and its arc length ``s`` from the trace's first point, also as ``s / L`` and
  ``L - s`` (from the far end);
* the offset ``p - p_hat`` in the trace-aligned frame at ``p_hat``: ``(along, across)`` on the unit
  tangent ``t`` and the normal ``n = t`` turned +90 degrees in image coordinates (``n = (-t_y, t_x)``).
  The tangent is a central difference over ``tangent_window`` pixels of arc either side (10 px, two
  and a half steps of the tracer's 4 px resampling), so one wiggle of a traced polyline does not
  swing the frame (a place 30 px from the cable moves 0.5 px per degree the frame turns); on a
  circular arc the symmetric difference is exactly tangent, so the window costs nothing in loops;
* the crossing visit just before ``s`` (index ``k`` into the trace's self-crossing visits in trace
  order, ``-1`` before the first) and the fraction of the way from it to the next visit (the start and
  end of the trace bound the first and last intervals): the paper's "crossing relative" form;
* with knots (beyond the paper), the position relative to the nearest knot's arc-length span: the
  fraction inside it, or the distance before its start or after its end.

:func:`to_pixel` is the inverse on any trace, the same or a new one: it finds the arc length the
chosen form names there and applies the offset in *that* trace's frame.

Crossings come as the project's types: :class:`~ltodo.topology.crossing.Crossing` (labelled and
corrected; ``trace_index`` places it) or :class:`~ltodo.topology.trace_crossings.TraceVisit`
(geometry only; ``arc`` places it, ``p_over`` labels it when set). Only the cable's own
self-crossings count: crossings with other cables (distractors) change from scene to scene and are
dropped. Knots come as :class:`~ltodo.topology.knots.PotentialKnot` (region indices into the same
crossing sequence, as :func:`~ltodo.topology.knots.analyze_knots` returns them) or :class:`KnotSpan`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree

from ltodo.topology.cable_state import CableState
from ltodo.topology.crossing import Crossing
from ltodo.topology.knots import PotentialKnot
from ltodo.topology.trace_crossings import TraceVisit

Form = Literal["arc", "arc_from_end", "arc_fraction", "crossing_fraction", "knot"]
FORMS: tuple[str, ...] = ("arc", "arc_from_end", "arc_fraction", "crossing_fraction", "knot")


@dataclass(frozen=True)
class CrossingMark:
    """One self-crossing visit, reduced to what the parameterisation needs.

    Attributes:
        id: physical crossing id (both visits share it).
        arc: arc length of the visit along the trace, pixels.
        over: the visit is on top; ``None`` when not classified yet.
        heading: unit direction of travel at the visit (its sign gives the crossing's handedness).
    """

    id: int
    arc: float
    over: bool | None
    heading: tuple[float, float]


@dataclass(frozen=True)
class KnotSpan:
    """A knot's stretch of the trace, as arc lengths (its region's first and last visits)."""

    start: float
    end: float


@dataclass(frozen=True)
class KnotPosition:
    """Where a point lies relative to a knot.

    Attributes:
        index: which knot (in the trace's knot order).
        where: ``"before"`` its start, ``"inside"`` its span, or ``"after"`` its end.
        value: the fraction of the span for ``"inside"``; the arc distance (pixels, ``>= 0``) from the
            span's start or end otherwise.
    """

    index: int
    where: Literal["before", "inside", "after"]
    value: float


@dataclass(frozen=True)
class PointParams:
    """One pixel expressed against one trace (see the module docstring).

    Attributes:
        arc: arc length ``s`` of the nearest trace point, pixels from the trace's first point.
        length: the trace's length ``L`` (so ``s / L`` and ``L - s`` are :attr:`arc_fraction` and
            :attr:`arc_from_end`).
        offset: ``(along, across)``: the pixel minus the nearest trace point, on the tangent and the
            normal there, pixels.
        crossing_before: index of the last self-crossing visit at or before ``s`` (``-1``: none).
        crossing_fraction: fraction of the way from that visit (or the trace's start) to the next visit
            (or the trace's end), in ``[0, 1]``.
        n_crossing_visits: how many self-crossing visits the trace had.
        knot: position relative to the nearest knot, ``None`` when the trace has none.
    """

    arc: float
    length: float
    offset: tuple[float, float]
    crossing_before: int
    crossing_fraction: float
    n_crossing_visits: int
    knot: KnotPosition | None

    @property
    def arc_fraction(self) -> float:
        """``s / L``."""
        return self.arc / self.length

    @property
    def arc_from_end(self) -> float:
        """``L - s``: arc length to the trace's far end."""
        return self.length - self.arc


class TraceContext:
    """A trace with its self-crossings and knots, ready to parameterise pixels against.

    Build it with :func:`trace_context` (or :func:`trace_context_from_state`). Consecutive duplicate
    points are dropped (they add no arc length and have no direction).
    """

    def __init__(
        self,
        trace: np.ndarray,
        crossings: Sequence[CrossingMark] = (),
        knots: Sequence[KnotSpan] = (),
        tangent_window: float = 10.0,
    ) -> None:
        pts = np.asarray(trace, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
            raise ValueError(f"a trace must be a finite (N, 2) array of pixels, got shape {pts.shape}")
        keep = np.concatenate([[True], np.any(np.diff(pts, axis=0) != 0, axis=1)])
        pts = pts[keep]
        if len(pts) < 2:
            raise ValueError("a trace needs at least 2 distinct points")
        if not tangent_window > 0:
            raise ValueError(f"tangent_window must be > 0, got {tangent_window}")
        self.trace = pts
        self.cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        self.crossings = tuple(sorted(crossings, key=lambda c: c.arc))
        self.knots = tuple(sorted(knots, key=lambda k: k.start))
        self.tangent_window = float(tangent_window)
        self._tree = cKDTree(pts)

    @property
    def length(self) -> float:
        """Arc length of the whole trace, pixels."""
        return float(self.cum[-1])

    def point_at(self, s: float) -> np.ndarray:
        """The trace point at arc length ``s`` (clamped to ``[0, L]``)."""
        s = min(max(float(s), 0.0), self.length)
        return np.array([np.interp(s, self.cum, self.trace[:, 0]), np.interp(s, self.cum, self.trace[:, 1])])

    def frame_at(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        """Unit tangent and normal (tangent turned +90 degrees: ``(-t_y, t_x)``) at arc length ``s``."""
        h = self.tangent_window
        d = self.point_at(s + h) - self.point_at(s - h)
        norm = float(np.hypot(*d))
        if norm == 0.0:  # a window folded back on itself: fall back to the segment's direction
            k = int(np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, len(self.trace) - 2))
            d = self.trace[k + 1] - self.trace[k]
            norm = float(np.hypot(*d))
        t = d / norm
        return t, np.array([-t[1], t[0]])

    def nearest_arc(self, p: np.ndarray, candidates: int = 8) -> float:
        """Arc length of the trace point nearest ``p``: the nearest vertices from the k-d tree, then
        the closest point on the segments either side of each."""
        k = min(candidates, len(self.trace))
        _, idx = self._tree.query(p, k=k)
        idx = np.atleast_1d(idx)
        seg = np.unique(np.clip(np.concatenate([idx - 1, idx]), 0, len(self.trace) - 2))
        a, b = self.trace[seg], self.trace[seg + 1]
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
        foot = a + t[:, None] * ab
        best = int(np.argmin(np.hypot(*(foot - p).T)))
        return float(self.cum[seg[best]] + t[best] * (self.cum[seg[best] + 1] - self.cum[seg[best]]))

    @property
    def handedness(self) -> int:
        """The sign of the first self-crossing: ``sign(h1 x h2)`` of its two visits' headings in trace
        order (``+1`` or ``-1``; ``0`` without crossings). A mirror image flips it, a rotation or a
        translation does not, and it needs no over/under label."""
        if not self.crossings:
            return 0
        first = self.crossings[0].id
        h1, h2 = (c.heading for c in self.crossings if c.id == first)
        cross = h1[0] * h2[1] - h1[1] * h2[0]
        return 1 if cross >= 0 else -1

    @property
    def signature(self) -> tuple[tuple[int, ...], tuple[bool | None, ...]]:
        """The crossing structure along the trace: the visits' ids renumbered by first visit (the
        Gauss word) and their over/under labels, in trace order."""
        number: dict[int, int] = {}
        word = tuple(number.setdefault(c.id, len(number)) for c in self.crossings)
        return word, tuple(c.over for c in self.crossings)


def _marks(trace: np.ndarray, crossings: Sequence[Crossing | TraceVisit]) -> list[CrossingMark]:
    """The self-crossing visits of ``crossings`` as :class:`CrossingMark` (each id exactly twice)."""
    pts = np.asarray(trace, dtype=float)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    out = []
    for k, c in enumerate(crossings):
        if isinstance(c, TraceVisit):
            if c.other_cable != c.cable:
                continue
            over = None if c.p_over is None else c.p_over >= 0.5
            out.append(CrossingMark(c.id, float(c.arc), over, c.heading))
        elif isinstance(c, Crossing):
            out.append(CrossingMark(c.id, _arc_of_index(cum, c.trace_index, k), c.over, c.heading))
        else:
            raise TypeError(f"crossings[{k}] is a {type(c).__name__}, not a Crossing or TraceVisit")
    counts: dict[int, int] = {}
    for m in out:
        counts[m.id] = counts.get(m.id, 0) + 1
    odd = {cid: n for cid, n in counts.items() if n != 2}
    if odd:
        raise ValueError(f"every self-crossing needs both visits; ids seen other than twice: {odd}")
    return out


def _arc_of_index(cum: np.ndarray, index: float, k: int) -> float:
    if not math.isfinite(index) or not 0 <= index <= len(cum) - 1:
        raise ValueError(f"crossings[{k}] has trace_index {index}, not on the trace (0..{len(cum) - 1})")
    j = min(int(math.floor(index)), len(cum) - 2)
    return float(cum[j] + (index - j) * (cum[j + 1] - cum[j]))


def trace_context(
    trace: np.ndarray,
    crossings: Sequence[Crossing | TraceVisit] = (),
    knots: Sequence[PotentialKnot | KnotSpan] = (),
    tangent_window: float = 10.0,
) -> TraceContext:
    """A :class:`TraceContext` from the project's crossing and knot types.

    Args:
        trace: ``(N, 2)`` pixels from the cable's start endpoint.
        crossings: the cable's crossing visits (visits with other cables are dropped).
        knots: :class:`PotentialKnot` (its ``start``/``end`` index ``crossings`` as given, which is
            what :func:`~ltodo.topology.knots.analyze_knots` returns for the sequence it was given) or
            :class:`KnotSpan`.
        tangent_window: half-width, pixels of arc, of the central difference giving the tangent
            (measured on a cycloid traced at 4 px steps with 0.5 px jitter: 6 px left places 30 px
            off the cable up to 3.5 px out, 10 px up to 3.3, and 1.3 px for the picks either way).

    Raises:
        ValueError: a bad trace, a crossing off the trace or with one visit, a knot index outside
            ``crossings``.
    """
    marks = _marks(trace, crossings)
    pts = np.asarray(trace, dtype=float)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    spans = []
    for i, kn in enumerate(knots):
        if isinstance(kn, KnotSpan):
            spans.append(kn)
            continue
        if not (0 <= kn.start <= kn.end < len(crossings)):
            raise ValueError(
                f"knots[{i}] spans crossings {kn.start}..{kn.end}, not in 0..{len(crossings) - 1}"
            )
        ends = []
        for j in (kn.start, kn.end):
            c = crossings[j]
            ends.append(c.arc if isinstance(c, TraceVisit) else _arc_of_index(cum, c.trace_index, j))
        spans.append(KnotSpan(float(ends[0]), float(ends[1])))
    return TraceContext(pts, marks, spans, tangent_window)


def trace_context_from_state(
    trace: np.ndarray, state: CableState, tangent_window: float = 10.0
) -> TraceContext:
    """The context of the cable of interest from its :class:`CableState` (its corrected crossings and
    the knots kept by the analysis)."""
    return trace_context(trace, state.crossings, state.analysis.knots, tangent_window)


def _knot_position(s: float, knots: Sequence[KnotSpan]) -> KnotPosition | None:
    if not knots:
        return None
    gaps = [max(k.start - s, 0.0, s - k.end) for k in knots]
    i = int(np.argmin(gaps))
    k = knots[i]
    if s < k.start:
        return KnotPosition(i, "before", k.start - s)
    if s > k.end:
        return KnotPosition(i, "after", s - k.end)
    width = k.end - k.start
    return KnotPosition(i, "inside", 0.0 if width <= 0 else (s - k.start) / width)


def parameterise(pixel: Sequence[float], ctx: TraceContext) -> PointParams:
    """Express ``pixel`` against the trace of ``ctx`` in every form at once.

    >>> ctx = TraceContext(np.array([[0.0, 0.0], [100.0, 0.0]]))
    >>> p = parameterise((30.0, 4.0), ctx)   # 30 px along, 4 px on the normal side (+y here)
    >>> round(p.arc, 6), tuple(round(v, 6) for v in p.offset), p.crossing_before
    (30.0, (0.0, 4.0), -1)
    """
    p = np.asarray(pixel, dtype=float).reshape(2)
    s = ctx.nearest_arc(p)
    t, n = ctx.frame_at(s)
    d = p - ctx.point_at(s)
    arcs = np.array([c.arc for c in ctx.crossings])
    k = int(np.searchsorted(arcs, s, side="right")) - 1
    bounds = np.concatenate([[0.0], arcs, [ctx.length]])
    lo, hi = bounds[k + 1], bounds[k + 2]
    frac = 0.0 if hi <= lo else float(np.clip((s - lo) / (hi - lo), 0.0, 1.0))
    return PointParams(
        arc=s,
        length=ctx.length,
        offset=(float(d @ t), float(d @ n)),
        crossing_before=k,
        crossing_fraction=frac,
        n_crossing_visits=len(arcs),
        knot=_knot_position(s, ctx.knots),
    )


def arc_on(params: PointParams, ctx: TraceContext, form: Form) -> float:
    """The arc length on ``ctx``'s trace that ``form`` of ``params`` names.

    ``arc`` and ``arc_from_end`` are absolute pixels from the start or the far end; ``arc_fraction``
    is the same fraction of the new length; ``crossing_fraction`` is the same fraction between the
    same two crossing visits (by index); ``knot`` is the same place relative to the knot of the same
    index: the same fraction of its span inside it, the same arc distance in pixels before or after it
    (the cable beyond a knot is as long however tight the knot is).

    Raises:
        ValueError: the form names a crossing visit or a knot the trace does not have, or is unknown.
    """
    if form == "arc":
        s = params.arc
    elif form == "arc_from_end":
        s = ctx.length - params.arc_from_end
    elif form == "arc_fraction":
        s = params.arc_fraction * ctx.length
    elif form == "crossing_fraction":
        k, m = params.crossing_before, len(ctx.crossings)
        if k >= m:
            raise ValueError(f"the point follows crossing visit {k}, but this trace has only {m} visits")
        bounds = [0.0, *(c.arc for c in ctx.crossings), ctx.length]
        s = bounds[k + 1] + params.crossing_fraction * (bounds[k + 2] - bounds[k + 1])
    elif form == "knot":
        kp = params.knot
        if kp is None:
            raise ValueError("the point was parameterised on a trace without knots")
        if kp.index >= len(ctx.knots):
            raise ValueError(f"the point is relative to knot {kp.index}, but this trace has {len(ctx.knots)}")
        span = ctx.knots[kp.index]
        if kp.where == "inside":
            s = span.start + kp.value * (span.end - span.start)
        elif kp.where == "before":
            s = span.start - kp.value
        else:
            s = span.end + kp.value
    else:
        raise ValueError(f"unknown form {form!r}; one of {', '.join(FORMS)}")
    return min(max(float(s), 0.0), ctx.length)


def reference_length(ctx: TraceContext, form: Form, knot: int = 0) -> float | None:
    """The stretch of the trace whose size ``form`` is relative to: the whole trace for
    ``arc_fraction``, the first to the last crossing visit for ``crossing_fraction`` (the whole trace
    with fewer than two visits), knot ``knot``'s span for ``knot``; ``None`` (absolute pixels) for
    ``arc`` and ``arc_from_end``. A lead or a tail of another length changes the trace's length but
    not the size of the loop or knot a place is made relative to, hence not the whole trace for those.
    """
    if form in ("arc", "arc_from_end"):
        return None
    if form == "crossing_fraction" and len(ctx.crossings) >= 2:
        width = ctx.crossings[-1].arc - ctx.crossings[0].arc
        return width if width > 0 else ctx.length
    if form == "knot" and knot < len(ctx.knots):
        width = ctx.knots[knot].end - ctx.knots[knot].start
        return width if width > 0 else ctx.length
    return ctx.length


def to_pixel(
    params: PointParams,
    ctx: TraceContext,
    form: Form,
    offset_scale: float = 1.0,
    flip_normal: bool = False,
) -> np.ndarray:
    """The pixel ``params`` names on ``ctx``'s trace: the point at :func:`arc_on`, plus the offset
    (times ``offset_scale``; its normal part negated with ``flip_normal``) in the frame there.

    >>> ctx = TraceContext(np.array([[0.0, 0.0], [100.0, 0.0]]))
    >>> to_pixel(parameterise((30.0, 4.0), ctx), ctx, "arc").round(6).tolist()
    [30.0, 4.0]
    """
    s = arc_on(params, ctx, form)
    t, n = ctx.frame_at(s)
    along, across = params.offset
    if flip_normal:
        across = -across
    return ctx.point_at(s) + offset_scale * (along * t + across * n)
