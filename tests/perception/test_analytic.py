"""Analytic tracer, mask and endpoints on procedural scenes with exact truth."""

from __future__ import annotations

import numpy as np
import pytest

from ltodo.perception.analytic import AnalyticTracer, cable_width
from ltodo.perception.endpoints import detect_endpoints
from ltodo.perception.mask import cable_mask, chromaticity, colour_match, colour_match_at
from ltodo.perception.trace import Termination, is_retrace, resample


def _max_dev(path, truth):
    d = resample(truth, 1.0)
    return np.sqrt(((resample(path, 2.0)[:, None] - d[None]) ** 2).sum(-1)).min(1).max()


def test_mask_covers_the_cable(scene):
    m = cable_mask(scene.rgb)
    pts = np.rint(scene.cables[0].pixels).astype(int)
    assert m[pts[:, 1], pts[:, 0]].mean() > 0.9
    assert m.mean() < 0.3


def test_lazy_colour_match_equals_the_full_image_one(scene):
    m = cable_mask(scene.rgb)
    at = scene.cables[0].pixels[10]
    full = colour_match(chromaticity(scene.rgb), m, at, 8.0)
    lazy = colour_match_at(scene.rgb, m, at, 8.0)
    ys, xs = np.nonzero(np.ones(scene.rgb.shape[:2], bool))
    assert np.allclose(lazy[ys, xs], full[ys, xs], atol=1e-5)
    assert lazy[3, 4].shape == () and full[3, 4].shape == ()
    assert full.min() < 0.5 < full.max()  # the scene has table and cable: the test can fail
    off = colour_match_at(scene.rgb, np.zeros_like(m), at, 8.0)  # no cable at the reference point
    assert np.all(off[ys[:100], xs[:100]] == 1.0)


def test_colour_match_learns_the_bands_of_a_banded_cable():
    """A cable in green and orange bands matches itself after ``along`` its first stretch; a blue
    cable does not."""
    rgb = np.full((60, 200, 3), 90, np.uint8)
    x = np.arange(200)
    band = (x // 20) % 2 == 0
    rgb[25:35][:, band] = (60, 200, 80)
    rgb[25:35][:, ~band] = (240, 140, 30)
    rgb[45:55, :] = (60, 90, 230)
    m = cable_mask(rgb)
    start = colour_match_at(rgb, m, np.array([5.0, 30.0]), 5.0)
    assert start[30, 5] > 0.9 and start[30, 30] < 0.3  # one band only at first
    full = start.along(np.array([[5.0, 30.0], [95.0, 30.0]]), m)
    assert full.refs.shape == (2, 3)
    assert full[np.full(200, 30), x].min() > 0.8
    assert full[50, 100] < 0.3


def test_traces_a_single_cable_end_to_end(scene):
    c = scene.cables[0]
    r = AnalyticTracer().trace(scene.rgb, c.pixels[0])
    assert r.termination in (Termination.ENDPOINT, Termination.EDGE)
    assert np.linalg.norm(r.path[-1] - c.pixels[-1]) < 25
    assert _max_dev(r.path, c.pixels) < 10
    assert len(r.confidence) == len(r.path) and np.all((r.confidence >= 0) & (r.confidence <= 1))


def test_traces_through_a_self_crossing_loop():
    """Regression: the reference refuses to land on traced pixels, so it cannot close a loop."""
    h = w = 260
    t = np.linspace(0, 1, 600)
    # a line with a full loop in the middle: crosses itself once
    x = 20 + 220 * t + 45 * np.sin(2 * np.pi * np.clip((t - 0.35) / 0.3, 0, 1))
    y = 130 - 45 * (1 - np.cos(2 * np.pi * np.clip((t - 0.35) / 0.3, 0, 1)))
    truth = np.stack([x, y], 1)
    mask = np.zeros((h, w), bool)
    yy, xx = np.mgrid[0:h, 0:w]
    for p in resample(truth, 2.0):
        mask |= (xx - p[0]) ** 2 + (yy - p[1]) ** 2 <= 16
    r = AnalyticTracer().trace_mask(mask, truth[0])
    assert np.linalg.norm(r.path[-1] - truth[-1]) < 25, r.path[-1]
    assert _max_dev(r.path, truth) < 10


def test_start_off_cable_is_an_error(scene):
    with pytest.raises(ValueError, match="not on a cable"):
        AnalyticTracer().trace(scene.rgb, (2.0, 2.0))


def test_cable_width_of_a_bar():
    m = np.zeros((50, 50), bool)
    m[20:30, :] = True
    assert abs(cable_width(m, np.array([25.0, 25.0])) - 10) <= 1.5


def test_step_limit_and_determinism(scene):
    c = scene.cables[0]
    a = AnalyticTracer().trace(scene.rgb, c.pixels[0], max_steps=3)
    b = AnalyticTracer().trace(scene.rgb, c.pixels[0], max_steps=3)
    assert a.termination == Termination.STEP_LIMIT and len(a.path) == 4
    assert np.array_equal(a.path, b.path)


def test_retrace_detector():
    line = np.stack([np.linspace(0, 200, 101), np.zeros(101)], 1)
    back = line[::-1][10:60]
    assert is_retrace(np.concatenate([line, back]), radius=4, window=30, skip=30)
    cross = np.stack([np.full(50, 100.0), np.linspace(-50, 50, 50)], 1)
    assert not is_retrace(np.concatenate([line, cross + [0, 0]]), radius=4, window=30, skip=30)


def test_endpoints_found(scene):
    ends = detect_endpoints(cable_mask(scene.rgb))
    for e in scene.endpoints:
        near_border = min(e[0], e[1], scene.rgb.shape[1] - e[0], scene.rgb.shape[0] - e[1]) < 15
        if not near_border:
            assert np.linalg.norm(ends - e, axis=1).min() < 20
    assert len(ends) <= 4


def test_bad_inputs():
    with pytest.raises(ValueError, match="RGB"):
        cable_mask(np.zeros((10, 10)))
    with pytest.raises(ValueError, match="uint8"):
        cable_mask(np.zeros((30, 30, 3), np.float32))
    with pytest.raises(ValueError, match="mask"):
        detect_endpoints(np.zeros((3, 3, 3)))
