"""Knot diagrams from geometry: cable polylines in, crossings in trace order out.

The table plane is ``z = 0`` with ``z`` up, seen from above. A cable is a polyline ``(N, 3)``; its
diagram is the projection onto ``(x, y)`` with every pair of non-adjacent segments that cross in 2-D
recorded twice, once per strand, in the order met along the cable (the sequence ``X`` of the LTODO
appendix 7.3.2). Knot theory needs closed curves, so :func:`close_above` closes an open cable by an
imaginary arc above everything (appendix 7.3.1) and returns a *closed* diagram whose invariants
(:mod:`ltodo.topology.invariants`) say whether the cable is knotted.

Degenerate input (robustness). Exact coincidences are common in practice (pixel coordinates: a
vertex lying exactly on another segment, collinear overlapping runs, duplicated points, vertical
pieces of cable). Two steps make every configuration generic without changing the knot:

1. Plan points closer than ``1e-6`` of the drawing's extent to the start of their run are merged, so
   duplicated points and vertical pieces leave no zero-length segments (whose direction would be
   arbitrary). Their heights are kept: the segments on either side keep their own end heights.
2. The merged plan points get a deterministic pseudo-random offset of ``1e-9`` of the extent. A
   touching or overlapping configuration then becomes a generic one infinitely close to the input,
   with zero or two crossings where the cable merely touches itself, and a crossing exactly at a
   vertex is counted on exactly one of the two segments meeting there. Every side-of-line test of a
   point against a segment uses one formula on the same numbers, so neighbouring segment pairs never
   disagree.

Both are far below any physical scale (1 micrometre and 1 nm on a 1 m drawing); crossings are
reported at the given positions. The resulting code is checked to be planar (Euler's formula) and
the computation is repeated with another offset in the (never observed) case it is not.

Heights: a visit is over when its strand's height, interpolated linearly along the segment at the
crossing, is the larger. Equal heights (a cable lying flat, all ``z = 0``) are broken by the order
the cable would have been laid down: the later visit along the trace (or the later cable) is on top.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ltodo.topology.gauss import GaussCode, close_open_code, open_code_is_planar

_PERTURBATION = 1e-9  # random offset of every plan point, times the drawing's extent
_MERGE = 1e-6  # plan points closer than this (times the extent) to the previous one are merged


@dataclass(frozen=True)
class Visit:
    """One visit of a crossing along a cable: each physical crossing is visited twice.

    Attributes:
        crossing: crossing id, ``0..n-1``, numbered in order of first visit.
        over: this visit's strand passes over the other one.
        position: arc parameter along the cable: 3-D arc length from the cable's first point, in the
            input's length unit. On the closing arc of :func:`close_above` it continues past the cable's
            length by the 2-D distance travelled along the closing segment.
        xy: crossing point in the table plane (NaN when it is not known, see ``diagram_from_sequence``).
        heading: unit direction of travel in the table plane at the visit (NaN when not known); that
            of the segment as tested, i.e. the input direction to within the perturbation described
            above, so that it fixes the sign even where the input strands are exactly parallel.
        segment: index of the polyline point just before the crossing (``-1`` on the closing arc or
            when not known).
        z: interpolated height of this strand at the crossing (``inf`` on the arc closed above, NaN when
            not known).
        cable: index of the cable (``0`` for single-cable diagrams).
        closure: the visit lies on the imaginary closing arc, not on the cable.
    """

    crossing: int
    over: bool
    position: float
    xy: tuple[float, float]
    heading: tuple[float, float]
    segment: int = -1
    z: float = math.nan
    cable: int = 0
    closure: bool = False


@dataclass(frozen=True)
class Diagram:
    """A knot diagram of one cable: visits in trace order and the sign of every crossing.

    Attributes:
        visits: the ``2n`` visits in trace order; each crossing id occurs twice, once over, once under.
        signs: sign of each crossing by id, ``+1`` right-handed, ``-1`` left-handed:
            ``sign(cross(heading_over, heading_under))`` seen from above.
        closed: the curve is closed (a closed polyline, or an open cable closed above); only closed
            diagrams are knots and have invariants. For an open cable the visits are those of the
            cable alone.
        labels: the caller's crossing id of each crossing (from ``diagram_from_sequence``); ``None``
            for crossings added when closing.
    """

    visits: tuple[Visit, ...]
    signs: tuple[int, ...]
    closed: bool
    labels: tuple[int | str | None, ...] = ()

    @property
    def n_crossings(self) -> int:
        return len(self.signs)

    @property
    def writhe(self) -> int:
        return sum(self.signs)

    def gauss_code(self) -> GaussCode:
        """The signed Gauss code (all the invariants need); only for closed diagrams.

        Raises:
            ValueError: if the diagram is open (close it with :func:`close_above` first).
        """
        if not self.closed:
            raise ValueError("an open cable is not a knot: close it first (close_above or closure='above')")
        return GaussCode(
            tuple(v.crossing for v in self.visits), tuple(v.over for v in self.visits), self.signs
        )

    def sequence(self) -> list[dict[str, object]]:
        """The visits as ``{"id", "over", "heading", "xy", "position"}`` records (the CLI format)."""
        return [
            {
                "id": v.crossing,
                "over": v.over,
                "heading": list(v.heading),
                "xy": list(v.xy),
                "position": v.position,
            }
            for v in self.visits
        ]


@dataclass(frozen=True)
class LinkDiagram:
    """Crossings of several cables, within and between cables.

    Attributes:
        cables: per cable, its visits in trace order (``Visit.cable`` is the cable index).
        signs: sign of each crossing by id; ids are global over all cables, numbered by first visit
            taking the cables in order.
    """

    cables: tuple[tuple[Visit, ...], ...]
    signs: tuple[int, ...]

    @property
    def n_crossings(self) -> int:
        return len(self.signs)

    def between(self, a: int, b: int) -> list[int]:
        """Ids of the crossings between cable ``a`` and cable ``b`` (``a == b``: self-crossings)."""
        seen: dict[int, set[int]] = {}
        for ci, visits in enumerate(self.cables):
            for v in visits:
                seen.setdefault(v.crossing, set()).add(ci)
        return sorted(c for c, s in seen.items() if s == {a, b})

    def cable_diagram(self, index: int) -> Diagram:
        """The open diagram of one cable alone (its self-crossings, renumbered)."""
        own = set(self.between(index, index))
        visits = [v for v in self.cables[index] if v.crossing in own]
        return _renumber(visits, self.signs, closed=False)


# geometry ----------------------------------------------------------------------------------------


def _check_points(points: np.ndarray, name: str = "points", dims: int = 3) -> np.ndarray:
    """``points`` as a float ``(N, dims)`` array with N >= 2 and finite values, or a ValueError
    that names ``name`` and what is wrong."""
    arr = np.asarray(points)
    if arr.dtype == object or not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{name} must be a numeric array of shape (N, {dims}), got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != dims:
        raise ValueError(f"{name} must have shape (N, {dims}), got {arr.shape}")
    if arr.shape[0] < 2:
        raise ValueError(f"{name} needs at least 2 points, got {arr.shape[0]}")
    arr = arr.astype(float)
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0][0])
        raise ValueError(f"{name} has a NaN or infinite coordinate (first at point {bad})")
    return arr


@dataclass
class _Segments:
    """The segments of a drawing that have a length in plan, flattened over cables."""

    a_xy: np.ndarray  # (M, 2) start in plan, as given (for reporting)
    b_xy: np.ndarray  # (M, 2) end in plan
    a_plan: np.ndarray  # (M, 2) start in plan after merging near-coincident points (for the tests)
    b_plan: np.ndarray
    za: np.ndarray  # (M,) heights; +inf on segments closed above
    zb: np.ndarray
    cable: np.ndarray  # (M,) cable index
    local: np.ndarray  # (M,) index along its cable (the point just before); -1 on the closing arc
    start_len: np.ndarray  # (M,) arc length at the segment start
    length: np.ndarray  # (M,) length used for positions (3-D, or 2-D on the closing arc)
    above: np.ndarray  # (M,) bool: imaginary segment above everything
    nxt: np.ndarray  # (M,) the segment that follows (sharing its end point in plan), -1: none
    prv: np.ndarray  # (M,) the segment before


def _merge_plan_points(xy: np.ndarray, tol: float, closed: bool) -> np.ndarray:
    """Plan positions with every point closer than ``tol`` to the start of its run moved onto it.

    A vertical piece of cable (equal ``x, y``) or a duplicated point gives a segment of zero length in
    plan, whose direction a perturbation would make up at random; merging such runs (and runs of
    steps shorter than ``tol``) first leaves only segments much longer than the perturbation.
    """
    plan = xy.copy()
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    for i in (np.flatnonzero(step < tol) + 1).tolist():
        if np.hypot(*(xy[i] - plan[i - 1])) < tol:
            plan[i] = plan[i - 1]
    if closed and len(plan) > 1 and np.hypot(*(plan[-1] - plan[0])) < tol:
        last = plan[-1].copy()
        k = len(plan) - 1
        while k > 0 and np.array_equal(plan[k], last):
            plan[k] = plan[0]
            k -= 1
    return plan


def _build_segments(cables: Sequence[np.ndarray], closing: Sequence[str]) -> _Segments:
    """``closing[i]``: ``"open"``, ``"closed"`` (last point joins the first) or ``"above"``."""
    every = np.concatenate([c[:, :2] for c in cables])
    extent = float(np.max(every.max(axis=0) - every.min(axis=0)))
    tol = extent * _MERGE
    parts: dict[str, list[np.ndarray]] = {k: [] for k in _Segments.__dataclass_fields__}
    offset = 0
    for ci, (pts, mode) in enumerate(zip(cables, closing, strict=True)):
        ring = mode != "open"
        plan = _merge_plan_points(pts[:, :2], tol, ring)
        i0 = np.arange(len(pts) if ring else len(pts) - 1)
        i1 = (i0 + 1) % len(pts)
        start, end = pts[i0], pts[i1]
        length = np.linalg.norm(end - start, axis=1)
        above = np.zeros(len(i0), dtype=bool)
        za, zb = start[:, 2].copy(), end[:, 2].copy()
        if mode == "above":
            above[-1] = True
            za[-1] = zb[-1] = np.inf
            length[-1] = float(np.linalg.norm(end[-1, :2] - start[-1, :2]))
        starts_len = np.concatenate([[0.0], np.cumsum(length)[:-1]])
        keep = np.flatnonzero(np.any(plan[i0] != plan[i1], axis=1))
        m = len(keep)
        nxt = np.arange(1, m + 1)
        prv = np.arange(-1, m - 1)
        if ring and m:
            nxt[-1], prv[0] = 0, m - 1
        else:
            nxt[-1:] = -1
        parts["a_xy"].append(start[keep, :2])
        parts["b_xy"].append(end[keep, :2])
        parts["a_plan"].append(plan[i0[keep]])
        parts["b_plan"].append(plan[i1[keep]])
        parts["za"].append(za[keep])
        parts["zb"].append(zb[keep])
        parts["cable"].append(np.full(m, ci))
        parts["local"].append(np.where(above[keep], -1, i0[keep]))
        parts["start_len"].append(starts_len[keep])
        parts["length"].append(length[keep])
        parts["above"].append(above[keep])
        parts["nxt"].append(np.where(nxt >= 0, nxt + offset, -1))
        parts["prv"].append(np.where(prv >= 0, prv + offset, -1))
        offset += m
    return _Segments(**{k: np.concatenate(v) for k, v in parts.items()})


def _candidate_pairs(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs ``i < j`` (as segment ids) whose bounding boxes overlap: sort-and-sweep along x."""
    m = len(a)
    xmin = np.minimum(a[:, 0], b[:, 0])
    xmax = np.maximum(a[:, 0], b[:, 0])
    order = np.argsort(xmin, kind="stable")
    xs = xmin[order]
    hi = np.searchsorted(xs, xmax[order], side="right")
    counts = np.maximum(hi - np.arange(m) - 1, 0)
    total = int(counts.sum())
    p = np.repeat(np.arange(m), counts)
    first = np.cumsum(counts) - counts
    q = p + 1 + (np.arange(total) - np.repeat(first, counts))
    i, j = order[p], order[q]
    ymin = np.minimum(a[:, 1], b[:, 1])
    ymax = np.maximum(a[:, 1], b[:, 1])
    keep = (ymin[i] <= ymax[j]) & (ymin[j] <= ymax[i])
    i, j = i[keep], j[keep]
    return np.minimum(i, j), np.maximum(i, j)


