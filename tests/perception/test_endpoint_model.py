"""The learned endpoint detector: shapes, bad input, peak extraction, shipped weights, training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ltodo.perception import endpoint_model as em
from ltodo.perception.pipeline import DEFAULT_ENDPOINT_WEIGHTS, find_endpoints, get_endpoint_detector


@pytest.fixture(scope="module")
def tiny() -> list[em.EndpointImage]:
    return [em.synth_image(seed, width=256, height=192, p_plug=1.0) for seed in (1, 2)]


def test_shapes(tiny):
    rgb = tiny[0].rgb
    x = em.features(rgb)
    assert x.shape == (4, 48, 64) and x.dtype == torch.float32
    net = em.EndpointNet(4, 4)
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
    assert torch.allclose(em._rotated_pass(Sample(), x, out.shape[-2:]), out, atol=1e-5)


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
    det = em.EndpointDetector(em.EndpointNet(4, 4), em.EndpointConfig(base=4))
    with pytest.raises(ValueError):
        det.detect(bad)


def test_peaks_nms_and_subpixel_refinement():
    prob = torch.zeros(20, 30)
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
    assert len(em.peaks(torch.zeros(4, 4), 0.5, 2.0, 5)[0]) == 0
    with pytest.raises(ValueError):
        em.peaks(torch.zeros(1, 4, 4), 0.5, 2.0, 5)


def test_cells_and_labels_line_up():
    pts = np.array([[1.5, 1.5], [81.5, 41.5], [100.0, 7.0]])
    assert em.to_image(em.to_cells(pts)) == pytest.approx(pts)
    assert em.to_cells(pts[1])[0] == pytest.approx([10.0, 5.0])
    lab = em._labels([em.to_cells(pts[1:2]), np.zeros((0, 2))], 16, 0.8)
    assert lab.shape == (2, 16, 16) and lab[1].max() == 0
    y, x = np.unravel_index(int(lab[0].argmax()), (16, 16))
    assert (x, y) == (10, 5) and float(lab[0, 5, 10]) == pytest.approx(1.0)


def test_batches_are_seeded_and_labelled(tiny):
    pool = em._Pool(tiny)
    st = em.EndpointTrainSettings(batch=4, crop=32)
    x1, y1 = em.make_batch(pool, st, np.random.default_rng([0, 3]))
    x2, y2 = em.make_batch(pool, st, np.random.default_rng([0, 3]))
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
    st = em.EndpointTrainSettings(
        steps=4, batch=4, crop=32, checkpoint_every=2, config=em.EndpointConfig(base=4)
    )
    m = em.train(tiny, tmp_path / "a", st, val_images=tiny[:1], progress=False)
    assert m["steps"] == 4 and m["validation"]["images"] == 1
    assert (tmp_path / "a" / "endpoints.pt").stat().st_size < 1_000_000
    # Interrupted after 3 steps (checkpoints every 2), then resumed: the same weights as one run.
    assert em.train(tiny, tmp_path / "b", st, progress=False, stop_at=3) == {"stopped_at": 3}
    assert torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=False)["step"] == 3
    assert not (tmp_path / "b" / "endpoints.pt").exists()
    em.train(tiny, tmp_path / "b", st, progress=False)
    a = em.EndpointDetector.load(tmp_path / "a" / "endpoints.pt").model.state_dict()
    b = em.EndpointDetector.load(tmp_path / "b" / "endpoints.pt").model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    em.write_model_card(tmp_path / "a", m)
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
