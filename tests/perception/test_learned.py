"""Learned tracer: crop geometry, a few training steps (resumable), tracing mechanics, weights."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from ltodo.perception.learned import LearnedTracer, TracerConfig, image_features
from ltodo.perception.trace import Termination
from ltodo.perception.tracer_net import TinyUNet, crop_grid, make_input, to_crop
from ltodo.perception.train import TrainImage, TrainSettings, make_batch, train

WEIGHTS = Path(__file__).resolve().parents[2] / "models" / "tracer" / "tracer.pt"


def test_crop_geometry_round_trip():
    cfg = TracerConfig()
    centres = torch.tensor([[100.0, 80.0]])
    ang = torch.tensor([0.7])
    _, pix = crop_grid(cfg, centres, ang, (200, 300))
    c = (cfg.crop_px - 1) / 2
    # the crop centre is the centre point; +x in the crop is the heading
    mid = pix[0, cfg.crop_px // 2, cfg.crop_px // 2].numpy()
    assert np.allclose(
        mid,
        [
            100 + 0.5 * cfg.crop_scale * math.cos(0.7) - 0.5 * cfg.crop_scale * math.sin(0.7),
            80 + 0.5 * cfg.crop_scale * math.sin(0.7) + 0.5 * cfg.crop_scale * math.cos(0.7),
        ],
        atol=1e-4,
    )
    ahead = centres + 16 * torch.tensor([[math.cos(0.7), math.sin(0.7)]])
    uv = to_crop(cfg, ahead[:, None], centres, ang)[0, 0].numpy()
    assert np.allclose(uv, [c + 16 / cfg.crop_scale, c], atol=1e-4)
    i, j = int(round(uv[1])), int(round(uv[0]))
    assert np.linalg.norm(pix[0, i, j].numpy() - ahead[0].numpy()) < cfg.crop_scale


def test_input_and_output_shapes(scene):
    cfg = TracerConfig()
    feats = image_features(scene.rgb)
    assert feats.shape == (2, *scene.rgb.shape[:2])
    hist = torch.tensor(scene.cables[0].pixels[[0, 8, 16, 24]][None], dtype=torch.float32)
    x = make_input(cfg, feats, hist[:, -1], torch.tensor([0.0]), hist)
    assert x.shape == (1, 3, cfg.crop_px, cfg.crop_px)
    assert x[0, 2].max() == 1.0  # the trace channel is drawn
    assert TinyUNet(3, cfg.base)(x).shape == (1, cfg.crop_px, cfg.crop_px)


def test_batches_are_seeded(scene):
    cfg = TracerConfig()
    from ltodo.perception.train import _Pool

    pool = _Pool([TrainImage(scene.rgb, [c.pixels for c in scene.cables])])
    a = make_batch(pool, cfg, 8, np.random.default_rng(1))
    b = make_batch(pool, cfg, 8, np.random.default_rng(1))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert a[1].shape == (8, cfg.crop_px, cfg.crop_px)


def test_training_runs_resumes_and_traces(tmp_path, scene):
    images = [TrainImage(scene.rgb, [c.pixels for c in scene.cables])]
    st = TrainSettings(steps=4, batch=8, checkpoint_every=2, threads=1)
    m = train(images, tmp_path, st, progress=False)
    assert (tmp_path / "tracer.pt").exists() and m["steps"] == 4
    first = torch.load(tmp_path / "tracer.pt", weights_only=True)["model"]
    # resume: a finished checkpoint gives back the same weights without training again
    train(images, tmp_path, st, progress=False)
    again = torch.load(tmp_path / "tracer.pt", weights_only=True)["model"]
    assert all(torch.equal(first[k], again[k]) for k in first)
    tracer = LearnedTracer.load(tmp_path / "tracer.pt")
    r = tracer.trace(scene.rgb, scene.cables[0].pixels[0], max_steps=12)
    assert isinstance(r.termination, Termination) and len(r.path) == len(r.confidence) >= 2
    with pytest.raises(ValueError, match="not on a cable"):
        tracer.trace(scene.rgb, (1.0, 1.0))


@pytest.mark.skipif(not WEIGHTS.exists(), reason="no shipped weights")
def test_shipped_weights_trace_a_cable(scene):
    assert WEIGHTS.stat().st_size < 5 * 1024 * 1024
    tracer = LearnedTracer.load(WEIGHTS)
    c = scene.cables[0]
    r = tracer.trace(scene.rgb, c.pixels[0])
    assert np.linalg.norm(r.path[-1] - c.pixels[-1]) < 30, (r.termination, r.path[-1], c.pixels[-1])


def test_numpy_crop_equals_torch_input(scene):
    """The tracer's per-step numpy crop is the training input (make_input), pixel for pixel,
    also where the crop leaves the image."""
    cfg = TracerConfig()
    tracer = LearnedTracer(TinyUNet(3, cfg.base), cfg)
    feats = image_features(scene.rgb)
    pts = scene.cables[0].pixels
    for at, ang in ((pts[20], 0.3), (np.array([3.0, 5.0]), -2.0), (pts[40] + 0.37, 1.9)):
        hist = np.stack([at - [48.0, 3.0], at - [31.0, 1.0], at - [15.5, 0.5], at])
        ref = make_input(
            cfg,
            feats,
            torch.tensor(at[None], dtype=torch.float32),
            torch.tensor([ang], dtype=torch.float32),
            torch.tensor(hist[None], dtype=torch.float32),
        )[0].numpy()
        got, pix = tracer.crop_input(feats, at, ang, hist)
        assert got.shape == ref.shape == (3, cfg.crop_px, cfg.crop_px)
        assert np.abs(got[:2] - ref[:2]).max() < 1e-4
        assert (got[2] != ref[2]).mean() < 0.01  # line rasterisation: at most a rounding pixel
        _, tp = crop_grid(
            cfg, torch.tensor(at[None], dtype=torch.float32), torch.tensor([ang], dtype=torch.float32), (1, 1)
        )
        assert np.abs(pix - tp[0].numpy()).max() < 1e-3


class _Blind(torch.nn.Module):
    """A network that never sees a way on: every heatmap logit is -20."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.full((x.shape[0], x.shape[2], x.shape[3]), -20.0)


