"""What every tracer returns, and the stopping rules they share.

A trace is an ordered ``(N, 2)`` array of pixels ``(x, y)`` starting at the start pixel, a
per-point confidence in ``[0, 1]`` and a :class:`Termination` saying why it stopped.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np


class Termination(enum.Enum):
    """Why a trace stopped (mirrors ``ltodo_msgs.TraceTermination``)."""

    ENDPOINT = 1  # reached a cable end (not the start)
    EDGE = 2  # left the image or ran into its border margin
    RETRACE = 3  # started to follow cable it had already traced
    STEP_LIMIT = 4  # ran out of steps


@dataclass
class TraceResult:
    """An ordered path, one confidence per point, and the reason the trace stopped."""

    path: np.ndarray  # (N, 2) float64, x right, y down
    confidence: np.ndarray  # (N,) float64 in [0, 1]; the start point has 1
    termination: Termination
    tracer: str = ""

    def __post_init__(self) -> None:
        self.path = np.asarray(self.path, dtype=np.float64).reshape(-1, 2)
        self.confidence = np.clip(np.asarray(self.confidence, dtype=np.float64).reshape(-1), 0.0, 1.0)
        if len(self.path) != len(self.confidence):
            raise ValueError(f"{len(self.path)} points but {len(self.confidence)} confidences")

    @property
    def length(self) -> float:
        """Arc length in pixels."""
        return float(np.linalg.norm(np.diff(self.path, axis=0), axis=1).sum()) if len(self.path) > 1 else 0.0


def near_edge(p: np.ndarray, shape: tuple[int, int], margin: float) -> bool:
    """True when ``p`` lies within ``margin`` pixels of the border of an image of ``shape`` (H, W)."""
    h, w = shape
    return bool(p[0] < margin or p[1] < margin or p[0] > w - 1 - margin or p[1] > h - 1 - margin)


def arc_length(path: np.ndarray) -> np.ndarray:
    """Cumulative arc length at each point of ``path`` (first is 0)."""
    path = np.asarray(path, dtype=np.float64)
    if len(path) < 2:
        return np.zeros(len(path))
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])


def resample(path: np.ndarray, spacing: float) -> np.ndarray:
    """``path`` resampled at equal arc-length ``spacing`` (keeps both ends)."""
    path = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    s = arc_length(path)
    if len(path) < 2 or s[-1] <= 0:
        return path.copy()
    n = max(2, int(np.ceil(s[-1] / spacing)) + 1)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, path[:, 0]), np.interp(t, s, path[:, 1])], axis=1)


def is_retrace(path: np.ndarray, radius: float, window: float, skip: float) -> bool:
    """True when the last ``window`` px of ``path`` all lie within ``radius`` of cable traced earlier.

    "Earlier" excludes the last ``skip`` px (which are always near the head). Unlike the
    reference's 10-point window match, this is a distance test against the whole earlier path, so
    it also catches a trace that rejoins its own cable at a different speed or direction, while a
    trace that only *crosses* earlier cable (a crossing is a few px long) does not trigger it.
    """
    s = arc_length(path)
    if len(path) < 3 or s[-1] < window + skip:
        return False
    old = path[s <= s[-1] - skip - window]
    head = path[s >= s[-1] - window]
    if len(old) < 2 or len(head) == 0:
        return False
    # Most steps are nowhere near earlier cable. The resampled points lie on ``old``'s segments,
    # so a head point at least ``radius`` from every segment is at least that far from every
    # point: no retrace, without resampling the whole earlier path (a tracer asks at every step).
    if segment_distance(head, old).max() >= radius:
        return False
    dense = resample(old, 2.0)
    d = np.sqrt(((head[:, None, :] - dense[None, :, :]) ** 2).sum(-1)).min(axis=1)
    return bool(np.all(d < radius))


def segment_distance(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """(K,) distance of each of ``points`` (K, 2) to the polyline ``path`` (N >= 2, 2).

    >>> segment_distance(np.array([[5.0, 3.0], [-4.0, 0.0]]), np.array([[0.0, 0.0], [10.0, 0.0]]))
    array([3., 4.])
    """
    a, b = path[:-1], path[1:]
    ab = b - a
    den = np.maximum((ab * ab).sum(1), 1e-12)
    rel = points[:, None, :] - a[None]  # (K, N - 1, 2)
    t = np.clip((rel * ab[None]).sum(-1) / den, 0.0, 1.0)
    d = rel - t[..., None] * ab[None]
    return np.sqrt((d * d).sum(-1).min(1))


def retrace_start(path: np.ndarray, radius: float, skip: float) -> int:
    """Index of the first point of the trailing run of ``path`` that lies within ``radius`` of cable
    traced earlier (earlier than ``skip`` px before that point); ``len(path)`` when the last point
    is not near earlier cable. A tracer that detected a retrace backtracks to there."""
    path = np.asarray(path, dtype=np.float64)
    s = arc_length(path)
    i = len(path)
    while i > 0:
        old = path[s <= s[i - 1] - skip]
        if len(old) < 2:
            break
        d = np.sqrt(((resample(old, 2.0) - path[i - 1]) ** 2).sum(-1)).min()
        if d >= radius:
            break
        i -= 1
    return i


def near_any(p: np.ndarray, points: np.ndarray | None, radius: float) -> int:
    """Index of the first of ``points`` within ``radius`` of ``p``, or -1."""
    if points is None or len(points) == 0:
        return -1
    d = np.linalg.norm(np.asarray(points, dtype=np.float64).reshape(-1, 2) - p, axis=1)
    i = int(np.argmin(d))
    return i if d[i] < radius else -1
