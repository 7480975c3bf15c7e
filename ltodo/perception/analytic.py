"""Analytic tracer: step along a cable mask by scoring a fan of candidate steps with look-ahead.

Like the reference (handloom-notes section 2) it grows a path over a binary mask from candidate
steps of a few lengths in a fan of directions around the heading, with validity rules. It differs
where the reference is weak:

- the segment check is strict (the reference's "lenient" check always passed);
- step lengths scale with the cable width measured at the start, not with the image width;
- every candidate is re-centred on the cable (perpendicular mask run), so the path stays on the
  centreline instead of drifting to an edge and off at a bend;
- hypotheses are compared with a two-step look-ahead and a turning penalty, so at a crossing the
  straight continuation beats a turn onto the other strand, and longer steps may jump a crossing;
- landing on already traced cable is allowed when it *crosses* the earlier path (a self-crossing
  must be traced through), and refused when it runs along it (that is a retrace), instead of the
  reference's blanket "never land on visited pixels", which cannot trace a loop;
- a cable on another colour than the start's costs a penalty (``colour_weight``), so where cables
  of different colours cross or touch the trace keeps to its own;
- when no step in the fan is valid, a wider fan (+-130 deg, never back onto traced cable) is
  tried before calling it the cable's end, so sharp hairpins are followed;
- it stops for a reason (:class:`~ltodo.perception.trace.Termination`) and reports a per-step
  confidence: the score margin between the chosen step and the best clearly different one.

Example, from one end of a procedural cable:

>>> from ltodo.perception.analytic import AnalyticTracer
>>> from ltodo.perception.mask import cable_mask
>>> from ltodo.perception.synth import SynthParams, render
>>> sample = render(7, SynthParams(width=516, height=386))
>>> x, y = sample.cables[0].pixels[0]
>>> result = AnalyticTracer().trace_mask(cable_mask(sample.rgb), start=(float(x), float(y)))
>>> result.path.shape[1], result.termination.name, len(result.confidence) == len(result.path)
(2, 'ENDPOINT', True)
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ltodo.perception.mask import ColourMatch, cable_mask, colour_match, colour_match_at
from ltodo.perception.trace import Termination, TraceResult, arc_length, is_retrace, near_any, near_edge


@dataclass(frozen=True)
class AnalyticParams:
    """Tunables. Lengths in pixels unless they say "widths" (multiples of the cable width)."""

    steps: tuple[float, ...] = (1.2, 1.8, 2.6)  # candidate step lengths, widths
    min_step: float = 8.0  # px, floor of the step length
    fan_deg: float = 75.0  # directions within +-fan of the heading
    fan_step_deg: float = 3.0
    samples: int = 10  # mask samples along a step
    min_coverage: float = 0.8  # fraction of those samples that must be cable
    turn_weight: float = 1.6  # penalty per rad^2 of turning
    long_bonus: float = 0.08  # bonus per width of step length (prefers jumping crossings)
    # Steps of the side trace that checks a turn for a loop that hangs off a crossing (0: off).
    # Off by default: on the simulator tiers it finds skipped loops but also false loops in knots
    # (loops 2/6 -> 3/6, but overhand 6/6 -> 1/6, two_knots 5/6 -> 0/6); kept for further work.
    loop_steps: int = 0
    colour_weight: float = 0.6  # penalty for a step whose cable pixels have another colour
    parallel_deg: float = 35.0  # landing on traced cable this close to parallel is a retrace
    edge_margin: float = 6.0  # px from the border: EDGE
    endpoint_radius: float = 15.0  # px: reached a given endpoint
    max_steps: int = 400
    snap_radius: float = 15.0  # px: the start must be this close to cable


def _sample(mask: np.ndarray, pts: np.ndarray) -> np.ndarray:
    h, w = mask.shape
    x = np.rint(pts[..., 0]).astype(np.int64)
    y = np.rint(pts[..., 1]).astype(np.int64)
    ok = (x >= 0) & (y >= 0) & (x < w) & (y < h)
    out = np.zeros(pts.shape[:-1], dtype=np.float64)
    out[ok] = mask[y[ok], x[ok]]
    return out


def snap(mask: np.ndarray, p: np.ndarray, radius: float) -> np.ndarray | None:
    """Nearest cable pixel to ``p`` within ``radius``, or None."""
    h, w = mask.shape
    r = int(np.ceil(radius))
    x0, y0 = int(round(p[0])), int(round(p[1]))
    xa, xb, ya, yb = max(0, x0 - r), min(w, x0 + r + 1), max(0, y0 - r), min(h, y0 + r + 1)
    if xa >= xb or ya >= yb:
        return None
    ys, xs = np.nonzero(mask[ya:yb, xa:xb])
    if len(xs) == 0:
        return None
    d = (xs + xa - p[0]) ** 2 + (ys + ya - p[1]) ** 2
    i = int(np.argmin(d))
    return np.array([xs[i] + xa, ys[i] + ya], dtype=np.float64) if d[i] <= radius * radius else None


def cable_width(mask: np.ndarray, p: np.ndarray, max_width: float = 40.0) -> float:
    """Width of the cable at ``p``: the shortest mask run through ``p`` over 18 directions."""
    ang = np.deg2rad(np.arange(0, 180, 10))
    t = np.arange(-max_width, max_width + 0.5, 0.5)
    dirs = np.stack([np.cos(ang), np.sin(ang)], 1)
    pts = p[None, None, :] + t[None, :, None] * dirs[:, None, :]
    on = _sample(mask, pts) > 0.5
    mid = len(t) // 2
    runs = []
    for row in on:
        if not row[mid]:
            continue
        lo = mid
        while lo > 0 and row[lo - 1]:
            lo -= 1
        hi = mid
        while hi < len(row) - 1 and row[hi + 1]:
            hi += 1
        runs.append((hi - lo + 1) * 0.5)
    return float(min(runs)) if runs else 8.0


def _centre(mask: np.ndarray, q: np.ndarray, u: np.ndarray, half: float) -> np.ndarray:
    """Shift points ``q`` (K, 2) along the normal of ``u`` (K, 2) to the middle of their mask run."""
    n = np.stack([-u[:, 1], u[:, 0]], 1)
    offs = np.arange(-half, half + 0.5, 1.0)
    pts = q[:, None, :] + offs[None, :, None] * n[:, None, :]
    on = _sample(mask, pts)
    # Keep only the run connected to the middle sample.
    mid = len(offs) // 2
    keep = on.copy()
    for k in range(mid + 1, len(offs)):
        keep[:, k] *= keep[:, k - 1]
    for k in range(mid - 1, -1, -1):
        keep[:, k] *= keep[:, k + 1]
    wsum = keep.sum(1)
    shift = np.where(wsum > 0, (keep * offs).sum(1) / np.maximum(wsum, 1e-9), 0.0)
    shift = np.clip(shift, -half / 2, half / 2)
    return q + shift[:, None] * n


class AnalyticTracer:
    """Greedy tracing with a look-ahead over a fan of candidate steps on a cable mask."""

    name = "analytic"

    def __init__(self, params: AnalyticParams | None = None) -> None:
        self.p = params or AnalyticParams()
        self._match: np.ndarray | None = None  # colour match of the trace in progress

    def trace(
        self,
        rgb: np.ndarray,
        start,
        endpoints=None,
        max_steps: int | None = None,
        heading=None,
        mask: np.ndarray | None = None,
    ) -> TraceResult:
        """Trace the cable through ``start`` (x, y) in an RGB image (``mask``: reuse a cable mask)."""
        mask = cable_mask(rgb) if mask is None else mask
        return self.trace_mask(mask, start, endpoints, max_steps, heading, rgb=rgb)

    def trace_mask(
        self,
        mask: np.ndarray,
        start,
        endpoints=None,
        max_steps: int | None = None,
        heading=None,
        chroma: np.ndarray | None = None,
        rgb: np.ndarray | None = None,
        match: ColourMatch | np.ndarray | None = None,
    ) -> TraceResult:
        """Trace on a precomputed (H, W) mask. ``heading`` (dx, dy) fixes the first direction;
        with ``chroma`` (:func:`~ltodo.perception.mask.chromaticity` of the image) a step over
        cable of another colour than the start's costs ``colour_weight``; ``rgb`` does the same
        more cheaply (colour evaluated only where the tracer looks), and ``match`` gives the start
        cable's colour match directly (:func:`~ltodo.perception.mask.colour_match_at`).

        Raises ValueError when ``start`` is not within ``snap_radius`` of cable."""
        p = self.p
        mask = np.asarray(mask)
        if mask.ndim != 2:
            raise ValueError(f"mask must be (H, W), got shape {mask.shape}")
        mask = mask.astype(np.float32)
        start = np.asarray(start, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(start)):
            raise ValueError("start pixel is not finite")
        s0 = snap(mask, start, p.snap_radius)
        if s0 is None:
            raise ValueError(f"start pixel ({start[0]:.1f}, {start[1]:.1f}) is not on a cable")
        width = float(np.clip(cable_width(mask, s0), 4.0, 30.0))
        s0 = _centre(mask, s0[None], np.array([[1.0, 0.0]]), width)[0]
        s0 = _centre(mask, s0[None], np.array([[0.0, 1.0]]), width)[0]
        steps = np.maximum(np.array(p.steps) * width, p.min_step)
        if match is not None:
            self._match = match
        elif rgb is not None:
            self._match = colour_match_at(rgb, mask, s0, width)
        else:
            self._match = None if chroma is None else colour_match(chroma, mask, s0, width)
        own_match = self._match
        ends = None if endpoints is None else np.asarray(endpoints, dtype=np.float64).reshape(-1, 2)
        limit = max_steps or p.max_steps
        path = [s0]
        conf = [1.0]
        visited = np.full(mask.shape, -1, dtype=np.int32)  # index of the path point stamped there
        dirs_at: list[np.ndarray] = []
        u = None
        if heading is not None:
            u = np.asarray(heading, dtype=np.float64)
            u = u / (np.linalg.norm(u) + 1e-12)
        term = Termination.STEP_LIMIT
        quiet = 0  # no retrace test up to this path length
        for _ in range(limit):
            cur = path[-1]
            cands = self._candidates(mask, cur, u, steps, width, visited, dirs_at, len(path))
            if cands is None and u is not None:  # a hairpin sharper than the fan?
                cands = self._candidates(
                    mask, cur, u, steps[:1], width, visited, dirs_at, len(path), wide=True
                )
                if cands is not None:  # and not back along the cable just traced
                    recent_pts = np.asarray(path[-20:-1]).reshape(-1, 2)
                    if len(recent_pts) == 0:  # a given heading at the start: nothing traced behind
                        far = np.ones(len(cands[0]), dtype=bool)
                    else:
                        far = (
                            np.sqrt(((cands[0][:, None] - recent_pts[None]) ** 2).sum(-1)).min(1)
                            > 1.5 * width
                        )
                    cands = (cands[0][far], cands[1][far]) if far.any() else None
            if cands is None:
                term = (
                    Termination.EDGE
                    if near_edge(cur, mask.shape, width * 2 + p.edge_margin)
                    else Termination.ENDPOINT
                )
                break
            q, score = cands
            order = np.argsort(-score)
            best = order[0]
            d = q[best] - cur
            un = d / (np.linalg.norm(d) + 1e-12)
            alt = [
                i
                for i in order[1:]
                if np.dot((q[i] - cur) / (np.linalg.norm(q[i] - cur) + 1e-12), un) < np.cos(np.deg2rad(20))
            ]
            margin = score[best] - score[alt[0]] if alt else 2.0
            loop = None
            if alt and u is not None and p.loop_steps > 0:
                loop = self._loop(mask, cur, q[best], q[alt[0]], width, own_match)
                if loop is not None:  # a loop around cable already traced is a retrace, not a loop
                    xi = np.clip(np.rint(loop.path[:, 0]).astype(int), 0, mask.shape[1] - 1)
                    yi = np.clip(np.rint(loop.path[:, 1]).astype(int), 0, mask.shape[0] - 1)
                    if (visited[yi, xi] >= 0).mean() > 0.3:
                        loop = None
            if loop is not None:  # a loop hangs off this crossing: trace it first, then go on
                at = len(path) - 1  # the loop is stamped as old as its crossing: no re-entry
                for k, pt in enumerate(loop.path):
                    self._stamp(visited, path[-1], pt, width, at)
                    d = pt - path[-1]
                    dirs_at.append(d / (np.linalg.norm(d) + 1e-12))
                    path.append(pt)
                    conf.append(float(loop.confidence[k]) * 0.8)
                u = dirs_at[-1]
                quiet = len(path) + 4  # the loop's two strands run close by its crossing
                continue
            self._stamp(visited, cur, q[best], width, len(path) - 1)
            dirs_at.append(un)
            path.append(q[best])
            conf.append(float(1.0 - np.exp(-max(margin, 0.0) / 0.3)))
            u = un
            arr = np.asarray(path)
            if near_edge(q[best], mask.shape, p.edge_margin):
                term = Termination.EDGE
                break
            if ends is not None and len(path) > 3:
                k = near_any(q[best], ends, p.endpoint_radius)
                if k >= 0 and np.linalg.norm(ends[k] - s0) > 3 * p.endpoint_radius:
                    term = Termination.ENDPOINT
                    break
            if len(path) > quiet and is_retrace(arr, radius=width * 0.6, window=3 * width, skip=3 * width):
                term = Termination.RETRACE
                break
        return TraceResult(np.asarray(path), np.asarray(conf), term, self.name)

    def _loop(self, mask, cur, best, alt, width, match) -> TraceResult | None:
        """The loop that starts with the turn ``cur -> alt`` and comes back across the step
        ``cur -> best`` (the crossing where it closes), or None. The reference's and a plain greedy
        tracer's "skips a loop" failure: at the loop's own crossing going straight looks best."""
        p = self.p
        sub = AnalyticTracer(replace(p, loop_steps=0, max_steps=p.loop_steps))
        try:
            r = sub.trace_mask(mask, alt, heading=alt - cur, match=match)
        except ValueError:
            return None
        seg = best - cur
        t = np.clip(((r.path - cur) @ seg) / max(float(seg @ seg), 1e-9), 0.0, 1.0)
        dist = np.linalg.norm(r.path - (cur + t[:, None] * seg), axis=1)
        arc = arc_length(r.path)
        hit = np.nonzero((dist < max(0.8 * width, 5.0)) & (arc > 5 * width))[0]
        if len(hit) == 0:
            return None
        i = int(hit[0])
        return TraceResult(r.path[:i], r.confidence[:i], Termination.STEP_LIMIT, self.name)

    def _stamp(self, visited, a, b, width, index) -> None:
        r = max(1, int(width * 0.5))
        n = int(np.linalg.norm(b - a) / 2) + 1
        h, w = visited.shape
        for t in np.linspace(0, 1, n):
            x, y = np.rint(a + t * (b - a)).astype(int)
            ya, yb, xa, xb = max(0, y - r), min(h, y + r + 1), max(0, x - r), min(w, x + r + 1)
            if ya < yb and xa < xb:
                sl = visited[ya:yb, xa:xb]
                sl[sl < 0] = index

    def _score(self, mask, cur, u, q, width, visited, dirs_at, npath):
        """Local score of steps ``cur -> q`` (K, 2); -inf when invalid. ``cur``, ``u``: (2,) or (K, 2)."""
        p = self.p
        cur = np.broadcast_to(cur, q.shape)
        d = q - cur
        length = np.linalg.norm(d, axis=1)
        un = d / np.maximum(length, 1e-9)[:, None]
        t = np.linspace(0.15, 1.0, p.samples)
        pts = cur[:, None, :] + t[None, :, None] * d[:, None, :]
        cov = _sample(mask, pts).mean(1)
        cos = None if u is None else (un * np.broadcast_to(u, q.shape)).sum(1)
        turn = np.zeros(len(q)) if cos is None else np.arccos(np.clip(cos, -1.0, 1.0))
        score = cov + p.long_bonus * length / width - p.turn_weight * turn**2
        if self._match is not None:
            on = _sample(mask, pts) > 0.5
            off_colour = ((1.0 - _sample(self._match, pts)) * on).sum(1) / np.maximum(on.sum(1), 1)
            score = score - p.colour_weight * off_colour
        valid = (cov >= p.min_coverage) & (_sample(mask, q) > 0.5)
        if cos is not None:
            valid &= cos > 0.0
        # Landing on traced cable: fine across it, a retrace along it (skip the recent path).
        xi = np.clip(np.rint(q[:, 0]).astype(int), 0, mask.shape[1] - 1)
        yi = np.clip(np.rint(q[:, 1]).astype(int), 0, mask.shape[0] - 1)
        idx = visited[yi, xi]
        recent = npath - 1 - int(np.ceil(4 * width / max(width * p.steps[0], 1.0)))
        hit = (idx >= 0) & (idx < recent)
        if hit.any():
            old = np.asarray(dirs_at)[np.clip(idx, 0, len(dirs_at) - 1)] if dirs_at else un
            par = np.abs((old * un).sum(1)) > np.cos(np.deg2rad(p.parallel_deg))
            valid &= ~(hit & par)
            score = score - 0.05 * hit
        return np.where(valid, score, -np.inf), un

    def _candidates(self, mask, cur, u, steps, width, visited, dirs_at, npath, wide=False):
        p = self.p
        if wide:  # +-130 deg, never onto traced cable (that would be turning back on itself)
            base = np.arctan2(u[1], u[0])
            ang = base + np.deg2rad(np.arange(-130.0, 130.0 + 1e-9, 4.0))
            dirs = np.stack([np.cos(ang), np.sin(ang)], 1)
            q = _centre(mask, cur[None, :] + steps[0] * dirs, dirs, width)
            s1, _ = self._score(mask, cur, None, q, width, visited, dirs_at, npath)
            xi = np.clip(np.rint(q[:, 0]).astype(int), 0, mask.shape[1] - 1)
            yi = np.clip(np.rint(q[:, 1]).astype(int), 0, mask.shape[0] - 1)
            ok = np.isfinite(s1) & (visited[yi, xi] < 0)
            if not ok.any():
                return None
            turn = np.arccos(np.clip(dirs[ok] @ u, -1.0, 1.0))
            return q[ok], s1[ok] - p.turn_weight * 0.25 * turn**2
        if u is None:
            ang = np.deg2rad(np.arange(0.0, 360.0, 4.0))
        else:
            base = np.arctan2(u[1], u[0])
            ang = base + np.deg2rad(np.arange(-p.fan_deg, p.fan_deg + 1e-9, p.fan_step_deg))
        dirs = np.stack([np.cos(ang), np.sin(ang)], 1)
        q = (cur[None, None, :] + steps[None, :, None] * dirs[:, None, :]).reshape(-1, 2)
        qd = np.repeat(dirs, len(steps), axis=0)
        q = _centre(mask, q, qd, width)
        s1, un = self._score(mask, cur, u, q, width, visited, dirs_at, npath)
        ok = np.isfinite(s1)
        if not ok.any():
            return None
        q, s1, un = q[ok], s1[ok], un[ok]
        # Look-ahead: best valid continuation from each of the top candidates.
        # Look ahead from the best candidates of clearly different directions (>= 10 deg apart),
        # so that a turn (into a loop, along the other strand) stays a hypothesis next to "straight".
        top_list: list[int] = []
        for i in np.argsort(-s1):
            if all(un[i] @ un[j] < np.cos(np.deg2rad(10.0)) for j in top_list):
                top_list.append(int(i))
                if len(top_list) == 8:
                    break
        top = np.array(top_list)
        fan = np.deg2rad(np.arange(-p.fan_deg, p.fan_deg + 1e-9, 6.0))
        ang2 = np.arctan2(un[top, 1], un[top, 0])[:, None] + fan[None, :]  # (T, A)
        d2 = np.stack([np.cos(ang2), np.sin(ang2)], -1)  # (T, A, 2)
        q2 = q[top][:, None, None, :] + steps[None, None, :, None] * d2[:, :, None, :]  # (T, A, S, 2)
        per = q2.shape[1] * q2.shape[2]
        cur2 = np.repeat(q[top], per, axis=0)
        u2 = np.repeat(un[top], per, axis=0)
        s2, _ = self._score(mask, cur2, u2, q2.reshape(-1, 2), width, visited, dirs_at, npath)
        s2 = s2.reshape(len(top), per)
        best2 = np.where(np.isfinite(s2).any(1), s2.max(1), -0.3)  # a dead end may be the cable's end
        total = np.full(len(q), -np.inf)
        total[top] = s1[top] + 0.7 * best2
        keep = np.isfinite(total)
        return q[keep], total[keep]
