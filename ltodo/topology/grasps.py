"""Cage and pinch grasp points for a detected knot (appendix 7.3.5).

Given a potential knot ``K_ij`` (:class:`~ltodo.topology.knots.PotentialKnot`, indices into the
crossing sequence ``X``), the trace and a cable mask:

* **graspability** of a trace point: the number of cable pixels in a ``window x window`` crop around
  it (fewer is better: a single strand, no clutter for the fingers) and its distance from every
  crossing. A point is *graspable* when it is at least ``min_crossing_distance`` from all crossings,
  has between ``min_cable_pixels`` and ``max_cable_pixels`` cable pixels in its window. (The appendix
  writes the threshold as ``G >= T``; the reference code scores "pixels + 100 if near a crossing" and
  accepts ``<= 120``, which is the rule used here with the two parts kept separate.)
* **pinch**, on the overcrossing segment of ``c_j``: search the trace points from ``c_u1`` (the last
  undercrossing of the knot before ``c_j``; ``c_i`` if there is none) to ``c_u2`` (the first
  undercrossing after ``c_j``; the trace's end if none) and take the graspable point with the fewest
  cable pixels; if none is graspable, step on along the trace from ``c_u2`` to the first graspable
  point.
* **cage**, on the undercrossing segment of ``c_i``: search from ``c_i`` to ``c_k``, the next
  undercrossing after ``c_i`` in the knot, skipping points within ``min_cage_pinch_distance`` of the
  pinch; if none is graspable, step on from ``c_k``.

If the trace ends before a graspable point is found, the best (fewest cable pixels) point seen is
returned with ``graspable=False``. Pull directions are unit vectors in the image plane: the cage is
pulled away from the pinch and the pinch away from the cage (a cage-pinch dilation).

Pixels are ``(x, y)``, ``x`` right (column), ``y`` down (row).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ltodo.topology.crossing import Crossing
from ltodo.topology.knots import PotentialKnot


@dataclass(frozen=True)
class GraspParameters:
    """Tunables of grasp selection, in pixels.

    Attributes:
        window: side of the square crop whose cable pixels are counted (20 px, the reference's crop).
        max_cable_pixels: most cable pixels a graspable crop may hold (120: about one strand of a
            ~6 px wide cable across the crop, with margin, as in the reference).
        min_cable_pixels: fewest (the point must be on the cable at all).
        min_crossing_distance: graspable points are at least this far from every crossing (15 px).
        min_cage_pinch_distance: the cage is at least this far from the pinch (30 px).
    """

    window: int = 20
    max_cable_pixels: int = 120
    min_cable_pixels: int = 1
    min_crossing_distance: float = 15.0
    min_cage_pinch_distance: float = 30.0


@dataclass(frozen=True)
class Grasp:
    """A grasp point.

    Attributes:
        kind: ``"pinch"`` (hold fixed) or ``"cage"`` (hold loosely, the cable may slide).
        pixel: ``(x, y)`` of the trace point.
        trace_index: index of that trace point.
        pull_direction: unit vector ``(dx, dy)`` in the image plane.
        cable_pixels: cable pixels in the window around the point (the graspability score).
        graspable: the point met every graspability condition.
    """

    kind: str
    pixel: tuple[float, float]
    trace_index: int
    pull_direction: tuple[float, float]
    cable_pixels: int
    graspable: bool


def cable_pixels(mask: np.ndarray, pixel: Sequence[float], window: int = 20) -> int:
    """Number of nonzero mask pixels in the ``window x window`` crop centred on ``pixel = (x, y)``."""
    h, w = mask.shape
    x, y = int(round(pixel[0])), int(round(pixel[1]))
    half = window // 2
    r0, r1 = max(y - half, 0), min(y - half + window, h)
    c0, c1 = max(x - half, 0), min(x - half + window, w)
    if r0 >= r1 or c0 >= c1:
        return 0
    return int(np.count_nonzero(mask[r0:r1, c0:c1]))


def rasterize_traces(traces: Sequence[np.ndarray], shape: tuple[int, int], width: float = 5.0) -> np.ndarray:
    """A boolean cable mask drawn from traces: every pixel within ``width / 2`` of a trace segment.

    A stand-in for a segmentation mask when only traces are known (service and CLI)."""
    h, w = shape
    mask = np.zeros((h, w), dtype=bool)
    r = width / 2.0
    for tr in traces:
        pts = np.asarray(tr, dtype=float)
        for p, q in zip(pts[:-1], pts[1:], strict=True):
            x0, x1 = (
                int(max(math.floor(min(p[0], q[0]) - r), 0)),
                int(min(math.ceil(max(p[0], q[0]) + r), w - 1)),
            )
            y0, y1 = (
                int(max(math.floor(min(p[1], q[1]) - r), 0)),
                int(min(math.ceil(max(p[1], q[1]) + r), h - 1)),
            )
            if x0 > x1 or y0 > y1:
                continue
            yy, xx = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
            d = q - p
            ll = float(d @ d)
            t = np.zeros_like(xx, dtype=float) if ll == 0 else ((xx - p[0]) * d[0] + (yy - p[1]) * d[1]) / ll
            t = np.clip(t, 0.0, 1.0)
            dist = np.hypot(xx - (p[0] + t * d[0]), yy - (p[1] + t * d[1]))
            mask[y0 : y1 + 1, x0 : x1 + 1] |= dist <= r
    return mask


def _unit(v: np.ndarray, fallback: np.ndarray) -> tuple[float, float]:
    n = float(np.hypot(*v))
    if n == 0:
        v, n = fallback, float(np.hypot(*fallback)) or 1.0
    return float(v[0] / n), float(v[1] / n)


class _Scorer:
    def __init__(self, trace: np.ndarray, mask: np.ndarray, crossing_xy: np.ndarray, p: GraspParameters):
        self.trace, self.mask, self.p = trace, mask, p
        self.xy = crossing_xy.reshape(-1, 2)

    def score(self, k: int, avoid: np.ndarray | None = None) -> tuple[int, bool]:
        pt = self.trace[k]
        count = cable_pixels(self.mask, pt, self.p.window)
        ok = self.p.min_cable_pixels <= count <= self.p.max_cable_pixels
        if ok and len(self.xy):
            ok = float(np.min(np.hypot(*(self.xy - pt).T))) >= self.p.min_crossing_distance
        if ok and avoid is not None:
            ok = float(np.hypot(*(pt - avoid))) >= self.p.min_cage_pinch_distance
        return count, ok

    def search(self, lo: float, hi: float, avoid: np.ndarray | None = None) -> tuple[int, int, bool]:
        """Best point with index in ``[ceil(lo), floor(hi)]``, else the first graspable one after
        ``hi``; returns ``(index, cable pixels, graspable)``."""
        n = len(self.trace)
        best: tuple[int, int] | None = None  # (count, index)
        fallback: tuple[int, int] | None = None
        for k in range(max(math.ceil(lo), 0), min(math.floor(hi), n - 1) + 1):
            count, ok = self.score(k, avoid)
            if ok and (best is None or count < best[0]):
                best = (count, k)
            if fallback is None or count < fallback[0]:
                fallback = (count, k)
        if best is not None:
            return best[1], best[0], True
        for k in range(min(math.floor(hi) + 1, n), n):
            count, ok = self.score(k, avoid)
            if ok:
                return k, count, True
            if fallback is None or count < fallback[0]:
                fallback = (count, k)
        if fallback is None:
            k = min(max(int(round(hi)), 0), n - 1)
            return k, self.score(k, avoid)[0], False
        return fallback[1], fallback[0], False


def cage_pinch_points(
    trace: np.ndarray,
    mask: np.ndarray,
    crossings: Sequence[Crossing],
    knot: PotentialKnot,
    params: GraspParameters | None = None,
    other_crossings: np.ndarray | None = None,
) -> tuple[Grasp, Grasp]:
    """The ``(pinch, cage)`` grasps for one knot (see the module docstring).

    Args:
        trace: ``(N, 2)`` pixel polyline of the cable, in trace order.
        mask: ``(H, W)`` cable mask (nonzero = cable), e.g. ``image[..., 0] > 100`` as the reference
            does, or :func:`rasterize_traces`.
        crossings: the labelled visits of this cable in trace order, with ``trace_index`` set; the
            sequence the knot's indices refer to.
        knot: the knot (``first``/``last`` index ``crossings``).
        other_crossings: ``(K, 2)`` extra crossing pixels to keep away from (crossings with other
            cables).

    Raises:
        ValueError: on bad shapes, indices out of range or a visit without a finite ``trace_index``.
    """
    params = params or GraspParameters()
    pts = np.asarray(trace, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
        raise ValueError(f"trace must have shape (N >= 2, 2), got {pts.shape}")
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"mask must have shape (H, W), got {m.shape}")
    n = len(crossings)
    if not (0 <= knot.first < knot.last < n):
        raise ValueError(f"knot indices {knot.first}..{knot.last} do not fit {n} crossings")
    idx = [c.trace_index for c in crossings]
    if not all(math.isfinite(t) for t in idx):
        raise ValueError("every crossing needs a finite trace_index to place grasps")
    xy = np.array([c.xy for c in crossings], dtype=float).reshape(-1, 2)
    if other_crossings is not None:
        xy = np.concatenate([xy, np.asarray(other_crossings, dtype=float).reshape(-1, 2)])
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    scorer = _Scorer(pts, m, xy, params)
    i, j = knot.first, knot.last
    under_in = [k for k in range(i, j) if not crossings[k].over]
    u1 = under_in[-1] if under_in else i
    after = [k for k in range(j + 1, n) if not crossings[k].over]
    hi = idx[after[0]] if after else float(len(pts) - 1)
    pk, pc, pg = scorer.search(idx[u1], hi)
    pinch_px = pts[pk]
    later = [k for k in range(i + 1, j + 1) if not crossings[k].over]
    ck_hi = idx[later[0]] if later else idx[j]
    ck, cc, cg = scorer.search(idx[i], ck_hi, avoid=pinch_px)
    cage_px = pts[ck]
    tangent = pts[min(ck + 1, len(pts) - 1)] - pts[max(ck - 1, 0)]
    away = _unit(cage_px - pinch_px, tangent)
    pinch = Grasp("pinch", (float(pinch_px[0]), float(pinch_px[1])), int(pk), (-away[0], -away[1]), pc, pg)
    cage = Grasp("cage", (float(cage_px[0]), float(cage_px[1])), int(ck), away, cc, cg)
    return pinch, cage
