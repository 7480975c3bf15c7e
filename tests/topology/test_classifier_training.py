"""Training of the over/under classifier: labels from exact heights, resumable training, calibration,
and the shipped weights on a procedural scene."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from ltodo.perception.synth import SynthParams, render  # noqa: E402
from ltodo.topology.calibration import expected_calibration_error, fit_temperature, sigmoid  # noqa: E402
from ltodo.topology.classifier import DEFAULT_WEIGHTS, CnnClassifier, CropParameters  # noqa: E402
from ltodo.topology.train_classifier import (  # noqa: E402
    ClassifierTrainSettings,
    JitterParameters,
    Scene,
    TrueCrossing,
    build_crops,
    calibration_report,
    jitter_path,
    label_visits,
    reliability_table,
    scene_from_synth,
    train,
    write_model_card,
)


def two_cables(over: int = 0) -> Scene:
    """A 96 x 96 picture of a red and a blue cable crossing at (48, 48); cable ``over`` on top."""
    img = np.full((96, 96, 3), 90, dtype=np.uint8)
    yy, xx = np.mgrid[0:96, 0:96]
    a = np.stack([np.linspace(8, 88, 21), np.linspace(8, 88, 21)], 1)  # diagonal
    b = np.stack([np.linspace(8, 88, 21), np.linspace(88, 8, 21)], 1)  # anti-diagonal
    on_a = np.abs(xx - yy) / np.sqrt(2) < 5
    on_b = np.abs(xx + yy - 96) / np.sqrt(2) < 5
    colours = [(220, 40, 40), (40, 40, 220)]
    first, second = (on_b, on_a) if over == 0 else (on_a, on_b)
    img[first] = colours[1 - over]
    img[second] = colours[over]
    strands = [(0, 10.0), (1, 10.0)]
    return Scene(img, [a, b], [TrueCrossing((48.0, 48.0), strands[over], strands[1 - over])], "toy")


@pytest.mark.parametrize("over", [0, 1])
def test_labels_follow_the_true_over_strand_on_jittered_paths(over):
    scene = two_cables(over)
    rng = np.random.default_rng(3)
    for _ in range(5):
        pairs = [jitter_path(c, rng, JitterParameters()) for c in scene.cables]
        lab = label_visits(scene, [p[0] for p in pairs], [p[1] for p in pairs])
        assert {lv.trace: lv.labels.tolist() for lv in lab} == {over: [1], 1 - over: [0]}
        assert lab[0].keys == lab[1].keys


def test_jittered_path_stays_near_the_centreline_and_knows_its_index():
    line = np.stack([np.linspace(0, 300, 31), 50 + 20 * np.sin(np.linspace(0, 3, 31))], 1)
    p = JitterParameters(step=(12.0, 12.0), offset=2.0, max_offset=4.0)
    pts, idx = jitter_path(line, np.random.default_rng(0), p)
    assert np.all(np.diff(idx) > 0) and idx[0] == 0 and idx[-1] == pytest.approx(30)
    on_line = np.stack(
        [np.interp(idx, np.arange(31), line[:, 0]), np.interp(idx, np.arange(31), line[:, 1])], 1
    )
    assert np.max(np.hypot(*(pts - on_line).T)) < 4.5
    assert 8 < np.median(np.hypot(*np.diff(pts, axis=0).T)) < 13


def test_procedural_labels_match_the_heights():
    sample = render(5, SynthParams(width=400, height=300))
    scene = scene_from_synth(sample)
    assert scene.crossings
    for tc in scene.crossings:
        (co, so), (cu, su) = tc.over, tc.under
        h = [
            np.interp(s, np.arange(len(sample.cables[c].heights)), sample.cables[c].heights)
            for c, s in ((co, so), (cu, su))
        ]
        assert h[0] - h[1] >= 0.1
    params = [np.arange(len(c), dtype=float) for c in scene.cables]
    labelled = label_visits(scene, scene.cables, params)
    n = 0
    for lv in labelled:
        for v, y in zip(lv.visits, lv.labels, strict=True):
            s = float(v.index)
            tc = min(scene.crossings, key=lambda t: np.hypot(t.pixel[0] - v.xy[0], t.pixel[1] - v.xy[1]))
            mine = tc.over if y == 1 else tc.under
            assert mine[0] == lv.trace and abs(mine[1] - s) < 3  # the labelled strand is this visit's
            n += 1
    assert n >= 2 and n % 2 == 0


def _crops():
    scenes = [two_cables(0), two_cables(1)]
    return build_crops(scenes, 6, seed=0, crop=CropParameters(size=16))


def test_training_a_few_steps_resumes_to_the_same_weights(tmp_path):
    data = _crops()
    assert len(data) == 24 and data.y.mean() == 0.5
    st = ClassifierTrainSettings(steps=6, batch=8, width=4, checkpoint_every=3, crop=CropParameters(size=16))
    full = train(data, data, tmp_path / "a", st, progress=False)
    assert train(data, data, tmp_path / "b", st, progress=False, stop_after=3) == {"stopped_at": 3}
    assert (tmp_path / "b" / "checkpoint.pt").exists() and not (tmp_path / "b" / "classifier.pt").exists()
    resumed = train(data, data, tmp_path / "b", st, progress=False)
    a = CnnClassifier.load(tmp_path / "a" / "classifier.pt")
    b = CnnClassifier.load(tmp_path / "b" / "classifier.pt")
    for k, v in a.net.state_dict().items():
        assert torch.equal(v, b.net.state_dict()[k]), k
    assert full["temperature"] == resumed["temperature"] > 0
    card = write_model_card(tmp_path / "a", full).read_text()
    assert "ECE before T" in card and "| 0.95-1.00 |" in card


def test_temperature_does_not_worsen_the_calibration_of_an_overconfident_toy():
    rng = np.random.default_rng(0)
    truth = rng.normal(0, 1.5, 3000)
    y = (rng.random(3000) < sigmoid(truth)).astype(int)
    logits = 4 * truth  # four times over-confident
    t = fit_temperature(logits, y)
    keys = np.arange(3000) // 2
    rep = calibration_report(logits, y, keys, t)
    assert rep["ece_after"] <= rep["ece_before"] and rep["ece_after"] < 0.03 < rep["ece_before"]
    assert rep["nll_after"] <= rep["nll_before"]
    rows = reliability_table(sigmoid(logits / t), y, 10)
    assert sum(r["n"] for r in rows) == 3000 and len(rows) == 10
    assert expected_calibration_error(sigmoid(logits / t), y, bins=10) == pytest.approx(rep["ece_after"])


@pytest.mark.skipif(not DEFAULT_WEIGHTS.exists(), reason="no shipped classifier weights")
def test_shipped_weights_label_a_procedural_scene():
    clf = CnnClassifier.load(DEFAULT_WEIGHTS)
    assert DEFAULT_WEIGHTS.stat().st_size < 1_000_000 and clf.temperature > 0
    right = total = 0
    for seed in (11, 12):
        scene = scene_from_synth(render(seed, SynthParams()))
        params = [np.arange(len(c), dtype=float) for c in scene.cables]
        for lv in label_visits(scene, scene.cables, params):
            p = clf.p_over(scene.rgb, scene.cables[lv.trace], lv.visits)
            assert p.shape == lv.labels.shape and np.all((p > 0) & (p < 1))
            right += int(np.sum((p >= 0.5) == (lv.labels == 1)))
            total += len(p)
    assert total >= 10 and right / total >= 0.7
    for over in (0, 1):
        scene = two_cables(over)
        lab = label_visits(scene, scene.cables, [np.arange(21.0), np.arange(21.0)])
        p = {lv.trace: float(clf.p_over(scene.rgb, scene.cables[lv.trace], lv.visits)[0]) for lv in lab}
        assert p[over] > 0.5 > p[1 - over]


@pytest.mark.skipif(not DEFAULT_WEIGHTS.exists(), reason="no shipped classifier weights")
def test_the_topology_service_uses_the_shipped_weights_by_default():
    from ltodo_msgs import camera_pb2, common_pb2, topology_pb2
    from services.runtime.bus import FakeBus
    from services.runtime.node import start
    from services.runtime.registry import Registry
    from services.topology.service import KEY, Topology, TopologyConfig
    from tests.topology.state_cases import to_pixels, trefoil
    from tests.topology.test_service import request

    assert TopologyConfig().classifier == str(DEFAULT_WEIGHTS)
    bus = FakeBus()
    start(Topology(), TopologyConfig(instance="t"), bus, Registry.load())
    px, _ = to_pixels(trefoil(200))
    w, h = int(px[:, 0].max()) + 20, int(px[:, 1].max()) + 20
    img = camera_pb2.Image(width=w, height=h, format=camera_pb2.PIXEL_FORMAT_RGB8, data=bytes(w * h * 3))
    (reply,) = bus.query(KEY, request(px, image=img), topology_pb2.TopologyReply)
    assert reply.error.code == common_pb2.ERROR_CODE_OK and len(reply.crossings) == 6
    # Without the image the shipped (image-reading) classifier cannot label them: refused.
    (reply,) = bus.query(KEY, request(px), topology_pb2.TopologyReply)
    assert reply.error.code == common_pb2.ERROR_CODE_BAD_IMAGE
