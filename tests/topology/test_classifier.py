"""The over/under CNN: crops, shapes, invariances, calibration hook, save/load (untrained nets)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from ltodo.topology.cable_state import analyze_traces  # noqa: E402
from ltodo.topology.classifier import CnnClassifier, CropParameters, folded_angle, visit_crops  # noqa: E402
from ltodo.topology.classifier_net import OverUnderNet, symmetric_logits  # noqa: E402
from ltodo.topology.trace_crossings import crossings_from_trace  # noqa: E402

X = np.array([[10.0, 10.0], [54.0, 54.0], [54.0, 10.0], [10.0, 54.0]])


def image() -> np.ndarray:
    img = np.zeros((64, 64, 3), dtype=np.uint8)
    img[30:34, :] = 255  # a horizontal strand
    return img


def test_crops_have_six_channels_and_mark_the_crossing():
    visits = crossings_from_trace(X)
    crops = visit_crops(image(), X, visits)
    assert crops.shape == (2, 6, 32, 32) and crops.dtype == np.float32
    assert np.allclose(crops[:, 3:], 0, atol=1e-6)  # a white strand on black: no chroma
    grey = visit_crops(image(), X, visits, CropParameters(colour=False))
    assert grey.shape == (2, 3, 32, 32) and np.allclose(grey, crops[:, :3])
    assert crops[:, 2].max() == pytest.approx(np.exp(-0.5 / (2 * 1.5**2)), rel=1e-5)
    assert crops[:, 2, 15:17, 15:17].min() == crops[:, 2].max()
    # the visit's own strand runs along +x in channel 1: the middle rows hold it
    assert crops[0, 1, 14:18, :].sum() > 0.8 * crops[0, 1].sum()
    assert crops[:, 0].min() >= 0.0 and crops[:, 0].max() <= 1.0


def test_travel_direction_does_not_change_the_crop():
    visits = crossings_from_trace(X)
    back = crossings_from_trace(X[::-1])
    a = visit_crops(image(), X, visits)
    b = visit_crops(image(), X[::-1], back)
    assert np.allclose(a[:, 0], b[::-1, 0], atol=1e-5)
    assert folded_angle((1.0, 0.0)) == folded_angle((-1.0, 0.0)) == 0.0


def test_no_image_leaves_the_image_channel_empty():
    crops = visit_crops(None, X, crossings_from_trace(X), CropParameters(size=16))
    assert crops.shape == (2, 6, 16, 16) and not crops[:, 0].any() and not crops[:, 3:].any()


def test_chroma_is_the_colour_minus_the_grey_level():
    img = np.zeros((64, 64, 3), dtype=np.uint8)
    img[..., 0] = 200  # red everywhere
    crops = visit_crops(img, X, crossings_from_trace(X))
    g = 200 / 255 / 3
    assert np.allclose(crops[:, 0], g, atol=1e-5)
    assert np.allclose(crops[:, 3], 200 / 255 - g, atol=1e-5) and np.allclose(crops[:, 4], -g, atol=1e-5)


def test_symmetric_logits_are_invariant_to_flips():
    torch.manual_seed(3)
    net = OverUnderNet().eval()
    x = torch.randn(4, 6, 32, 32)
    with torch.no_grad():
        a, b = symmetric_logits(net, x), symmetric_logits(net, x.flip(-1))
    assert torch.allclose(a, b, atol=1e-5)


def test_a_grey_net_loads_with_grey_crops(tmp_path):
    torch.manual_seed(4)
    clf = CnnClassifier(OverUnderNet(8, in_channels=3))
    assert clf.crop.channels == 3
    clf.save(tmp_path / "g.pt")
    back = CnnClassifier.load(tmp_path / "g.pt")
    assert back.net.in_channels == 3 and not back.crop.colour
    with pytest.raises(ValueError, match="channels"):
        CnnClassifier(OverUnderNet(8, in_channels=3), crop=CropParameters())


def test_untrained_net_gives_probabilities_and_the_temperature_applies():
    torch.manual_seed(0)
    clf = CnnClassifier(OverUnderNet(), temperature=1.0)
    visits = crossings_from_trace(X)
    p = clf.p_over(image(), X, visits)
    z = clf.logits(image(), X, visits)
    assert p.shape == (2,) and np.all((p > 0) & (p < 1))
    hot = CnnClassifier(clf.net, temperature=4.0).p_over(image(), X, visits)
    assert np.allclose(hot, 1 / (1 + np.exp(-z / 4)))
    assert clf.p_over(image(), X, []).shape == (0,)
    with pytest.raises(ValueError, match="positive"):
        CnnClassifier(clf.net, temperature=0.0)


def test_save_and_load(tmp_path):
    torch.manual_seed(1)
    clf = CnnClassifier(OverUnderNet(), temperature=2.5, crop=CropParameters(size=24))
    clf.save(tmp_path / "ou.pt")
    back = CnnClassifier.load(tmp_path / "ou.pt")
    assert back.temperature == 2.5 and back.crop.size == 24
    visits = crossings_from_trace(X)
    assert np.allclose(back.p_over(image(), X, visits), clf.p_over(image(), X, visits))


def test_plugs_into_the_pipeline():
    torch.manual_seed(2)
    state = analyze_traces([X], CnnClassifier(OverUnderNet()), image=image())
    assert len(state.crossings) == 2 and state.analysis.verdict.knot_type == "0_1"


def test_trace_channel_dilation_reproduces_the_old_loop():
    """The trace channel's 3 x 3 growth is cv2.dilate now; the numbers are those of the nine
    shifted maxima it replaced (reference computed here from that loop, zero beyond the crop)."""
    from ltodo.topology.trace_crossings import crossings_from_trace

    trace = np.array([[10.0, 10.0], [60.0, 60.0], [60.0, 10.0], [10.0, 60.0]])
    visits = crossings_from_trace(trace)
    got = visit_crops(None, trace, visits)[:, 1]
    s = got.shape[-1]
    for k, v in enumerate(visits):
        # the 1 px line as visit_crops draws it, grown the old way
        import math

        a = math.atan2(v.heading[1], v.heading[0])
        a = (a + math.pi / 2) % math.pi - math.pi / 2
        c, sn = math.cos(a), math.sin(a)
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(trace, axis=0), axis=1))])
        t0, t1 = max(v.arc - 16.0, 0.0), min(v.arc + 16.0, float(arc[-1]))
        t = np.linspace(t0, t1, max(int((t1 - t0) / 0.5) + 2, 2))
        dense = np.stack([np.interp(t, arc, trace[:, 0]), np.interp(t, arc, trace[:, 1])], axis=1)
        rel = dense - v.xy
        half = (s - 1) / 2.0
        iu = np.round(c * rel[:, 0] + sn * rel[:, 1] + half).astype(int)
        iv = np.round(-sn * rel[:, 0] + c * rel[:, 1] + half).astype(int)
        ok = (iu >= 0) & (iu < s) & (iv >= 0) & (iv < s)
        line = np.zeros((s + 2, s + 2), dtype=np.float32)
        line[iv[ok] + 1, iu[ok] + 1] = 1.0
        old = np.zeros((s, s), dtype=np.float32)
        for dy in range(3):
            for dx in range(3):
                old = np.maximum(old, line[dy : dy + s, dx : dx + s])
        assert old.sum() > 3 * 16
        np.testing.assert_array_equal(got[k], old)
