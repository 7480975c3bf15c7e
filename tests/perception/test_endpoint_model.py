"""The learned endpoint detector: shapes, bad input, peak extraction, shipped weights, training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ltodo.perception import endpoint_model as em
from ltodo.perception import endpoint_net as en
from ltodo.perception import endpoint_train as et
from ltodo.perception.pipeline import DEFAULT_ENDPOINT_WEIGHTS, find_endpoints, get_endpoint_detector


@pytest.fixture(scope="module")
def tiny() -> list[em.EndpointImage]:
    return [em.synth_image(seed, width=256, height=192, p_plug=1.0) for seed in (1, 2)]


def test_shapes(tiny):
    rgb = tiny[0].rgb
    x = en.features(rgb)
    assert x.shape == (4, 48, 64) and x.dtype == torch.float32
    net = en.EndpointNet(4, 4)
    assert net(x[None]).shape == (1, 2, 24, 32)
    det = em.EndpointDetector(net, em.EndpointConfig(base=4), em.DetectParams(threshold=0.0))
    pts, scores = det.detect(rgb)
    assert pts.ndim == 2 and pts.shape[1] == 2 and scores.shape == (len(pts),)
    assert np.all(np.diff(scores) <= 0)  # best first
    assert det.heatmaps(rgb).shape == (2, 24, 32)


@pytest.mark.parametrize("hw", [(48, 64), (47, 63), (48, 63)])
def test_rotated_pass_lines_up_with_the_cells(hw):
    # A network that only passes its input through (one 1x1 conv on the stride-2 cells) shows where
    # each output cell samples the input: the rotated pass must sample the same pixels.
    class Sample(torch.nn.Module):
        def forward(self, x):
            return torch.logit(x[:, :2, ::2, ::2].clamp(1e-4, 1 - 1e-4))

    x = torch.rand(4, *hw)
    out = torch.sigmoid(Sample()(x[None]))[0]
    assert torch.allclose(en._rotated_pass(Sample(), x, out.shape[-2:]), out, atol=1e-5)


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((100, 100), np.uint8),  # grey
        np.zeros((100, 100, 4), np.uint8),  # RGBA
        np.zeros((100, 100, 3), np.float32),  # wrong dtype
        np.zeros((0, 0, 3), np.uint8),  # empty
        np.zeros((10, 200, 3), np.uint8),  # too small
    ],
)
def test_bad_input_is_a_clear_value_error(bad):
    det = em.EndpointDetector(en.EndpointNet(4, 4), em.EndpointConfig(base=4))
    with pytest.raises(ValueError):
        det.detect(bad)


def test_peaks_nms_and_subpixel_refinement():
    prob = np.zeros((20, 30), np.float32)
    prob[5, 5] = 0.9
    prob[5, 6] = 0.3  # right neighbour pulls the centroid right
    prob[5, 8] = 0.8  # 3 cells from the first: suppressed with nms_cells 4, kept with 2
    prob[15, 25] = 0.7
    prob[15, 24] = prob[15, 26] = 0.2  # symmetric: no shift
    prob[1, 1] = 0.1  # below threshold
    pts, sc = em.peaks(prob, 0.5, 4.0, 10)
    assert len(pts) == 2 and sc[0] == pytest.approx(0.9) and sc[1] == pytest.approx(0.7)
    assert 5.0 < pts[0][0] < 5.5 and pts[0][1] == pytest.approx(5.0)
    assert pts[1] == pytest.approx([25.0, 15.0])
    pts, _ = em.peaks(prob, 0.5, 2.0, 10)
    assert len(pts) == 3
    assert len(em.peaks(prob, 0.5, 2.0, 1)[0]) == 1
    assert len(em.peaks(np.zeros((4, 4), np.float32), 0.5, 2.0, 5)[0]) == 0
    with pytest.raises(ValueError):
        em.peaks(np.zeros((1, 4, 4), np.float32), 0.5, 2.0, 5)


def _torch_peaks(prob: torch.Tensor, threshold: float, nms_cells: float, max_k: int):
    """The torch version :func:`em.peaks` replaced, as it was: the reference its numbers must equal."""
    from torch.nn import functional as F

    p = prob[None, None]
    is_max = (F.max_pool2d(p, 3, 1, 1) == p)[0, 0] & (prob >= threshold)
    ys, xs = torch.nonzero(is_max, as_tuple=True)
    if len(xs) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    scores = prob[ys, xs]
    order = torch.argsort(scores, descending=True)
    pad = F.pad(prob, (1, 1, 1, 1))
    out, sc = [], []
    for i in order.tolist():
        y, x = int(ys[i]), int(xs[i])
        win = pad[y : y + 3, x : x + 3]
        wsum = float(win.sum())
        d = torch.arange(-1.0, 2.0)
        cx = x + float((win.sum(0) * d).sum()) / wsum
        cy = y + float((win.sum(1) * d).sum()) / wsum
        c = np.array([cx, cy])
        if all(np.hypot(*(c - o)) >= nms_cells for o in out):
            out.append(c)
            sc.append(float(scores[i]))
        if len(out) >= max_k:
            break
    return np.asarray(out), np.asarray(sc)


@pytest.mark.skipif(not DEFAULT_ENDPOINT_WEIGHTS.exists(), reason="no shipped endpoint weights")
def test_numpy_peaks_are_the_torch_peaks_bit_for_bit():
    """The detector's peaks moved from torch to numpy (detection needs no torch): the same points
    and scores to the last bit, on the shipped network's maps (render 3 has 19 candidates, more
    than torch's sort keeps in order of position) and on maps with every value distinct."""
    from ltodo.perception.synth import SynthParams, render

    det = em.EndpointDetector.load(DEFAULT_ENDPOINT_WEIGHTS, runtime="onnx")
    maps = [det.heatmaps(render(seed, SynthParams()).rgb)[c] for seed in (3, 4) for c in (0, 1)]
    rng = np.random.default_rng(0)
    for h, w in [(7, 9), (40, 55), (97, 129)]:
        maps.append(((rng.permutation(h * w) + 1) / (h * w)).astype(np.float32).reshape(h, w))
    found = 0
    for prob in maps:
        for threshold, nms, k in [(0.4, 2.0, 32), (0.05, 2.0, 32), (0.05, 0.5, 8)]:
            got = em.peaks(prob, threshold, nms, k)
            ref = _torch_peaks(torch.from_numpy(prob), threshold, nms, k)
            assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
            found += len(got[0])
    assert found > 100  # the comparison saw peaks


