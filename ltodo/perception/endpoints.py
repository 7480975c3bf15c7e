"""Cable endpoints from the cable mask: pixels where the cable leaves a small ring only once.

For cable pixels on a coarse grid, the mask is sampled on a ring of radius about twice the cable
width. Along a cable the ring is cut by two arcs (four or more at a crossing); at a free end only
by one, and a short one. Candidates with a single short arc are kept, shifted to the tip of the
cable and thinned by non-maximum suppression. Ends within ``edge_margin`` of the image border are
dropped (the cable continues outside the image).

Example:

>>> from ltodo.perception.endpoints import detect_endpoints
>>> from ltodo.perception.mask import cable_mask
>>> from ltodo.perception.synth import SynthParams, render
>>> rgb = render(7, SynthParams(width=516, height=386)).rgb
>>> ends = detect_endpoints(cable_mask(rgb))   # (K, 2) x, y, best first
>>> ends.ndim, ends.shape[1], len(ends) >= 2
(2, 2, True)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ltodo.perception.analytic import _sample, cable_width


@dataclass(frozen=True)
class EndpointParams:
    """Tunables (pixels)."""

    stride: int = 3  # grid of candidate pixels
    ring_widths: float = 2.0  # ring radius in cable widths
    max_arc_deg: float = 150.0  # the single arc must be shorter than this
    nms_radius: float = 30.0
    edge_margin: float = 8.0
    max_endpoints: int = 16


def _median_width(mask: np.ndarray, rng: np.random.Generator) -> float:
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return 8.0
    idx = rng.choice(len(xs), size=min(25, len(xs)), replace=False)
    return float(np.median([cable_width(mask, np.array([xs[i], ys[i]], float)) for i in idx]))


def detect_endpoints(mask: np.ndarray, params: EndpointParams | None = None) -> np.ndarray:
    """(K, 2) float endpoints ``(x, y)`` of the cables in a (H, W) bool mask, most certain first."""
    p = params or EndpointParams()
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask must be (H, W), got shape {mask.shape}")
    m = mask.astype(np.float32)
    h, w = m.shape
    width = float(np.clip(_median_width(mask > 0.5, np.random.default_rng(0)), 4.0, 30.0))
    sub = m[:: p.stride, :: p.stride] > 0.5
    ys, xs = np.nonzero(sub)
    if len(xs) == 0:
        return np.zeros((0, 2))
    c = np.stack([xs * p.stride, ys * p.stride], 1).astype(np.float64)
    radius = p.ring_widths * width
    n_ang = 64
    ang = np.linspace(0, 2 * np.pi, n_ang, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang)], 1) * radius
    on = _sample(m, c[:, None, :] + ring[None]) > 0.5
    off = _sample(m, c[:, None, :] + ring[None] * 0.55) > 0.5  # inner ring: must be on one side
    rises = (on & ~np.roll(on, 1, axis=1)).sum(1)
    arc = on.sum(1) * 360.0 / n_ang
    cand = (rises == 1) & (arc < p.max_arc_deg) & (off.sum(1) < n_ang * 0.6)
    if not cand.any():
        return np.zeros((0, 2))
    c, on_c, arc_c = c[cand], on[cand], arc[cand]
    # Direction into the cable; the tip lies opposite it.
    into = (on_c[:, :, None] * ring[None] / radius).sum(1)
    into /= np.linalg.norm(into, axis=1, keepdims=True) + 1e-9
    tips = []
    for pt, u in zip(c, into, strict=True):
        t = np.arange(0.0, radius * 1.5, 1.0)
        line = pt[None, :] - t[:, None] * u[None, :]
        vals = _sample(m, line) > 0.5
        k = int(np.argmin(vals)) - 1 if not vals.all() else len(t) - 1
        tips.append(line[max(k, 0)] + u * width * 0.5)
    tips = np.asarray(tips)
    keep_edge = (
        (tips[:, 0] > p.edge_margin)
        & (tips[:, 1] > p.edge_margin)
        & (tips[:, 0] < w - 1 - p.edge_margin)
        & (tips[:, 1] < h - 1 - p.edge_margin)
    )
    tips, arc_c = tips[keep_edge], arc_c[keep_edge]
    out: list[np.ndarray] = []
    for i in np.argsort(arc_c, kind="stable"):
        if all(np.linalg.norm(tips[i] - o) > p.nms_radius for o in out):
            out.append(tips[i])
        if len(out) >= p.max_endpoints:
            break
    return np.asarray(out).reshape(-1, 2)