@dataclass
class _RawCrossing:
    seg: np.ndarray  # (K, 2) segment ids of the two strands
    par: np.ndarray  # (K, 2) parameters along them in [0, 1]
    direction: np.ndarray  # (M, 2) perturbed direction of every segment (what was tested)


def _intersections(seg: _Segments, seed: int) -> _RawCrossing | None:
    """Proper crossings of non-adjacent segments after perturbation; None if a test came out zero."""
    if len(seg.a_plan) < 2:
        empty = np.zeros((0, 2))
        return _RawCrossing(seg=empty.astype(int), par=empty, direction=seg.b_plan - seg.a_plan)
    span = np.concatenate([seg.a_plan, seg.b_plan])
    centre = 0.5 * (span.max(axis=0) + span.min(axis=0))
    scale = float(np.max(span.max(axis=0) - span.min(axis=0))) * _PERTURBATION
    # perturb the distinct points: segment ends that are the same input point move together
    rng = np.random.default_rng(seed)
    jitter_a = rng.standard_normal(seg.a_plan.shape) * scale
    jitter_b = jitter_a[np.where(seg.nxt >= 0, seg.nxt, 0)]
    # a segment's end is the next segment's start; where there is no next segment use its own draw
    lone = seg.nxt < 0
    jitter_b[lone] = rng.standard_normal((int(lone.sum()), 2)) * scale
    a = seg.a_plan - centre + jitter_a
    b = seg.b_plan - centre + jitter_b
    i, j = _candidate_pairs(a, b)
    adjacent = (seg.nxt[i] == j) | (seg.prv[i] == j)
    i, j = i[~adjacent], j[~adjacent]
    d_i = b[i] - a[i]
    d_j = b[j] - a[j]

    def side(d: np.ndarray, origin: np.ndarray, point: np.ndarray) -> np.ndarray:
        rel = point - origin
        return d[:, 0] * rel[:, 1] - d[:, 1] * rel[:, 0]

    o1 = side(d_i, a[i], a[j])
    o2 = side(d_i, a[i], b[j])
    o3 = side(d_j, a[j], a[i])
    o4 = side(d_j, a[j], b[i])
    if np.any(o1 == 0) or np.any(o2 == 0) or np.any(o3 == 0) or np.any(o4 == 0):
        return None
    hit = ((o1 > 0) != (o2 > 0)) & ((o3 > 0) != (o4 > 0))
    i, j = i[hit], j[hit]
    s = o3[hit] / (o3[hit] - o4[hit])
    t = o1[hit] / (o1[hit] - o2[hit])
    return _RawCrossing(seg=np.stack([i, j], axis=1), par=np.stack([s, t], axis=1), direction=b - a)