def test_equal_peaks_are_taken_in_row_major_order():
    prob = np.zeros((10, 10), np.float32)
    prob[7, 2] = prob[2, 7] = prob[2, 3] = 0.8
    pts, _ = em.peaks(prob, 0.5, 1.0, 3)
    assert pts.tolist() == [[3.0, 2.0], [7.0, 2.0], [2.0, 7.0]]


def test_cells_and_labels_line_up():
    pts = np.array([[1.5, 1.5], [81.5, 41.5], [100.0, 7.0]])
    assert em.to_image(em.to_cells(pts)) == pytest.approx(pts)
    assert em.to_cells(pts[1])[0] == pytest.approx([10.0, 5.0])
    lab = et._labels([em.to_cells(pts[1:2]), np.zeros((0, 2))], 16, 0.8)
    assert lab.shape == (2, 16, 16) and lab[1].max() == 0
    y, x = np.unravel_index(int(lab[0].argmax()), (16, 16))
    assert (x, y) == (10, 5) and float(lab[0, 5, 10]) == pytest.approx(1.0)


def test_batches_are_seeded_and_labelled(tiny):
    pool = et._Pool(tiny)
    st = et.EndpointTrainSettings(batch=4, crop=32)
    x1, y1 = et.make_batch(pool, st, np.random.default_rng([0, 3]))
    x2, y2 = et.make_batch(pool, st, np.random.default_rng([0, 3]))
    assert x1.shape == (4, 4, 32, 32) and y1.shape == (4, 2, 16, 16)
    assert torch.equal(x1, x2) and torch.equal(y1, y2)
    assert float(y1[:, 0].max()) > 0.5  # crops are centred near ends