def test_analytic_fallback_carries_a_blind_network_to_the_end(scene):
    from ltodo.perception.learned import LearnedParams

    c = scene.cables[0]
    cfg = TracerConfig()
    stops = LearnedTracer(_Blind(), cfg, LearnedParams(max_fallbacks=0)).trace(scene.rgb, c.pixels[0])
    assert stops.termination == Termination.ENDPOINT and stops.length < 120  # stopped after the init
    goes = LearnedTracer(_Blind(), cfg, LearnedParams(max_fallbacks=1000)).trace(scene.rgb, c.pixels[0])
    assert np.linalg.norm(goes.path[-1] - c.pixels[-1]) < 30, goes.termination
    assert np.all(goes.confidence[len(stops.path) :] < 0.2)  # those steps say they were not the network's


@pytest.mark.skipif(not WEIGHTS.exists(), reason="no shipped weights")
def test_passes_another_cables_end_beside_the_trace(scene):
    """An endpoint a few px beside the cable (another cable's tip, a plug next to it) does not stop
    the trace while the network sees its own cable going on; the cable's own end does."""
    c = scene.cables[0]
    mid = c.pixels[len(c.pixels) // 2]
    tangent = c.pixels[len(c.pixels) // 2 + 3] - c.pixels[len(c.pixels) // 2 - 3]
    normal = np.array([-tangent[1], tangent[0]]) / np.linalg.norm(tangent)
    beside = mid + 9.0 * normal
    ends = np.stack([c.pixels[0], beside, c.pixels[-1]])
    r = LearnedTracer.load(WEIGHTS).trace(scene.rgb, c.pixels[0], endpoints=ends)
    assert np.linalg.norm(r.path[-1] - c.pixels[-1]) < 30, (r.termination, r.path[-1])


def _straight_trace(first: int):
    """A straight 20-point trace along y = 50 (16 px steps) on a 400 x 100 all-cable mask, its
    confidences, and the trace context (width 6, learned steps from ``first``)."""
    from ltodo.perception.learned import _Ctx
    from ltodo.perception.mask import ColourMatch

    rgb = np.full((100, 400, 3), 200, np.uint8)
    path = [np.array([10.0 + 16 * i, 50.0]) for i in range(20)]
    ctx = _Ctx(
        np.zeros((2, 100, 400), np.float32),
        np.ones((100, 400), bool),
        ColourMatch(rgb, None),
        6.0,
        path[0],
        None,
        first,
    )
    return path, [0.9] * 20, ctx


def _repair_case(detour_pts, rejoin_at):
    """A straight 20-point trace along y = 50 with one second-best peak at index 8, 10 px off it;
    ``_extend`` scripted to walk ``detour_pts`` from there and report a rejoin at ``rejoin_at``."""

    cfg = TracerConfig()
    tracer = LearnedTracer(_Blind(), cfg)
    path, conf, ctx = _straight_trace(first=2)
    alt = np.array([10.0 + 16 * 8, 60.0])
    alts = {8: (alt, 0.4), 15: (np.array([250.0, 70.0]), 0.1)}

    def scripted(ctx_, sub, sconf, limit, rejoin=None):
        assert rejoin is not None
        if rejoin[2] != 8:  # the other second peak (index 15): scripted as a branch that never rejoins
            return Termination.ENDPOINT, {}, None
        assert np.allclose(sub[-1], alt)
        for q in detour_pts:
            sub.append(np.asarray(q, float))
            sconf.append(0.5)
        return Termination.STEP_LIMIT, {len(sub) - 1: (np.array([1.0, 1.0]), 0.3)}, rejoin_at

    tracer._extend = scripted
    return tracer._repair(ctx, path, conf, alts, 400), path


def test_repair_splices_a_rejoining_loop_and_keeps_the_rest():
    loop = [(150.0, 80.0), (170.0, 95.0), (190.0, 80.0), (186.0, 52.0)]  # round a loop, back at index 11
    out, path = _repair_case(loop, 11)
    assert out is not None
    new, conf, alts = out
    assert len(new) == 8 + 1 + len(loop) + (20 - 12) and len(conf) == len(new)
    assert np.allclose(new[8], [138.0, 60.0]) and np.allclose(new[12], [186.0, 52.0])
    assert np.allclose(new[13], path[12]) and np.allclose(new[-1], path[-1])
    shift = len(new) - 20
    assert 15 + shift in alts and np.allclose(alts[15 + shift][0], [250.0, 70.0])  # later peaks shifted
    assert 12 in alts  # the detour's own second peaks kept


def test_repair_refuses_a_shortcut_and_a_branch_that_never_rejoins():
    shortcut, _ = _repair_case([(154.0, 52.0)], 9)  # rejoins at once: not longer than what it replaces
    assert shortcut is None
    away, _ = _repair_case([(150.0, 90.0), (160.0, 99.0)], None)  # another cable: never comes back
    assert away is None


def _two_colour_scene():
    """A yellow strand along y = 50 and a red one along y = 80 on grey, 5 px thick each."""
    from ltodo.perception.mask import ColourMatch, _chroma

    rgb = np.full((120, 300, 3), 90, np.uint8)
    rgb[48:53, 20:280] = (230, 200, 40)
    rgb[78:83, 20:280] = (200, 30, 30)
    mask = (rgb != 90).any(-1)
    match = ColourMatch(rgb, _chroma(np.array([[230, 200, 40]], np.uint8)))
    return rgb, mask, match


def test_another_colours_end_is_foreign_and_an_end_off_every_cable_is_not():
    _, mask, match = _two_colour_scene()
    ends = np.array([[100.0, 50.0], [150.0, 80.0], [150.0, 20.0]])  # on yellow, on red, on the table
    assert LearnedTracer._foreign_ends(mask, match, ends).tolist() == [False, True, False]


def test_start_candidates_offer_the_ways_out_the_trace_did_not_take():
    """A tip lying on a strand (a 'T'): the trace set off right along the strand; the body (down)
    and the strand's other way (left) are offered, the body first (not straight back)."""
    from ltodo.perception.learned import _Ctx
    from ltodo.perception.mask import ColourMatch

    rgb = np.full((120, 200, 3), 90, np.uint8)
    rgb[57:64, 10:190] = (230, 200, 40)  # the strand, y = 60
    rgb[60:115, 97:104] = (230, 200, 40)  # the body, from the tip at (100, 60) down
    mask = (rgb != 90).any(-1)
    s0 = np.array([100.0, 60.0])
    path = [s0 + [16.0 * i, 0.0] for i in range(6)]
    ctx = _Ctx(np.zeros((2, 120, 200), np.float32), mask, ColourMatch(rgb, None), 7.0, s0, None, 4)
    cands = LearnedTracer(_Blind(), TracerConfig())._start_candidates(ctx, path)
    got = sorted(cands, key=lambda c: -c[0])
    assert [j for _, j, _ in got] == [1, 1]
    (_, _, body), (_, _, back) = got
    assert abs(body[0] - 100.0) < 3 and body[1] > 70, body
    assert back[0] < 90 and abs(back[1] - 60.0) < 3, back
    # A free tip (the body alone): no other way out.
    rgb[57:64, 10:190] = 90
    rgb[60:115, 97:104] = (230, 200, 40)
    mask = (rgb != 90).any(-1)
    down = [s0 + [0.0, 16.0 * i] for i in range(4)]
    ctx = _Ctx(np.zeros((2, 120, 200), np.float32), mask, ColourMatch(rgb, None), 7.0, s0, None, 4)
    assert LearnedTracer(_Blind(), TracerConfig())._start_candidates(ctx, down) == []


def test_a_way_out_of_the_start_must_come_back_past_the_start():
    """Start candidates are spliced only when their detour rejoins within the first steps (the
    tip lay on that strand); rejoining further on is a neighbour of the same colour."""

    path, conf, ctx = _straight_trace(first=4)
    loop = [(10.0, 80.0), (40.0, 95.0), (60.0, 70.0), (44.0, 52.0)]

    def tracer_rejoining_at(k):
        tracer = LearnedTracer(_Blind(), TracerConfig())

        def scripted(ctx_, sub, sconf, limit, rejoin=None):
            for q in loop:
                sub.append(np.asarray(q, float))
                sconf.append(0.5)
            return Termination.STEP_LIMIT, {}, k

        tracer._extend = scripted
        return tracer

    extra = [(0.9, 1, np.array([10.0, 66.0]))]
    out = tracer_rejoining_at(2)._repair(ctx, path, conf, {}, 400, extra)
    assert out is not None and np.allclose(out[0][1], [10.0, 66.0]) and np.allclose(out[0][-1], path[-1])
    assert tracer_rejoining_at(9)._repair(ctx, path, conf, {}, 400, extra) is None


def test_a_trace_ending_implausibly_soon_takes_the_starts_longer_way_out():
    """The free end touches a strand that ends 50 px away and the first step goes up that strand;
    the trace ends on the long body's far end instead (and does not without ``min_length``)."""
    from ltodo.perception.learned import LearnedParams

    rgb = np.full((180, 420, 3), 90, np.uint8)
    rgb[48:104, 97:104] = (230, 200, 40)  # the strand, ending at (100, 50)
    rgb[97:104, 100:392] = (230, 200, 40)  # the body, from the tip at (100, 100) to (390, 100)
    ends = np.array([[100.0, 50.0], [390.0, 100.0]])

    def trace(min_length):
        params = LearnedParams(max_fallbacks=60, min_length=min_length)
        return LearnedTracer(_Blind(), TracerConfig(), params).trace(rgb, (100.0, 92.0), endpoints=ends)

    r = trace(200.0)
    assert np.linalg.norm(r.path[-1] - [390.0, 100.0]) < 25, (r.termination, r.path[-1])
    assert r.termination == Termination.ENDPOINT
    assert np.linalg.norm(trace(0.0).path[-1] - [100.0, 50.0]) < 10  # the strand's end, as it went


def _tip_on_a_strand():
    """A tip lying on a long strand (y = 60, x 10..390) with the body going down from (200, 60)
    to (200, 300): the image, its mask and the tip."""
    rgb = np.full((320, 400, 3), 90, np.uint8)
    rgb[57:64, 10:390] = (230, 200, 40)
    rgb[60:302, 197:204] = (230, 200, 40)
    return rgb, (rgb != 90).any(-1), np.array([200.0, 60.0])


def test_start_candidates_ignore_where_the_trace_comes_back_later():
    """The trace set off right along the strand and, much later, came back up the body to the
    tip (a retrace): the body is still a way out it did not take."""
    from ltodo.perception.learned import _Ctx
    from ltodo.perception.mask import ColourMatch

    rgb, mask, s0 = _tip_on_a_strand()
    right = [s0 + [16.0 * i, 0.0] for i in range(6)]
    back_up = [np.array([200.0, 60.0 + 16.0 * i]) for i in range(5, 0, -1)]
    ctx = _Ctx(np.zeros((2, 320, 400), np.float32), mask, ColourMatch(rgb, None), 7.0, s0, None, 4)
    cands = LearnedTracer(_Blind(), TracerConfig())._start_candidates(ctx, right + back_up)
    assert any(abs(a[0] - 200.0) < 3 and a[1] > 70 for _, _, a in cands), cands


def test_a_retracing_trace_takes_the_starts_way_out_that_ends(monkeypatch):
    """The first steps go right along the strand the tip lies on and the trace retraces; of the
    other ways out (left: retraces too; down the body: ends, 240 px on), the one that ends is
    kept. A trace that ends well is never replaced."""
    from ltodo.perception import learned
    from ltodo.perception.trace import TraceResult

    rgb, mask, s0 = _tip_on_a_strand()
    ends = np.array([[200.0, 300.0]])
    tracer = LearnedTracer(_Blind(), TracerConfig())

    class RightAlongTheStrand:  # the analytic first steps, scripted: they set off right
        def __init__(self, _params) -> None:
            pass

        def trace_mask(self, *_a, **_k) -> TraceResult:
            pts = np.array([s0 + [16.0 * i, 0.0] for i in range(5)])
            return TraceResult(pts, np.ones(len(pts)), Termination.STEP_LIMIT)

    monkeypatch.setattr(learned, "AnalyticTracer", RightAlongTheStrand)
    outcome = {"main": Termination.RETRACE}

    def scripted(ctx_, sub, sconf, limit, rejoin=None):
        last, d = np.asarray(sub[-1]), np.asarray(sub[-1]) - np.asarray(sub[-2])
        kind = "main" if len(sub) > 2 else ("down" if d[1] > abs(d[0]) else "side")
        n = {"main": 12, "down": int((300.0 - last[1]) // 16), "side": 6}[kind]
        for i in range(1, n + 1):
            sub.append(last + (d / np.linalg.norm(d)) * 16.0 * i)
            sconf.append(0.5)
        term = {"main": outcome["main"], "down": Termination.ENDPOINT, "side": Termination.RETRACE}[kind]
        return term, {}, None

    tracer._extend = scripted
    r = tracer.trace(rgb, s0, endpoints=ends, mask=mask)
    assert r.termination == Termination.ENDPOINT
    assert abs(r.path[-1][0] - 200.0) < 3 and r.path[-1][1] > 280, r.path[-1]
    outcome["main"] = Termination.EDGE  # the first way out ends: nothing else is tried
    r = tracer.trace(rgb, s0, endpoints=ends, mask=mask)
    assert r.termination == Termination.EDGE and abs(r.path[-1][1] - 60.0) < 3, r.path[-1]