def _diagram_from_raw(
    seg: _Segments, raw: _RawCrossing, n_cables: int
) -> tuple[list[list[Visit]], list[int]]:
    """Visits per cable in trace order and the sign of every crossing."""
    k = len(raw.seg)
    ids = raw.seg.reshape(-1)
    par = raw.par.reshape(-1)
    xy = seg.a_xy[ids] + par[:, None] * (seg.b_xy[ids] - seg.a_xy[ids])
    with np.errstate(invalid="ignore"):
        z = np.where(seg.above[ids], np.inf, seg.za[ids] + par * (seg.zb[ids] - seg.za[ids]))
    # headings of the segments as tested (after the perturbation): they fix the sign, also where the
    # input strands are exactly parallel (collinear overlaps), so a sequence built from them
    # reproduces the diagram
    tested = raw.direction[ids]
    heading = tested / np.linalg.norm(tested, axis=1)[:, None]
    pos = seg.start_len[ids] + par * seg.length[ids]
    cab = seg.cable[ids]
    # trace key (segments are numbered along each cable, cables in order): later is on top on a tie
    order_key = ids + par
    z2 = z.reshape(k, 2)
    key2 = order_key.reshape(k, 2)
    first_over = np.where(z2[:, 0] == z2[:, 1], key2[:, 0] > key2[:, 1], z2[:, 0] > z2[:, 1])
    over = np.stack([first_over, ~first_over], axis=1).reshape(-1)
    # sign from the directions that were tested (the perturbed ones), so it always matches the
    # crossing decisions even where a segment is vertical
    h2 = tested.reshape(k, 2, 2)
    h_over = np.where(first_over[:, None], h2[:, 0], h2[:, 1])
    h_under = np.where(first_over[:, None], h2[:, 1], h2[:, 0])
    cross = h_over[:, 0] * h_under[:, 1] - h_over[:, 1] * h_under[:, 0]
    sign = np.where(cross > 0, 1, -1)
    # visits sorted along each cable
    raw_id = np.repeat(np.arange(k), 2)
    sort_key = np.lexsort((par, ids))  # segment ids grow along each cable
    per_cable: list[list[tuple[int, int]]] = [[] for _ in range(n_cables)]
    for v in sort_key:
        per_cable[int(cab[v])].append((int(raw_id[v]), int(v)))
    new_id: dict[int, int] = {}
    for visits in per_cable:
        for rid, _ in visits:
            if rid not in new_id:
                new_id[rid] = len(new_id)
    signs = [0] * k
    for rid, nid in new_id.items():
        signs[nid] = int(sign[rid])
    out: list[list[Visit]] = []
    for visits in per_cable:
        row = []
        for rid, v in visits:
            sid = int(ids[v])
            row.append(
                Visit(
                    crossing=new_id[rid],
                    over=bool(over[v]),
                    position=float(pos[v]),
                    xy=(float(xy[v, 0]), float(xy[v, 1])),
                    heading=(float(heading[v, 0]), float(heading[v, 1])),
                    segment=int(seg.local[sid]),
                    z=float(z[v]),
                    cable=int(cab[v]),
                    closure=bool(seg.above[sid]),
                )
            )
        out.append(row)
    return out, signs


