"""Trace every cable of an image: mask, endpoints (unless starts are given), one trace per start.

Without given starts, endpoints come from the learned detector (:mod:`ltodo.perception.endpoint_model`)
when its weights exist, else from the analytic one (:mod:`ltodo.perception.endpoints`); ``endpoints=``
chooses. The learned detector's free ends are the starts; its plugged ends are passed to the tracer
with them, as places where a trace may stop. With given starts the analytic endpoints are the
stopping points, as they always were.

Example:

>>> from ltodo.perception.pipeline import trace_image
>>> from ltodo.perception.synth import SynthParams, render
>>> rgb = render(7, SynthParams(width=516, height=386)).rgb
>>> out = trace_image(rgb, tracer="analytic")  # from the detected endpoints
>>> len(out.traces) > 0, out.endpoints.shape[1]
(True, 2)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ltodo.onnx_runtime import check_runtime
from ltodo.perception.analytic import AnalyticTracer, snap
from ltodo.perception.endpoints import detect_endpoints
from ltodo.perception.mask import cable_mask, check_rgb, colour_distance
from ltodo.perception.trace import TraceResult

TRACERS = ("analytic", "learned")
DEFAULT_WEIGHTS = Path(__file__).resolve().parents[2] / "models" / "tracer" / "tracer.pt"
ENDPOINT_DETECTORS = ("auto", "learned", "analytic")
# torch, like the perception service: the benchmarks in BENCHMARKS.md were measured so, and
# onnxruntime's last-bit differences make learned traces drift (tests/test_onnx_runtime.py)
DEFAULT_RUNTIME = "torch"
DEFAULT_ENDPOINT_WEIGHTS = Path(__file__).resolve().parents[2] / "models" / "endpoints" / "endpoints.pt"


class StartOffCable(ValueError):
    """A requested start pixel is not on (or near) a cable."""


@dataclass
class ImageTraces:
    """Traces of one image and the endpoints that were detected (or given)."""

    traces: list[TraceResult]
    endpoints: np.ndarray  # (K, 2)


_cache: dict[str, object] = {}


def get_tracer(kind: str, weights: str | Path | None = None, runtime: str = DEFAULT_RUNTIME):
    """A tracer by name (``analytic`` or ``learned``); learned ones are loaded once and cached.

    ``runtime``: where the learned tracer's network runs (``onnx``: the network exported beside
    the weights, ``torch``: the weights themselves; :mod:`ltodo.onnx_runtime`)."""
    check_runtime(runtime)
    if kind == "analytic":
        return AnalyticTracer()
    if kind == "learned":
        path = str(weights or DEFAULT_WEIGHTS)
        key = f"tracer:{runtime}:{path}"
        if key not in _cache:
            from ltodo.perception.learned import LearnedTracer

            _cache[key] = LearnedTracer.load(path, runtime=runtime)
        return _cache[key]
    raise ValueError(f"unknown tracer {kind!r}; expected one of {', '.join(TRACERS)}")


def get_endpoint_detector(
    kind: str = "auto", weights: str | Path | None = None, runtime: str = DEFAULT_RUNTIME
):
    """The learned :class:`~ltodo.perception.endpoint_model.EndpointDetector` (loaded once), or None
    for the analytic detector. ``auto``: learned when its weights exist, else analytic."""
    if kind not in ENDPOINT_DETECTORS:
        raise ValueError(
            f"unknown endpoint detector {kind!r}; expected one of {', '.join(ENDPOINT_DETECTORS)}"
        )
    path = Path(weights or DEFAULT_ENDPOINT_WEIGHTS)
    if kind == "analytic" or (kind == "auto" and not path.exists()):
        return None
    key = f"endpoints:{check_runtime(runtime)}:{path}"
    if key not in _cache:
        from ltodo.perception.endpoint_model import EndpointDetector

        _cache[key] = EndpointDetector.load(path, runtime=runtime)
    return _cache[key]


def find_endpoints(
    rgb: np.ndarray,
    mask: np.ndarray,
    kind: str = "auto",
    weights: str | Path | None = None,
    runtime: str = DEFAULT_RUNTIME,
) -> tuple[np.ndarray, np.ndarray]:
    """(trace starts (K, 2), every end a trace may stop at (M, 2)), most certain first."""
    det = get_endpoint_detector(kind, weights, runtime)
    if det is None:
        ends = detect_endpoints(mask)
        return ends, ends
    probs = det.heatmaps(rgb)
    free, _ = det.detect_from(probs, 0)
    plugged, _ = det.detect_from(probs, 1)
    return free, np.concatenate([free, plugged]).reshape(-1, 2)


def trace_image(
    rgb: np.ndarray,
    starts=None,
    tracer: str = "analytic",
    max_steps: int | None = None,
    weights: str | Path | None = None,
    snap_radius: float = 15.0,
    endpoints: str = "auto",
    endpoint_weights: str | Path | None = None,
    runtime: str = DEFAULT_RUNTIME,
) -> ImageTraces:
    """Trace from each of ``starts`` ((K, 2) pixels) or, when None/empty, from detected endpoints.

    ``endpoints``: the detector (``auto``, ``learned``, ``analytic``; see :func:`find_endpoints`).
    With detected endpoints, an endpoint already reached by an earlier trace is not traced again.
    ``runtime``: where the networks run (``onnx`` or ``torch``, :mod:`ltodo.onnx_runtime`).
    Raises ValueError for a bad image and :class:`StartOffCable` for a start off every cable."""
    rgb = check_rgb(rgb)
    t = get_tracer(tracer, weights, runtime)
    # Computed once per image and shared: the colour distance from the table (the mask and the
    # learned tracer's features) and those features (every trace of the image; the tracer
    # computed both again for each trace before). The endpoint detector estimates the table
    # colour on its 1/4-scale input, as its weights were trained (see endpoint_model.features_np).
    dist = colour_distance(rgb)
    mask = cable_mask(rgb, dist=dist)
    kw = {}
    if tracer == "learned":
        from ltodo.perception.learned import image_features

        kw["feats"] = image_features(rgb, dist)
    given = starts is not None and len(starts) > 0
    # Given starts keep the analytic endpoints as stopping points, as before; the learned detector
    # chooses where traces start when none are given (and then where they may stop).
    free, ends = find_endpoints(rgb, mask, "analytic" if given else endpoints, endpoint_weights, runtime)
    if given:
        starts = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
        for s in starts:
            if not np.all(np.isfinite(s)) or snap(mask, s, snap_radius) is None:
                raise StartOffCable(f"start pixel ({s[0]:.1f}, {s[1]:.1f}) is not on a cable")
    else:
        starts = free
    traces: list[TraceResult] = []
    done: list[np.ndarray] = []
    for s in starts:
        if not given and any(np.linalg.norm(s - d) < 30.0 for d in done):
            continue
        r = t.trace(rgb, s, endpoints=ends, max_steps=max_steps, mask=mask, **kw)
        traces.append(r)
        done.append(r.path[-1])
    return ImageTraces(traces, ends)