def test_plugged_ends_are_not_free(tiny):
    im = tiny[0]
    assert len(im.plugged) >= 1
    for p in im.plugged:
        assert np.min(np.linalg.norm(im.free - p, axis=1)) > 1e-6
    truth = {
        "cables": [
            {"endpoint_a": [10, 10], "endpoint_b": [50, 50], "adapter_pixel": [5, 5]},
            {"endpoint_a": [90, 10], "endpoint_b": [90, 50], "adapter_pixel": None},
        ]
    }
    got = em.from_truth(im.rgb, truth)
    assert got.plugged.tolist() == [[10, 10]]
    assert sorted(got.free.tolist()) == [[50, 50], [90, 10], [90, 50]]


def test_training_runs_and_resumes(tmp_path, tiny):
    st = et.EndpointTrainSettings(
        steps=4, batch=4, crop=32, checkpoint_every=2, config=em.EndpointConfig(base=4)
    )
    m = et.train(tiny, tmp_path / "a", st, val_images=tiny[:1], progress=False)
    assert m["steps"] == 4 and m["validation"]["images"] == 1
    assert (tmp_path / "a" / "endpoints.pt").stat().st_size < 1_000_000
    # Interrupted after 3 steps (checkpoints every 2), then resumed: the same weights as one run.
    assert et.train(tiny, tmp_path / "b", st, progress=False, stop_at=3) == {"stopped_at": 3}
    assert torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=False)["step"] == 3
    assert not (tmp_path / "b" / "endpoints.pt").exists()
    et.train(tiny, tmp_path / "b", st, progress=False)
    a = em.EndpointDetector.load(tmp_path / "a" / "endpoints.pt").model.state_dict()
    b = em.EndpointDetector.load(tmp_path / "b" / "endpoints.pt").model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    et.write_model_card(tmp_path / "a", m)
    assert "Learned endpoint detector" in (tmp_path / "a" / "MODEL_CARD.md").read_text()


@pytest.mark.skipif(not DEFAULT_ENDPOINT_WEIGHTS.exists(), reason="no shipped endpoint weights")
def test_shipped_weights_find_the_free_ends_of_a_held_out_render():
    # A smoke test on a plain two-cable render (a seed never used in training); the figures that
    # count are the benchmark's (ltodo bench endpoints) on held-out simulator frames.
    from ltodo.perception.synth import SynthParams, render

    s = render(20_000_003, SynthParams(cables=(2, 2), distractors=(0, 0), p_plug=0.0, loops=(0, 1)))
    det = em.EndpointDetector.load(DEFAULT_ENDPOINT_WEIGHTS)
    assert sum(p.numel() for p in det.model.parameters()) < 200_000
    pts, scores = det.detect(s.rgb)
    hits, false = em.match(pts, s.endpoints, 20.0)
    assert hits >= 3 and false <= 1
    assert np.all((scores >= det.params.threshold) & (scores <= 1.0))


def test_pipeline_chooses_the_detector(tiny):
    from ltodo.perception.mask import cable_mask

    rgb = tiny[0].rgb
    mask = cable_mask(rgb)
    assert get_endpoint_detector("analytic") is None
    assert get_endpoint_detector("auto", "/nonexistent/endpoints.pt") is None
    with pytest.raises(ValueError):
        get_endpoint_detector("magic")
    free, ends = find_endpoints(rgb, mask, "analytic")
    assert free.shape[1] == 2 and len(ends) == len(free)
    if DEFAULT_ENDPOINT_WEIGHTS.exists():
        free, ends = find_endpoints(rgb, mask, "learned")
        assert free.shape[1] == 2 and len(ends) >= len(free)