def _crossings(cables: Sequence[np.ndarray], closing: Sequence[str]) -> tuple[list[list[Visit]], list[int]]:
    seg = _build_segments(cables, closing)
    for attempt in range(4):
        raw = _intersections(seg, seed=attempt)
        if raw is None:
            continue
        visits, signs = _diagram_from_raw(seg, raw, len(cables))
        if _consistent(visits, signs, closing):
            return visits, signs
    raise ValueError("could not resolve the crossings of a degenerate drawing into a planar diagram")


def _consistent(visits: list[list[Visit]], signs: list[int], closing: Sequence[str]) -> bool:
    """Planarity check of each single closed cable (the multi-cable case is not checked)."""
    if len(visits) != 1:
        return True
    (row,) = visits
    crossing = tuple(v.crossing for v in row)
    over = tuple(v.over for v in row)
    if closing[0] == "open":
        return open_code_is_planar(crossing, over, signs)
    return GaussCode(crossing, over, tuple(signs)).is_planar()


def _renumber(visits: Sequence[Visit], all_signs: Sequence[int], closed: bool) -> Diagram:
    new_id: dict[int, int] = {}
    for v in visits:
        if v.crossing not in new_id:
            new_id[v.crossing] = len(new_id)
    signs = [0] * len(new_id)
    for old, new in new_id.items():
        signs[new] = all_signs[old]
    out = tuple(
        Visit(new_id[v.crossing], v.over, v.position, v.xy, v.heading, v.segment, v.z, v.cable, v.closure)
        for v in visits
    )
    return Diagram(out, tuple(signs), closed, tuple(range(len(signs))))


