"""Shared inputs of the cable-state tests: hand-written sequences and cables of known knot type."""

from __future__ import annotations

import numpy as np

from ltodo.topology import curves
from ltodo.topology.crossing import Crossing
from ltodo.topology.diagram import crossings_from_polyline


def seq(text: str, confidence: float = 1.0) -> list[Crossing]:
    """``"U0 O1 U2 O0"`` -> visits without geometry (``U``: under, ``O``: over, then the id)."""
    out = []
    for tok in text.split():
        assert tok[0] in "UO", tok
        out.append(Crossing(int(tok[1:]), tok[0] == "O", confidence))
    return out


def from_polyline(points: np.ndarray, confidence: float = 1.0) -> list[Crossing]:
    """The labelled visits of a 3-D cable (over/under from z), with geometry."""
    d = crossings_from_polyline(points)
    return [Crossing(v.crossing, v.over, confidence, v.xy, v.heading, float(v.segment)) for v in d.visits]


def trefoil(n: int = 300) -> np.ndarray:
    return curves.open_at_outermost(curves.torus_knot(2, 3, n))


def figure_eight(n: int = 300) -> np.ndarray:
    return curves.open_at_outermost(curves.figure_eight(n))


def series(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a`` then ``b`` (mirrored in x so its ends face ``a``'s), placed to the right: knots in series."""
    b2 = b * np.array([-1.0, 1.0, 1.0])
    b2[:, 0] += a[-1, 0] - b2[0, 0] + 0.1
    return np.concatenate([a, b2])


def to_pixels(points: np.ndarray, scale: float = 60.0, margin: float = 40.0) -> tuple[np.ndarray, np.ndarray]:
    """A 3-D cable as an image trace ``(N, 2)`` (y down) and the heights along it."""
    xy = points[:, :2] * np.array([1.0, -1.0])
    px = (xy - xy.min(axis=0)) * scale + margin
    return px, points[:, 2].copy()


def z_classifier(z: np.ndarray, p: float = 0.9):
    """A stand-in over/under classifier reading the true heights: ``p`` for the higher visit."""

    def probs(visits) -> list[float]:
        height = []
        for v in visits:
            k = v.segment
            t = v.index - k
            height.append(z[k] * (1 - t) + z[min(k + 1, len(z) - 1)] * t)
        out = []
        for a, v in enumerate(visits):
            b = next(i for i, w in enumerate(visits) if w.id == v.id and i != a)
            out.append(p if height[a] > height[b] else 1 - p)
        return out

    return probs


def false_positive_walk(seed: int = 7) -> np.ndarray:
    """A dropped cable (unknot) whose crossing sequence meets the 7.3.4 conditions after R1/R2."""
    return curves.random_walk(np.random.default_rng(seed), 300, n=600)


def walk_then_knot(walk: np.ndarray, knot: np.ndarray) -> np.ndarray:
    """``walk``, a detour above it in plan (larger y), then ``knot`` to its right."""
    end = walk[-1]
    xmax, ymax = walk[:, 0].max() + 2.0, walk[:, 1].max() + 2.0
    route = np.array([[end[0], ymax, end[2]], [xmax, ymax, end[2]]])
    k = knot * np.array([-1.0, 1.0, 1.0])
    k += np.array([xmax + 3.0 - k[0, 0], ymax - k[0, 1], 0.0])
    return np.concatenate([walk, route, k])
