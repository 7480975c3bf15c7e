"""Crossings of 2-D cable traces (ordered pixel polylines), within and between cables.

A trace is an ``(N, 2)`` array of pixels in trace order, consecutive points joined by straight
segments. Every crossing of two non-adjacent segments is found (of one trace with itself, or of two
traces) and reported at both of its visits: the two :class:`TraceVisit` share an ``id`` and each
carries its own heading, fractional trace index and pixel. Over/under is *not* decided here: it comes
later from a classifier, as one probability per visit (:func:`with_probabilities`, then
:func:`ltodo.topology.correction.correct_crossings`).

Robustness:

* Geometry is the exact segment-intersection test of
  :func:`ltodo.topology.diagram.crossings_from_polylines`: segments sharing a point are never tested,
  and a deterministic sub-nanometre perturbation makes every degenerate case generic, so a crossing
  exactly at a vertex is counted once (not zero or two times), collinear or near-parallel overlaps
  give zero or two crossings (never a spurious odd count), and inserting extra points along the same
  segments (re-sampling the polyline) changes nothing.
* A trace that wiggles where two strands meet can cross the other strand several times within a few
  pixels. Crossings between the *same two strands* (chained: points within ``merge_distance`` of
  each other and both visits within ``2 * merge_distance`` of each other's along their traces) are
  one cluster: an odd cluster is one physical crossing (kept at its median member), an even cluster
  is a touch and is dropped (two crossings that close form a Reidemeister II bigon, which a real
  cable cannot make with opposite over/under). A cluster is only merged when its visits are
  consecutive along both strands and met in the same or reverse order (a chain of bigons). Distinct
  strands meeting near one point (a triple point) are not merged.
* A self-crossing whose loop (the trace between its two visits) never gets farther than
  ``min_loop_radius`` from the crossing is a loop smaller than a cable is wide, i.e. tracing noise;
  it is dropped. It is a Reidemeister I loop only if nothing else crosses it, so the rule is applied
  only to loops no other crossing falls inside (by trace index), and nested noise loops go from the
  inside out.
* Each of these two cleaning steps is kept only if every cable's remaining self-crossings still
  form a drawable (planar) open crossing sequence (checked without over/under: the first visit is
  taken as over and the signs follow); otherwise that step is skipped, so the output is always a
  valid diagram of the traced drawing. Orders along a trace are the exact orders of the geometry,
  also where two crossings are closer than floating-point resolution of the trace index.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from ltodo.topology.diagram import _check_points, crossings_from_polylines
from ltodo.topology.gauss import open_code_is_planar


@dataclass(frozen=True)
class CrossingParameters:
    """Tolerances of crossing extraction, in pixels.

    Attributes:
        merge_distance: crossings of the same two strands closer than this (in the image and along both
            traces) are one physical crossing or a touch. 3 px is about a third of a cable's width in
            the 1032x772 overhead images; the trace's step is about 4 px after spline resampling.
        min_loop_radius: self-crossings whose loop stays within this distance of the crossing are
            dropped as noise (a real loop goes round a cable, so it reaches farther than about a cable
            width from its crossing; 5 px).
    """

    merge_distance: float = 3.0
    min_loop_radius: float = 5.0


@dataclass(frozen=True)
class TraceVisit:
    """One visit of a crossing along a trace.

    Attributes:
        id: physical crossing id, numbered ``0..n-1`` by first visit taking the traces in order; the
            other visit of the same crossing has the same id.
        cable: index of the trace this visit lies on.
        other_cable: index of the trace of the other visit (equal to ``cable`` for a self-crossing).
        index: fractional trace index ``k + t``: on the segment from point ``k`` to ``k + 1`` at
            fraction ``t`` in ``[0, 1)``.
        xy: crossing pixel ``(x, y)`` (the same for both visits).
        heading: unit direction of travel of this visit's trace at the crossing.
        arc: arc length along the trace from its first point to the visit, pixels.
        p_over: the classifier's probability that this visit is over (``None`` until known).
    """

    id: int
    cable: int
    other_cable: int
    index: float
    xy: tuple[float, float]
    heading: tuple[float, float]
    arc: float
    p_over: float | None = None

    @property
    def segment(self) -> int:
        """Index of the trace point just before the crossing (the proto's ``trace_index``)."""
        return int(math.floor(self.index))


def _check_trace(trace: np.ndarray, name: str) -> np.ndarray:
    return _check_points(trace, name, dims=2)


def _merge_clusters(raw: list[list[dict]], tol: float) -> list[list[dict]]:
    """Union crossings of the same strand pair closer than ``tol``; keep the median of odd clusters.

    A cluster is only merged when its members are consecutive along both strands (no other visit in
    between) and met in the same or the reverse order along both, so that what is removed is a
    chain of Reidemeister II bigons."""
    n = len(raw)
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for p in range(n):
        a1, b1 = raw[p]
        for q in range(p + 1, n):
            a2, b2 = raw[q]
            if (a1["cable"], b1["cable"]) != (a2["cable"], b2["cable"]):
                continue
            if math.dist(a1["xy"], a2["xy"]) > tol:
                continue
            if abs(a1["arc"] - a2["arc"]) <= 2 * tol + 1e-9 and abs(b1["arc"] - b2["arc"]) <= 2 * tol + 1e-9:
                parent[find(p)] = find(q)
    clusters: dict[int, list[int]] = {}
    for p in range(n):
        clusters.setdefault(find(p), []).append(p)
    by_cable: dict[int, np.ndarray] = {}
    for c in {v["cable"] for pair in raw for v in pair}:
        by_cable[c] = np.sort([v["rank"] for pair in raw for v in pair if v["cable"] == c])

    def consecutive(vs: list[dict]) -> bool:
        idx = by_cable[vs[0]["cable"]]
        lo, hi = min(v["rank"] for v in vs), max(v["rank"] for v in vs)
        between = np.searchsorted(idx, hi, side="right") - np.searchsorted(idx, lo)
        return int(between) == len(vs)

    kept = []
    for members in clusters.values():
        if len(members) == 1:
            kept.append(raw[members[0]])
            continue
        members.sort(key=lambda m: raw[m][0]["rank"])
        first = [raw[m][0] for m in members]
        second = [raw[m][1] for m in members]
        order = np.diff([v["rank"] for v in second])
        monotone = bool(np.all(order > 0) or np.all(order < 0))
        if not (monotone and consecutive(first) and consecutive(second)):
            kept += [raw[m] for m in members]
            continue
        if len(members) % 2:
            kept.append(raw[members[len(members) // 2]])
    return kept


def _planar(pairs: list[list[dict]], n_cables: int) -> bool:
    """Every cable's self-crossings form a drawable open crossing sequence (a geometric check that
    needs no over/under: the first visit is taken as over and the signs follow)."""
    for c in range(n_cables):
        rows = []
        signs: dict[int, int] = {}
        for pid, (a, b) in enumerate(pairs):
            if a["cable"] == b["cable"] == c:
                rows += [(a["rank"], pid), (b["rank"], pid)]
                cross = a["heading"][0] * b["heading"][1] - a["heading"][1] * b["heading"][0]
                signs[pid] = 1 if cross >= 0 else -1
        rows.sort()
        number: dict[int, int] = {}
        for _, pid in rows:
            number.setdefault(pid, len(number))
        seen: set[int] = set()
        over = []
        for _, pid in rows:
            over.append(pid not in seen)
            seen.add(pid)
        ordered = [signs[pid] for pid in sorted(number, key=number.get)]
        if not open_code_is_planar([number[pid] for _, pid in rows], over, ordered):
            return False
    return True


def _mid(a: dict, b: dict) -> tuple[float, float]:
    return (0.5 * (a["xy"][0] + b["xy"][0]), 0.5 * (a["xy"][1] + b["xy"][1]))


def _drop_noise_loops(pairs: list[list[dict]], arrs: list[np.ndarray], radius: float) -> list[list[dict]]:
    """Drop self-crossings whose loop stays within ``radius`` of the crossing and holds no other
    visit, repeatedly (so nested tiny loops go from the inside out)."""
    if radius <= 0:
        return pairs
    alive = list(pairs)
    while True:
        on_cable: dict[int, list[float]] = {}
        for a, b in alive:
            on_cable.setdefault(a["cable"], []).append(a["rank"])
            on_cable.setdefault(b["cable"], []).append(b["rank"])
        sorted_idx = {c: np.sort(v) for c, v in on_cable.items()}
        keep, dropped = [], False
        for a, b in alive:
            if a["cable"] == b["cable"]:
                idx = sorted_idx[a["cable"]]
                inside = np.searchsorted(idx, b["rank"]) - np.searchsorted(idx, a["rank"], side="right")
                if inside == 0:
                    pts = arrs[a["cable"]][math.ceil(a["index"]) : math.floor(b["index"]) + 1]
                    reach = float(np.max(np.hypot(*(pts - np.asarray(a["xy"])).T))) if len(pts) else 0.0
                    if reach < radius:
                        dropped = True
                        continue
            keep.append([a, b])
        if not dropped:
            return keep
        alive = keep


def crossings_from_traces(
    traces: Sequence[np.ndarray], params: CrossingParameters | None = None
) -> tuple[tuple[TraceVisit, ...], ...]:
    """All crossings of several traced cables: per trace, its visits in trace order.

    Args:
        traces: one ``(N_i, 2)`` pixel polyline per cable, in trace order.
        params: tolerances (:class:`CrossingParameters` defaults when ``None``).

    Returns:
        One tuple of :class:`TraceVisit` per trace, sorted by trace index. A self-crossing has both
        visits in its trace's tuple; a crossing of traces ``a`` and ``b`` has one visit in each.

    Raises:
        ValueError: on an empty list, a trace of the wrong shape, fewer than 2 points, or NaN.

    >>> x = np.array([[0.0, 0], [100, 100], [100, 0], [0, 100]])   # a "Z" closing into a crossing
    >>> [(v.id, round(v.index, 2)) for v in crossings_from_traces([x])[0]]
    [(0, 0.5), (0, 2.5)]
    """
    params = params or CrossingParameters()
    if isinstance(traces, np.ndarray) or not len(traces):
        raise ValueError("traces must be a non-empty sequence of (N, 2) arrays")
    arrs = [_check_trace(t, f"traces[{i}]") for i, t in enumerate(traces)]
    cum = []
    for a in arrs:
        step = np.linalg.norm(np.diff(a, axis=0), axis=1)
        cum.append(np.concatenate([[0.0], np.cumsum(step)]))
    link = crossings_from_polylines([np.column_stack([a, np.zeros(len(a))]) for a in arrs])
    visits: dict[int, list[dict]] = {}
    for ci, row in enumerate(link.cables):
        for rank, v in enumerate(row):
            k = v.segment
            seg_len = cum[ci][k + 1] - cum[ci][k]
            t = 0.0 if seg_len <= 0 else min(max((v.position - cum[ci][k]) / seg_len, 0.0), 1.0 - 1e-12)
            visits.setdefault(v.crossing, []).append(
                {
                    "cable": ci,
                    "rank": rank,  # position along the trace: exact order, even where indices tie
                    "index": k + t,
                    "arc": float(v.position),
                    "xy": v.xy,
                    "heading": v.heading,
                }
            )
    pairs = []
    for pair in visits.values():
        pair.sort(key=lambda d: (d["cable"], d["rank"]))
        pairs.append(pair)
    pairs = [[{**a, "xy": _mid(a, b)}, {**b, "xy": _mid(a, b)}] for a, b in pairs]
    # each cleaning step must leave a drawable sequence; a step that would not is skipped
    kept = pairs
    for step in (
        lambda ps: _drop_noise_loops(ps, arrs, params.min_loop_radius),
        lambda ps: _merge_clusters(ps, params.merge_distance),
    ):
        cleaned = step(kept)
        if len(cleaned) == len(kept) or _planar(cleaned, len(arrs)):
            kept = cleaned
    per_cable: list[list[tuple[float, dict, int]]] = [[] for _ in arrs]
    for pair_id, (a, b) in enumerate(kept):
        for this, other in ((a, b), (b, a)):
            per_cable[this["cable"]].append((this["rank"], {**this, "other": other["cable"]}, pair_id))
    # ids by first visit, traces in order
    number: dict[int, int] = {}
    for row in per_cable:
        row.sort(key=lambda r: r[0])
        for _, _, pid in row:
            number.setdefault(pid, len(number))
    out = []
    for row in per_cable:
        out.append(
            tuple(
                TraceVisit(
                    id=number[pid],
                    cable=d["cable"],
                    other_cable=d["other"],
                    index=float(d["index"]),
                    xy=(float(d["xy"][0]), float(d["xy"][1])),
                    heading=(float(d["heading"][0]), float(d["heading"][1])),
                    arc=float(d["arc"]),
                )
                for _, d, pid in row
            )
        )
    return tuple(out)


def crossings_from_trace(
    trace: np.ndarray, params: CrossingParameters | None = None
) -> tuple[TraceVisit, ...]:
    """The self-crossings of one trace, both visits of each, in trace order (see
    :func:`crossings_from_traces`)."""
    return crossings_from_traces([trace], params)[0]


def self_crossings(visits: Sequence[TraceVisit]) -> tuple[TraceVisit, ...]:
    """The visits of crossings of a trace with itself (drops crossings with other cables)."""
    return tuple(v for v in visits if v.other_cable == v.cable)


def with_probabilities(visits: Sequence[TraceVisit], p_over: Sequence[float]) -> tuple[TraceVisit, ...]:
    """The visits with the classifier's per-visit probability of being over attached.

    Raises:
        ValueError: if the lengths differ or a probability is not in ``[0, 1]``.
    """
    p = np.asarray(p_over, dtype=float).reshape(-1)
    if len(p) != len(visits):
        raise ValueError(f"got {len(p)} probabilities for {len(visits)} visits")
    if not np.all((p >= 0) & (p <= 1)):
        raise ValueError("every probability must be a finite number in [0, 1]")
    return tuple(replace(v, p_over=float(q)) for v, q in zip(visits, p, strict=True))