def crossings_from_polyline(points: np.ndarray, closed: bool = False) -> Diagram:
    """The knot diagram of one cable: every crossing of its projection, in trace order.

    Args:
        points: ``(N, 3)`` polyline, ``z`` up; consecutive points are joined by straight segments.
        closed: join the last point back to the first (a closed curve, e.g. a parametric knot).
            An open cable gives an open diagram; use :func:`close_above` to get a knot from it.

    Segments that share a point are never tested against each other, so N points give at most
    ``N - 1`` (open) or ``N`` (closed) segments and every reported crossing is a proper crossing of
    two non-adjacent segments. Runs in O(N log N + K) with K bounding-box overlaps.

    >>> t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    >>> loop = np.stack([np.sin(2 * t), np.sin(t), np.cos(t)], axis=1)   # a figure "8" in plan
    >>> crossings_from_polyline(loop, closed=True).n_crossings
    1
    """
    pts = _check_points(points)
    if closed and len(pts) < 3:
        raise ValueError(f"a closed polyline needs at least 3 points, got {len(pts)}")
    visits, signs = _crossings([pts], ["closed" if closed else "open"])
    return Diagram(tuple(visits[0]), tuple(signs), closed, tuple(range(len(signs))))


def close_above(points: np.ndarray) -> Diagram:
    """The closed knot diagram of an open cable joined end to start by an arc above everything.

    The closing arc rises from the last point, passes above the whole drawing and comes down on the
    first point (appendix 7.3.1). In projection it is the straight segment from the last point to
    the first, over every strand it crosses. Its visits have ``closure=True`` and ``z = inf``.

    >>> straight = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    >>> close_above(straight).n_crossings
    0
    """
    pts = _check_points(points)
    visits, signs = _crossings([pts], ["above"])
    return Diagram(tuple(visits[0]), tuple(signs), True, tuple(range(len(signs))))


