"""Learned tracer: a tiny U-Net predicts the next point from a heading-aligned crop.

Per step (handloom-notes section 1, made small for CPU):

1. Crop ``crop_px`` x ``crop_px`` pixels around the last point, rotated so the current heading
   points along +x, sampled at ``crop_scale`` image pixels per crop pixel (32 px at 2.0 covers 64
   image pixels, like the reference's 65-px crop, at a ninth of its 96 x 96 input) with bilinear
   ``grid_sample``.
2. Channels: grey level; colour distance from the table (background estimate of
   :mod:`ltodo.perception.mask`), which makes the input largely colour-independent; and the recent
   trace (last ``history`` points, ``step_px`` apart) drawn as a line whose intensity rises from
   0.5 (oldest) to 1.0 (newest).
3. The network outputs one heatmap logit per crop pixel; the next point is the soft-argmax
   around the peak, limited to cable pixels, rotated back into the image.

Stopping: EDGE (within ``edge_margin`` of the border), ENDPOINT (the heatmap peak falls below
``stop_prob`` and the mask does not plainly go on, or a given endpoint is reached), RETRACE (the
last three steps run along cable already traced, :func:`~ltodo.perception.trace.is_retrace`),
STEP_LIMIT. The appendix's failure modes, and what each step does about them:

- *retracing a loop*: a detected retrace first backtracks (up to ``max_backtracks`` times) to the
  step where it began and takes the second-best heatmap peak there instead: the usual cause is a
  wrong turn at a crossing, and the other strand is then the second peak; a trace that still
  retraces may have set off along the strand its tip lies on (a tip on a crossing), so every
  other way out of the start is traced too, and one that ends (or, failing that, the longest)
  is kept;
- *stepping onto a parallel cable*: the heatmap is weighted by the start cable's colours (several,
  for a banded cable: :meth:`~ltodo.perception.mask.ColourMatch.along`), and a given endpoint
  stops the trace only when it lies on the trace's line and the network does not see its own
  cable going on (a trace passes other cables' ends and plugs);
- *skipping a loop*: after the trace, second-best peaks on cable it never covered are followed
  until they rejoin the trace the same way round after a longer way; that loop is spliced in
  (:meth:`LearnedTracer._repair`); the analytic first steps keep second peaks too, and where the
  free end lies on a strand of its own colour, the other ways out of the start are tried the same
  way (such a detour must come back past the start);
- *an end of another cable on the trace's line*: a given end with no cable of the start's colour
  around it is another cable's and never stops the trace;
- *stopping short* (a bend the network has not learned): where the peak is below ``stop_prob`` but
  the mask plainly goes on, one analytic step is taken instead (at most ``max_fallbacks``);
- *leaving the image*: EDGE.

The first points come from the analytic tracer (``init_steps`` steps), which fixes the direction.

The network runs on onnxruntime (``runtime="onnx"``: its export, ``models/tracer/tracer.onnx``)
or in torch (``runtime="torch"``, the default here: the weights themselves). Everything torch
(the U-Net, the batched crops training cuts, loading the weights) is in
:mod:`ltodo.perception.tracer_net`, imported only on the torch path, so tracing on onnx needs no
torch installed.

Example, with the shipped weights, from one end of a procedural cable to the other:

>>> from ltodo.perception.learned import LearnedTracer
>>> from ltodo.perception.pipeline import DEFAULT_WEIGHTS
>>> from ltodo.perception.synth import SynthParams, render
>>> sample = render(7, SynthParams(width=516, height=386))
>>> tracer = LearnedTracer.load(DEFAULT_WEIGHTS)  # models/tracer/tracer.pt
>>> x, y = sample.cables[0].pixels[0]
>>> result = tracer.trace(sample.rgb, start=(float(x), float(y)))
>>> result.termination.name, bool(np.linalg.norm(result.path[-1] - sample.cables[0].pixels[-1]) < 10)
('ENDPOINT', True)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ltodo.image_ops import bilinear, rotated_grid
from ltodo.onnx_runtime import OnnxModel, check_runtime, choose_runtime, load_exported
from ltodo.perception.analytic import AnalyticParams, AnalyticTracer, cable_width, snap
from ltodo.perception.mask import ColourMatch, cable_mask, check_rgb, colour_distance, colour_match_at
from ltodo.perception.trace import (
    Termination,
    TraceResult,
    arc_length,
    is_retrace,
    near_any,
    near_edge,
    resample,
    retrace_start,
)

if TYPE_CHECKING:
    from torch import nn

    from ltodo.perception.tracer_net import CropNet


@dataclass(frozen=True)
class TracerConfig:
    """Geometry of the crops and the network width. Saved with the weights."""

    crop_px: int = 32
    crop_scale: float = 2.0  # image px per crop px
    step_px: float = 16.0  # image px per step (training labels at step x U(0.8, 1.2))
    history: int = 4  # conditioning points
    base: int = 8  # channels of the first U-Net level
    sigma: float = 1.0  # Gaussian label, crop px


@dataclass(frozen=True)
class LearnedParams:
    """Inference tunables (pixels)."""

    stop_prob: float = 0.2
    edge_margin: float = 8.0
    endpoint_radius: float = 15.0
    endpoint_peak: float = 0.5  # at a given endpoint, go on only when the heatmap peak is above this
    max_steps: int = 400
    init_steps: int = 4
    snap_radius: float = 15.0
    colour_weight: float = 0.7  # heatmap kept on cable of another colour than the start: 1 - this
    colour_ahead: tuple[float, ...] = (0.6, 1.2)  # also look this far beyond a candidate (x its step)
    max_backtracks: int = 3  # retries with the second-best peak after a detected retrace
    max_fallbacks: int = 8  # analytic steps taken where the network's peak is below stop_prob
    max_repairs: int = 2  # skipped loops put back per trace (0: off)
    repair_tries: int = 4  # second-best peaks on uncovered cable followed per repair
    repair_steps: int = 60  # steps a detour may take before it must rejoin the trace
    threads: int = 1  # network threads while tracing: one small crop per step gains nothing from more
    min_length: float = 200.0  # a trace ending at an endpoint sooner tries the start's other ways out


def image_features(rgb: np.ndarray, dist: np.ndarray | None = None) -> np.ndarray:
    """(2, H, W) float32: grey level in 0..1 and colour distance from the table / 100 (clipped at 1.5).

    ``dist``: a precomputed :func:`~ltodo.perception.mask.colour_distance` of ``rgb``. numpy, so
    tracing needs no torch; training wraps it in a tensor (``torch.from_numpy``, the same numbers)."""
    rgb = check_rgb(rgb)
    grey = (rgb[..., 0].astype(np.float32) + rgb[..., 1] + rgb[..., 2]) / (3 * 255.0)  # not .mean(-1): slow
    dist = colour_distance(rgb) if dist is None else dist
    return np.stack([grey, np.clip(dist / 100.0, 0.0, 1.5)]).astype(np.float32)


class LearnedTracer:
    """Autoregressive tracing with :class:`~ltodo.perception.tracer_net.TinyUNet`; initialised by
    the analytic tracer. ``model`` (a torch network, runtime torch) or ``onnx`` (its export, runtime
    onnx: no torch imported at all)."""

    name = "learned"

    def __init__(
        self,
        model: nn.Module | None,
        cfg: TracerConfig,
        params: LearnedParams | None = None,
        onnx: OnnxModel | None = None,
    ) -> None:
        self.model, self.runtime = choose_runtime(model, onnx)
        self.onnx = onnx
        self.cfg = cfg
        self.p = params or LearnedParams()
        self._uv: tuple[np.ndarray, np.ndarray] | None = None
        self._torch_net: CropNet | None = None  # the network's call on the torch runtime
        if self.model is not None:
            from ltodo.perception.tracer_net import CropNet

            self._torch_net = CropNet(self.model, cfg.crop_px)

    @classmethod
    def load(
        cls, path: str | Path, params: LearnedParams | None = None, runtime: str = "torch"
    ) -> LearnedTracer:
        """Load weights written by :func:`ltodo.perception.train.train`; ``runtime`` ``onnx``: the
        network exported from them (``tracer.onnx`` beside them, :mod:`ltodo.onnx_runtime`), with
        no torch; ``torch`` needs torch (the ``train`` extra; ImportError saying so without it)."""
        if check_runtime(runtime) == "onnx":
            net = load_exported(path, "ltodo-tracer", (params or LearnedParams()).threads)
            return cls(None, TracerConfig(**net.config), params, onnx=net)
        from ltodo.perception.tracer_net import load_weights

        model, cfg = load_weights(path)
        return cls(model, cfg, params)

    def save(self, path: str | Path) -> None:
        """The torch weights and the config (:func:`~ltodo.perception.tracer_net.save_weights`)."""
        if self.model is None:
            raise ValueError("an exported (onnx) tracer has no torch weights to save")
        from ltodo.perception.tracer_net import save_weights

        save_weights(path, self.model, self.cfg)

    def crop_input(self, feats: np.ndarray, at: np.ndarray, ang: float, hist: np.ndarray):
        """One crop's network input (3, S, S) and the image pixel (S, S, 2) under each crop pixel.

        The same numbers as :func:`~ltodo.perception.tracer_net.make_input` (a test checks), in
        plain numpy: for one small crop per step, torch's per-call overhead (meshgrid, grid_sample
        set-up) costs more than the arithmetic, and the onnx runtime needs no torch at all."""
        cfg = self.cfg
        s = cfg.crop_px
        if self._uv is None:
            j = (np.arange(s, dtype=np.float64) - (s - 1) / 2.0) * cfg.crop_scale
            v, u = np.meshgrid(j, j, indexing="ij")
            self._uv = (u, v)
        u, v = self._uv
        x, y = rotated_grid(at, ang, u, v)
        img = bilinear(feats, x, y)
        ca, sa = math.cos(ang), math.sin(ang)
        c = (s - 1) / 2.0
        d = np.asarray(hist, dtype=np.float64) - at
        hc = np.stack(
            [
                (ca * d[:, 0] + sa * d[:, 1]) / cfg.crop_scale + c,
                (-sa * d[:, 0] + ca * d[:, 1]) / cfg.crop_scale + c,
            ],
            1,
        )
        # Only pixels within 2 px of the history's bounding box can be drawn (1.5 px lines).
        lo = np.clip(np.floor(hc.min(0) - 2).astype(int), 0, s)
        hi = np.clip(np.ceil(hc.max(0) + 3).astype(int), 0, s)
        trace = np.zeros((s, s))
        if (hi > lo).all():
            gx, gy = np.meshgrid(np.arange(lo[0], hi[0]), np.arange(lo[1], hi[1]))
            pc = np.stack([gx.ravel(), gy.ravel()], 1).astype(np.float64)
            a, b = hc[:-1], hc[1:]
            ab = b - a
            den = np.maximum((ab * ab).sum(-1), 1e-6)[:, None]
            t = np.clip(((pc[None] - a[:, None]) * ab[:, None]).sum(-1) / den, 0, 1)
            dd = pc[None] - (a[:, None] + t[..., None] * ab[:, None])
            near = dd[..., 0] ** 2 + dd[..., 1] ** 2 < 1.5**2
            inten = np.linspace(0.5, 1.0, len(hc) - 1)[:, None]
            trace[gy.ravel(), gx.ravel()] = (inten * near).max(0)
        inp = np.concatenate([img, trace[None]], 0).astype(np.float32)
        return inp, np.stack([x, y], -1)

    def _step(self, feats: np.ndarray, at: np.ndarray, ang: float, hist: np.ndarray):
        """Heatmap (S, S) of one crop and the image pixel (S, S, 2) under each crop pixel."""
        inp, pix = self.crop_input(feats, at, ang, hist)
        if self.onnx is not None:
            return self.onnx(inp[None])[0], pix
        return self._torch_net(inp), pix

    def _fallback_step(
        self, mask: np.ndarray, arr: np.ndarray, width: float, match: ColourMatch
    ) -> np.ndarray | None:
        """One analytic step from the end of ``arr`` along its heading, or None when the mask ends
        there or the step lands on cable this trace has already covered (a retrace, not a way on)."""
        d = arr[-1] - arr[-2]
        sub = AnalyticTracer(AnalyticParams(max_steps=2))
        try:
            r = sub.trace_mask(mask, arr[-1], heading=d, match=match)
        except ValueError:
            return None
        if r.termination != Termination.STEP_LIMIT or len(r.path) < 2:
            return None
        q = r.path[1]
        if np.linalg.norm(q - arr[-1]) < 0.5 * self.cfg.step_px:
            return None
        old = resample(arr[:-2], 2.0) if len(arr) > 3 else arr[:1]
        if np.sqrt(((old - q) ** 2).sum(1)).min() < max(0.8 * width, 5.0):
            return None
        return q

    def trace(
        self,
        rgb: np.ndarray,
        start,
        endpoints=None,
        max_steps: int | None = None,
        mask: np.ndarray | None = None,
        feats: np.ndarray | None = None,
    ) -> TraceResult:
        """Trace from ``start`` (x, y). Raises ValueError when ``start`` is not on a cable.

        ``mask``, ``feats``: the image's cable mask and :func:`image_features`, when already
        computed (one image, several traces). On the torch runtime torch runs ``params.threads``
        threads meanwhile; onnxruntime's session was made with that many."""
        if self._torch_net is None:
            return self._trace(rgb, start, endpoints, max_steps, mask, feats)
        from ltodo.perception.tracer_net import torch_threads

        with torch_threads(self.p.threads):
            return self._trace(rgb, start, endpoints, max_steps, mask, feats)

    def _trace(self, rgb, start, endpoints, max_steps, mask, feats) -> TraceResult:
        p, cfg = self.p, self.cfg
        rgb = check_rgb(rgb)
        if mask is None or feats is None:
            dist = colour_distance(rgb)
            mask = cable_mask(rgb, dist=dist) if mask is None else mask
            feats = image_features(rgb, dist) if feats is None else feats
        fnp = np.asarray(feats, dtype=np.float32)
        limit = max_steps or p.max_steps
        start = np.asarray(start, dtype=np.float64).reshape(2)
        s0 = snap(mask, start, p.snap_radius)
        if s0 is None:
            raise ValueError(f"start pixel ({start[0]:.1f}, {start[1]:.1f}) is not on a cable")
        width = float(np.clip(cable_width(mask, s0), 4.0, 30.0))
        match = colour_match_at(rgb, mask, s0, width)
        init = AnalyticTracer(AnalyticParams(max_steps=p.init_steps)).trace_mask(
            mask,
            s0,
            None,
            match=match,  # given ends: judged by the learned loop, which sees more
        )
        if len(init.path) < 2:
            return TraceResult(init.path, init.confidence, init.termination, self.name)
        path = list(resample(init.path, cfg.step_px))
        match = match.along(init.path, mask)
        # The width at the tip is too wide where the tip lies on another strand (the mask there
        # is both): take the median along the first steps instead.
        width = float(np.clip(np.median([cable_width(mask, q) for q in path[1:]]), 4.0, 30.0))
        ends = None if endpoints is None else np.asarray(endpoints, dtype=np.float64).reshape(-1, 2)
        foreign = None if ends is None else self._foreign_ends(mask, match, ends)
        ctx = _Ctx(fnp, mask, match, width, s0, ends, len(path), foreign)
        conf = [1.0] * len(path)
        short = arc_length(np.asarray(path))[-1] < p.min_length
        if init.termination == Termination.STEP_LIMIT:
            term, alts, _ = self._extend(ctx, path, conf, limit)
        elif init.termination == Termination.ENDPOINT and short:
            term, alts = init.termination, {}
        else:
            return TraceResult(init.path, init.confidence, init.termination, self.name)
        alts = {**self._init_alts(ctx, path), **alts}
        extra = self._start_candidates(ctx, path)
        implausible = term == Termination.ENDPOINT and arc_length(np.asarray(path))[-1] < p.min_length
        if extra and (implausible or term == Termination.RETRACE):
            # Either an end this close, which is not plausible for a cable, or a trace that ran
            # back onto itself: the first step may have gone along the strand the tip lies on
            # (the tip touches another strand, or lies on a crossing). Trace every other way out
            # of the start and keep the best: one that ends (at an end or the border) no sooner
            # than plausible over one that does not, the longer of two alike.
            def rank(t: Termination, pts: list) -> tuple[bool, float]:
                length = float(arc_length(np.asarray(pts))[-1])
                return t in (Termination.ENDPOINT, Termination.EDGE) and length >= p.min_length, length

            best = rank(term, path)
            for _, _, a in sorted(extra, key=lambda t: -t[0]):
                sub, sconf = [path[0], a], [conf[0], 0.5]
                t2, alts2, _ = self._extend(dataclasses.replace(ctx, first=2), sub, sconf, limit)
                if (r2 := rank(t2, sub)) > best:
                    path, conf, term, alts, best = sub, sconf, t2, alts2, r2
            extra = []
        for _ in range(p.max_repairs):
            repaired = self._repair(ctx, path, conf, alts, limit, extra)
            if repaired is None:
                break
            path, conf, alts = repaired
            extra = []
        return TraceResult(np.asarray(path), np.asarray(conf), term, self.name)

    @staticmethod
    def _foreign_ends(mask: np.ndarray, match: ColourMatch, ends: np.ndarray) -> np.ndarray:
        """Which given ends are plainly another cable's: cable pixels around the end (+-2 px),
        none of them the start's colour. Such an end never stops the trace (it ends another
        cable lying across or against this one); an end off every cable counts as this one's."""
        h, w = mask.shape
        out = np.zeros(len(ends), dtype=bool)
        for i, (x, y) in enumerate(np.rint(ends).astype(int)):
            xa, xb, ya, yb = max(0, x - 2), min(w, x + 3), max(0, y - 2), min(h, y + 3)
            if xa >= xb or ya >= yb or not mask[ya:yb, xa:xb].any():
                continue
            gy, gx = np.mgrid[ya:yb, xa:xb]
            out[i] = float((match[gy, gx] * mask[ya:yb, xa:xb]).max()) < 0.3
        return out

    def _init_alts(self, ctx: _Ctx, path: list) -> dict:
        """Second-best peaks along the analytic first steps (which keep none), so that a loop
        skipped right after the start can be put back like any other (:meth:`_repair`)."""
        cfg, p = self.cfg, self.p
        s = cfg.crop_px
        c = (s - 1) / 2.0
        sep2 = float(np.clip(0.7 * ctx.width / cfg.crop_scale, 2.5, 4.0)) ** 2
        grid_y, grid_x = np.mgrid[0:s, 0:s]
        alts = {}
        for i in range(1, min(ctx.first, len(path)) - 1):
            arr = np.asarray(path[: i + 1])
            prob, _, _, _, _, ang = self._heat(ctx, arr)
            # The step taken, in crop pixels: mask out around it, keep the best of the rest.
            dq = (path[i + 1] - arr[-1]) / cfg.crop_scale
            ca, sa = math.cos(ang), math.sin(ang)
            u, v = ca * dq[0] + sa * dq[1] + c, -sa * dq[0] + ca * dq[1] + c
            other = np.where((grid_y - v) ** 2 + (grid_x - u) ** 2 > sep2, prob, 0.0)
            k2 = int(np.argmax(other))
            if other.flat[k2] >= p.stop_prob * (1.0 - p.colour_weight):
                alts[i + 1] = (self._to_image(prob, k2, arr[-1], ang), float(other.flat[k2]))
        return alts

    def _start_candidates(self, ctx: _Ctx, path: list) -> list:
        """Other ways out of the start than the one taken, as repair candidates at index 1.

        Where the free end lies on a strand of its own cable (or of one of the same colour), the
        first step may set off along that strand and leave out the cable between the tip and
        where it passes under it. The cable of the start's colour on a ring around the start
        shows every way out; those the trace does not cover are tried, the least opposite to the
        step taken first (the strand the tip lies on leaves both ways, one of them straight
        back). Two rings: one step out (a small loop at the tip), and two widths out (clear of
        the wide blob a tip lying on a strand makes)."""
        first = np.asarray(path[1]) - ctx.s0
        first = first / (np.linalg.norm(first) + 1e-9)
        dense = resample(np.asarray(path), 2.0)
        out: list = []
        for r in sorted({float(self.cfg.step_px), max(float(self.cfg.step_px), 2.0 * ctx.width)}):
            # The way the trace left the start: its first stretch only (a trace that comes back
            # past the start later, e.g. one that retraces, does not close the other ways out).
            went = dense[: int(np.ceil((r + 2 * ctx.width) / 2.0)) + 1]
            for a in self._ring_exits(ctx, r):
                if np.sqrt(((went - a) ** 2).sum(1)).min() < ctx.width:
                    continue  # the way the trace went
                u = (a - ctx.s0) / r
                if any(float(u @ ((b - ctx.s0) / np.linalg.norm(b - ctx.s0))) > 0.94 for _, _, b in out):
                    continue  # the same way out, seen on the other ring
                out.append((0.75 + 0.25 * float(u @ first), 1, a))
        return out

    @staticmethod
    def _ring_exits(ctx: _Ctx, r: float) -> list:
        """Middles of the arcs of cable of the start's colour on the circle of radius ``r`` about
        the start (none when the circle lies wholly on or off such cable)."""
        mask = ctx.mask
        ang = np.linspace(0.0, 2 * np.pi, 72, endpoint=False)
        ring = ctx.s0[None] + r * np.stack([np.cos(ang), np.sin(ang)], 1)
        h, w = mask.shape
        xi = np.clip(np.rint(ring[:, 0]).astype(int), 0, w - 1)
        yi = np.clip(np.rint(ring[:, 1]).astype(int), 0, h - 1)
        inside = (ring[:, 0] >= 0) & (ring[:, 0] < w) & (ring[:, 1] >= 0) & (ring[:, 1] < h)
        on = inside & (mask[yi, xi] > 0) & (ctx.match[yi, xi] > 0.5)
        if on.all() or not on.any():
            return []
        # Arcs of consecutive "on" samples, starting the scan at an "off" one.
        k0 = int(np.argmin(on))
        arcs, cur = [], []
        for k in range(k0, k0 + len(ang)):
            if on[k % len(ang)]:
                cur.append(k)
            elif cur:
                arcs.append(cur)
                cur = []
        if cur:
            arcs.append(cur)
        return [ring[arc[len(arc) // 2] % len(ang)] for arc in arcs]

    def _repair(self, ctx: _Ctx, path: list, conf: list, alts: dict, limit: int, extra=()):
        """Put back a loop the trace skipped, or None when there is none to put back.

        The "skips a loop" failure: where the cable touches itself side by side, the trace steps
        onto the later strand and leaves out the cable in between. The second-best heatmap peak at
        that step lies on cable this trace never covered; tracing on from it, a skipped loop comes
        back onto the trace further along, running the same way, after a longer way round. That
        detour is spliced in; a branch that never rejoins (another cable) changes nothing."""
        p = self.p
        arr = np.asarray(path)
        dense = resample(arr, 2.0)
        idx = np.interp(arc_length(dense), arc_length(arr), np.arange(len(arr)))
        cands = []
        # A way out of the start must come back past the start itself (onto the trace's first
        # two steps): the tip lies on that strand. Rejoining further on is a neighbour of the
        # same colour, or of a colour the tip's own pixels mix with.
        items = [(j, a, pa, None) for j, (a, pa) in alts.items()]
        items += [(j, a, pa, 2) for pa, j, a in extra]
        for j, a, pa, kmax in items:
            if j < 1 or j >= len(path) - 1:
                continue
            ai = np.clip(np.rint(a).astype(int), 0, [ctx.mask.shape[1] - 1, ctx.mask.shape[0] - 1])
            if self._colour_near(ctx, ai) < 0.3:
                continue
            if np.sqrt(((dense - a) ** 2).sum(1)).min() < 0.45 * ctx.width:
                continue  # on cable the trace covers (the same strand, or the other of a crossing)
            cands.append((pa, j, a, kmax))
        for pa, j, a, kmax in sorted(cands, key=lambda t: -t[0])[: p.repair_tries]:
            sub, sconf = list(path[:j]) + [a], list(conf[:j]) + [pa * 0.5]
            budget = min(p.repair_steps, limit - len(sub))
            if budget <= 0:
                continue
            _, salts, k = self._extend(ctx, sub, sconf, len(sub) + budget, rejoin=(dense, idx, j))
            if k is None or (kmax is not None and k > kmax):
                continue
            skipped = float(arc_length(arr[j - 1 : k + 1])[-1]) if k >= j else 0.0
            detour = float(arc_length(np.asarray(sub[j - 1 :]))[-1])
            if detour < skipped + 3 * ctx.width:
                continue
            shift = len(sub) - (k + 1)
            new_alts = {i: v for i, v in alts.items() if i < j}
            new_alts.update({i: v for i, v in salts.items() if j <= i < len(sub)})
            new_alts.update({i + shift: v for i, v in alts.items() if i > k})
            return sub + list(path[k + 1 :]), sconf + list(conf[k + 1 :]), new_alts
        return None

    @staticmethod
    def _colour_near(ctx: _Ctx, at: np.ndarray) -> float:
        """Best colour match on cable within half a width of pixel ``at``: a single pixel may be a
        highlight (whitened, so another chromaticity) on a cable of the start's colour."""
        r = max(1, int(round(0.5 * ctx.width)))
        h, w = ctx.mask.shape
        xa, xb, ya, yb = max(0, at[0] - r), min(w, at[0] + r + 1), max(0, at[1] - r), min(h, at[1] + r + 1)
        gy, gx = np.mgrid[ya:yb, xa:xb]
        return float((ctx.match[gy, gx] * ctx.mask[ya:yb, xa:xb]).max())

    def _heat(self, ctx: _Ctx, arr: np.ndarray):
        """The network's view one step on from the end of ``arr`` (at least two points).

        Returns the heatmap kept to cable pixels and weighted to the start's colour, its plain
        peak before the colour weighting (the stop tests use that: an under-crossing is another
        colour on top), the image pixel under each crop pixel with its rounded coordinates, and
        the heading angle the crop was rotated by."""
        p, cfg, mask, match = self.p, self.cfg, ctx.mask, ctx.match
        hist = resample(arr, cfg.step_px)[-cfg.history :]
        if len(hist) < cfg.history:
            hist = np.concatenate([np.repeat(hist[:1], cfg.history - len(hist), 0), hist])
        d = arr[-1] - arr[-2]
        ang = math.atan2(d[1], d[0])
        prob, pix = self._step(ctx.fnp, arr[-1], ang, hist)
        xi = np.clip(np.rint(pix[..., 0]).astype(int), 0, mask.shape[1] - 1)
        yi = np.clip(np.rint(pix[..., 1]).astype(int), 0, mask.shape[0] - 1)
        prob = prob * mask[yi, xi]
        # Prefer the start's colour where cables of other colours cross or touch this one. The
        # colour of a candidate is its own or that of the cable a little further the same way,
        # whichever matches better: where this cable passes under another, the point on top is
        # the other's colour but the cable beyond it is this one's.
        pk = float(prob.max())
        # Only where the network sees something: elsewhere the weight cannot make a peak (every
        # use of the weighted map needs at least stop_prob * (1 - colour_weight) >> 1e-3).
        sel = prob > 1e-3
        own = np.zeros_like(prob)
        if sel.any():
            at = pix[sel]
            o = match[yi[sel], xi[sel]]
            for ahead in p.colour_ahead:
                ext = at + ahead * (at - arr[-1])
                xe = np.clip(np.rint(ext[:, 0]).astype(int), 0, mask.shape[1] - 1)
                ye = np.clip(np.rint(ext[:, 1]).astype(int), 0, mask.shape[0] - 1)
                o = np.maximum(o, match[ye, xe] * mask[ye, xe])
            own[sel] = o
        prob = prob * (1.0 - p.colour_weight + p.colour_weight * own)
        return prob, pk, pix, xi, yi, ang

    def _to_image(self, prob: np.ndarray, k: int, at: np.ndarray, ang: float) -> np.ndarray:
        """Image point of heatmap peak ``k`` (flat index): the soft-argmax over its 5 x 5
        neighbourhood, rotated back from the crop at ``at`` turned by ``ang``."""
        cfg = self.cfg
        s = cfg.crop_px
        c = (s - 1) / 2.0
        r, col = divmod(k, s)
        ra, rb, ca_, cb = max(0, r - 2), min(s, r + 3), max(0, col - 2), min(s, col + 3)
        win = prob[ra:rb, ca_:cb]
        gy, gx = np.mgrid[ra:rb, ca_:cb]
        cy, cx = (win * gy).sum() / win.sum(), (win * gx).sum() / win.sum()
        u, v = (cx - c) * cfg.crop_scale, (cy - c) * cfg.crop_scale
        ca, sa = math.cos(ang), math.sin(ang)
        return at + np.array([ca * u - sa * v, sa * u + ca * v])

    def _extend(self, ctx: _Ctx, path: list, conf: list, limit: int, rejoin=None):
        """Step on from ``path`` (in place) until a stop; returns (termination, second-best peaks
        by path index, rejoin index). With ``rejoin`` = (dense earlier trace, its path indices,
        j), stepping also stops when the new point runs onto that trace (from index ``j - 3`` on)
        the same way round, after a way round of at least five widths; the index there is returned
        (else None)."""
        p, cfg = self.p, self.cfg
        mask, match, width, s0, ends, first = ctx.mask, ctx.match, ctx.width, ctx.s0, ctx.ends, ctx.first
        term = Termination.STEP_LIMIT
        s = cfg.crop_px
        grid_y, grid_x = np.mgrid[0:s, 0:s]
        # A second peak this far (crop px) from the best is another strand: about a cable width,
        # so that strands side by side count, 2.5 to 4 crop px.
        sep2 = float(np.clip(0.7 * width / cfg.crop_scale, 2.5, 4.0)) ** 2
        alts: dict[int, tuple[np.ndarray, float]] = {}  # path index -> second-best point there
        backtracks = 0
        fallbacks = 0
        for _ in range(max(0, limit - len(path))):
            arr = np.asarray(path)
            d = arr[-1] - arr[-2]
            prob, pk, pix, xi, yi, ang = self._heat(ctx, arr)
            k = int(np.argmax(prob))
            if ends is not None and len(path) > first:
                # At a given endpoint, stop unless the network clearly sees this cable go on, on
                # cable of its own colour: a trace passes other cables' ends (plugs side by side, a
                # tip touching it), but must not run on into the plug or adapter it ends in.
                # An end beside the trace (off its line by more than about half a width) is not
                # this cable's: that is another cable's tip or plug the trace passes.
                j = near_any(arr[-1], ends, p.endpoint_radius)
                goes_on = pk >= p.endpoint_peak and float(match[yi.flat[k], xi.flat[k]]) > 0.5
                if j >= 0 and np.linalg.norm(ends[j] - s0) > 3 * p.endpoint_radius and not goes_on:
                    rel, u = ends[j] - arr[-1], d / (np.linalg.norm(d) + 1e-9)
                    goes_on = abs(rel[0] * u[1] - rel[1] * u[0]) > max(0.6 * width, 5.0) and pk >= p.stop_prob
                if j >= 0 and ctx.foreign is not None and ctx.foreign[j]:
                    goes_on = pk >= p.stop_prob
                if j >= 0 and np.linalg.norm(ends[j] - s0) > 3 * p.endpoint_radius and not goes_on:
                    term = Termination.ENDPOINT
                    break
            if pk < p.stop_prob:
                # The network sees no continuation. Where the mask plainly goes on (a tight bend,
                # a strand the network has not learned), take one analytic step instead of stopping.
                q = self._fallback_step(mask, arr, width, match) if fallbacks < p.max_fallbacks else None
                if q is None:
                    term = (
                        Termination.EDGE
                        if near_edge(arr[-1], mask.shape, 2 * width + p.edge_margin)
                        else Termination.ENDPOINT
                    )
                    break
                fallbacks += 1
                path.append(q)
                conf.append(pk)
                continue
            q = self._to_image(prob, k, arr[-1], ang)
            # The best clearly different peak, kept in case this step turns out to start a retrace.
            r0, c0 = divmod(k, s)
            other = np.where((grid_y - r0) ** 2 + (grid_x - c0) ** 2 > sep2, prob, 0.0)
            k2 = int(np.argmax(other))
            if other.flat[k2] >= p.stop_prob * (1.0 - p.colour_weight):
                alts[len(path)] = (self._to_image(prob, k2, arr[-1], ang), float(other.flat[k2]))
            path.append(q)
            conf.append(pk)
            if rejoin is not None and arc_length(arr[rejoin[2] - 1 :])[-1] > 5 * width:
                # A loop may close where it left (a crossing at a shallow angle) or further on.
                dense, idx, j0 = rejoin
                dd = np.sqrt(((dense - q) ** 2).sum(1))
                i = int(np.argmin(np.where(idx >= j0 - 3, dd, np.inf)))
                if dd[i] < 0.6 * width and idx[i] >= j0 - 3:
                    tang = dense[min(i + 1, len(dense) - 1)] - dense[max(i - 1, 0)]
                    head = q - arr[-1]
                    cos = float(tang @ head) / (np.linalg.norm(tang) * np.linalg.norm(head) + 1e-9)
                    if cos > 0.7:
                        return Termination.STEP_LIMIT, alts, int(np.ceil(idx[i]))
            if near_edge(q, mask.shape, p.edge_margin):
                term = Termination.EDGE
                break
            radius = max(0.6 * width, 4.0)
            if is_retrace(np.asarray(path), radius=radius, window=3 * cfg.step_px, skip=3 * cfg.step_px):
                # Backtrack: take the second-best peak at the step where the retrace began, or
                # within two steps of it (the wrong turn is often taken on the crossing itself,
                # a step after the trace first touched its old cable): the strongest of those
                # second peaks, at most ``max_backtracks`` times per trace.
                i = retrace_start(np.asarray(path), radius, 3 * cfg.step_px)
                tries = [j for j in range(i - 2, i + 3) if j >= first and j in alts]
                if backtracks >= p.max_backtracks or not tries:
                    term = Termination.RETRACE
                    break
                j = max(tries, key=lambda j: alts[j][1])
                backtracks += 1
                alt, pa = alts.pop(j)
                del path[j:], conf[j:]
                for key in [key for key in alts if key >= j]:
                    del alts[key]
                path.append(alt)
                conf.append(pa * 0.5)
        return term, alts, None


@dataclass
class _Ctx:
    """What stays fixed during one trace."""

    fnp: np.ndarray  # (2, H, W) image features
    mask: np.ndarray
    match: ColourMatch  # colour match of the start's cable
    width: float
    s0: np.ndarray  # snapped start
    ends: np.ndarray | None  # given endpoints
    first: int  # path index of the first learned step
    foreign: np.ndarray | None = None  # per given end: plainly another cable's (never stops the trace)
