"""Procedural renderer: shapes, determinism, exact centrelines, over/under, errors."""

from __future__ import annotations

import numpy as np
import pytest

from ltodo.perception.synth import SynthParams, crossings, render, to_json


def test_shapes_and_types(scene, small_params):
    assert scene.rgb.shape == (small_params.height, small_params.width, 3)
    assert scene.rgb.dtype == np.uint8
    c = scene.cables[0]
    assert c.pixels.shape[1] == 2 and len(c.heights) == len(c.pixels)
    steps = np.linalg.norm(np.diff(c.pixels, axis=0), axis=1)
    assert np.all(steps <= 2.0 + 1e-6)  # ordered, dense centreline
    assert scene.endpoints.shape == (2, 2)


def test_same_seed_same_sample(small_params):
    a, b = render(11, small_params), render(11, small_params)
    assert np.array_equal(a.rgb, b.rgb)
    assert np.array_equal(a.cables[0].pixels, b.cables[0].pixels)
    assert not np.array_equal(a.rgb, render(12, small_params).rgb)


def test_cable_is_drawn_on_its_centreline(scene):
    bg = np.median(scene.rgb.reshape(-1, 3), axis=0)
    pts = np.rint(scene.cables[0].pixels).astype(int)
    diff = np.linalg.norm(scene.rgb[pts[:, 1], pts[:, 0]].astype(float) - bg, axis=1)
    assert np.median(diff) > 30


def test_over_strand_is_visible_at_a_crossing():
    p = SynthParams(
        width=300,
        height=300,
        cables=(2, 2),
        distractors=(0, 0),
        p_plug=0.0,
        blur=(0, 0),
        noise=(0, 0),
        p_parallel=0.0,
    )
    found = 0
    for seed in range(20):
        s = render(seed, p)
        for x in s.crossings:
            if x.over_cable == x.under_cable:
                continue
            over = np.asarray(s.cables[x.over_cable].colour)
            under = np.asarray(s.cables[x.under_cable].colour)
            if np.linalg.norm(over - under) < 0.3:
                continue
            px = s.rgb[int(round(x.pixel[1])), int(round(x.pixel[0]))] / 255.0
            hue = lambda c: c / (np.linalg.norm(c) + 1e-9)  # noqa: E731
            assert np.dot(hue(px), hue(over)) >= np.dot(hue(px), hue(under)) - 0.02
            found += 1
        if found >= 3:
            break
    assert found >= 1


def test_crossings_of_a_figure_x():
    from ltodo.perception.synth import SynthCable

    t = np.linspace(0, 100, 51)
    a = SynthCable(np.stack([t, t], 1), np.zeros(51), 8.0, (1, 0, 0))
    b = SynthCable(np.stack([t, 100 - t], 1), np.ones(51), 8.0, (0, 1, 0))
    (x,) = crossings([a, b])
    assert np.allclose(x.pixel, [50, 50], atol=1.0)
    assert (x.over_cable, x.under_cable) == (1, 0)


def test_to_json_has_truth_fields(scene):
    doc = to_json(scene)
    assert doc["camera"]["width"] == scene.rgb.shape[1]
    assert len(doc["cables"][0]["pixels"]) == len(scene.cables[0].pixels)


def test_too_small_image_is_an_error():
    with pytest.raises(ValueError, match="at least 64"):
        render(0, SynthParams(width=32, height=32))