def crossings_from_polylines(polylines: Sequence[np.ndarray], closed: bool = False) -> LinkDiagram:
    """Crossings of several cables: each cable's self-crossings and the crossings between cables.

    Args:
        polylines: one ``(N_i, 3)`` array per cable.
        closed: treat every cable as a closed curve.

    Height ties between cables are broken by laying order: a higher cable index is on top.
    """
    if isinstance(polylines, np.ndarray) or not len(polylines):
        raise ValueError("polylines must be a non-empty sequence of (N, 3) arrays")
    cables = [_check_points(p, f"polylines[{i}]") for i, p in enumerate(polylines)]
    visits, signs = _crossings(cables, ["closed" if closed else "open"] * len(cables))
    return LinkDiagram(tuple(tuple(v) for v in visits), tuple(signs))


# crossing sequences ------------------------------------------------------------------------------


def _vector(record: Mapping[str, object], key: str, index: int) -> tuple[float, float]:
    if key not in record:
        raise ValueError(f"visit {index}: missing field {key!r}")
    value = record[key]
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"visit {index}: {key!r} must be two numbers, got {value!r}") from None
    if arr.shape != (2,):
        raise ValueError(f"visit {index}: {key!r} must be two numbers, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"visit {index}: {key!r} has a NaN or infinite value: {value!r}")
    return float(arr[0]), float(arr[1])


def diagram_from_sequence(visits: Sequence[Mapping[str, object]], closure: str = "above") -> Diagram:
    """A closed diagram from a crossing sequence ``[{"id", "over", "heading", "xy"}, ...]`` in trace order.

    This is the ``ltodo topology --input`` format: each ``id`` (int or str) appears exactly twice, once
    with ``over`` true and once false; ``heading`` is the direction of travel at the visit and ``xy``
    the crossing point (two numbers each). An optional ``position`` (arc parameter) is kept; it
    defaults to the visit's index. The crossing's sign comes from the two headings and which is over.

    Args:
        closure: ``"above"`` (default): the sequence is that of an *open* cable, closed by an arc above
            everything. The route of that arc is found from the planar structure the signs define,
            so no endpoint geometry is needed; its new crossings get NaN ``xy``/``heading``/``z``,
            ``segment = -1``, label ``None``, and their over visits ``closure=True``. A sequence that
            is already a closed diagram gets no new crossings this way, so "above" is always safe.
            ``"none"``: the sequence already describes the closed curve (last visit joins the first).

    Raises:
        ValueError: on a missing field, NaN, an id not met exactly twice, a crossing met over (or
            under) twice, parallel headings at a crossing, or a sequence that cannot be drawn in
            the plane.
    """
    if closure not in ("above", "none"):
        raise ValueError(f"closure must be 'above' or 'none', got {closure!r}")
    if isinstance(visits, (str, bytes, Mapping)) or not isinstance(visits, Sequence):
        raise ValueError("visits must be a sequence of {'id', 'over', 'heading', 'xy'} records")
    ids: list[int | str] = []
    overs: list[bool] = []
    headings: list[tuple[float, float]] = []
    points: list[tuple[float, float]] = []
    positions: list[float] = []
    for k, rec in enumerate(visits):
        if not isinstance(rec, Mapping):
            raise ValueError(
                f"visit {k}: expected a mapping with id/over/heading/xy, got {type(rec).__name__}"
            )
        for key in ("id", "over", "heading", "xy"):
            if key not in rec:
                raise ValueError(f"visit {k}: missing field {key!r}")
        cid = rec["id"]
        if isinstance(cid, np.integer):
            cid = int(cid)
        if isinstance(cid, bool) or not isinstance(cid, (int, str)):
            raise ValueError(f"visit {k}: 'id' must be an int or a str, got {cid!r}")
        flag = rec["over"]
        if not isinstance(flag, (bool, np.bool_)):
            raise ValueError(f"visit {k}: 'over' must be true or false, got {flag!r}")
        heading = _vector(rec, "heading", k)
        if math.hypot(*heading) == 0:
            raise ValueError(f"visit {k}: 'heading' is the zero vector")
        ids.append(cid)
        overs.append(bool(flag))
        headings.append(heading)
        points.append(_vector(rec, "xy", k))
        pos = rec.get("position", float(k))
        if isinstance(pos, bool) or not isinstance(pos, (int, float)) or not math.isfinite(pos):
            raise ValueError(f"visit {k}: 'position' must be a finite number, got {pos!r}")
        positions.append(float(pos))
    where: dict[int | str, list[int]] = {}
    for k, cid in enumerate(ids):
        where.setdefault(cid, []).append(k)
    for cid, ks in where.items():
        if len(ks) != 2:
            raise ValueError(
                f"crossing id {cid!r} occurs {len(ks)} times (visits {ks}); every id must occur twice"
            )
        a, b = ks
        if overs[a] == overs[b]:
            kind = "over" if overs[a] else "under"
            raise ValueError(
                f"crossing id {cid!r}: both visits ({a}, {b}) are {kind}; one must be over, one under"
            )
    order = list(dict.fromkeys(ids))
    number = {cid: i for i, cid in enumerate(order)}
    signs: list[int] = []
    for cid in order:
        a, b = where[cid]
        ko, ku = (a, b) if overs[a] else (b, a)
        ho, hu = headings[ko], headings[ku]
        cross = ho[0] * hu[1] - ho[1] * hu[0]
        if abs(cross) <= 1e-12 * math.hypot(*ho) * math.hypot(*hu):
            raise ValueError(f"crossing id {cid!r}: the two headings are parallel, so its sign is undefined")
        signs.append(1 if cross > 0 else -1)
    crossing = tuple(number[c] for c in ids)
    unit = [(h[0] / math.hypot(*h), h[1] / math.hypot(*h)) for h in headings]
    base = [Visit(number[ids[k]], overs[k], positions[k], points[k], unit[k], -1) for k in range(len(ids))]
    if closure == "none":
        code = GaussCode(crossing, tuple(overs), tuple(signs))
        if not code.is_planar():
            raise ValueError(
                "the crossing sequence is not a planar closed diagram; "
                "if it is an open cable use closure='above'"
            )
        return Diagram(tuple(base), tuple(signs), True, tuple(order))
    code, origin = close_open_code(crossing, tuple(overs), tuple(signs))
    nan2 = (math.nan, math.nan)
    end = positions[-1] if positions else 0.0
    out: list[Visit] = []
    for k, src in enumerate(origin):
        if src >= 0:
            out.append(base[src])
        else:
            on_arc = code.over[k]
            out.append(
                Visit(
                    code.crossing[k],
                    bool(on_arc),
                    end if on_arc else math.nan,
                    nan2,
                    nan2,
                    -1,
                    closure=on_arc,
                )
            )
    labels = tuple(order) + (None,) * (code.n - len(order))
    return Diagram(tuple(out), code.signs, True, labels)
