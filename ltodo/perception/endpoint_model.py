"""Learned endpoint detector: a small fully convolutional heatmap network on a 1/4-scale image.

Why learned: the analytic detector (:mod:`ltodo.perception.endpoints`) reads the cable mask, so an
end that touches other cable, a plug or a distractor has no "single short arc" and is missed (it
found 73 % of free ends on 4-cable scenes). The network sees colour and context and learns those
cases from labelled renders.

Input (:func:`features`): the image box-filtered to 1/4 scale (1032 x 772 -> 258 x 193), with four
channels: R, G, B in 0..1 and the colour distance from the table / 100 (the background estimate of
:mod:`ltodo.perception.mask`, on the small image). Output: two heatmap logits per 8 x 8 image pixels,
channel 0 free cable ends (where a trace can start), channel 1 plugged ends (a cable entering a
plug or adapter: not a free end, but where a trace should stop). Peaks (:func:`peaks`): local maxima
over a 3 x 3 window above a threshold, thinned by non-maximum suppression in image pixels, refined
to sub-cell precision by the probability-weighted centroid of the 3 x 3 neighbourhood.

Training (:func:`train`) uses random 96 x 96 crops of the 1/4-scale features (384 image pixels),
most of them centred near a labelled end or a crossing (hard negatives), with dihedral flips, RGB
channel permutation, gain, offset and noise, and Gaussian labels rendered after the flip (so a
label never lands half a cell off).
Procedural renders get their plugs drawn here (:func:`add_plugs`), so which end is plugged is known.

Example, with the shipped weights:

>>> from ltodo.perception.endpoint_model import EndpointDetector
>>> from ltodo.perception.pipeline import DEFAULT_ENDPOINT_WEIGHTS
>>> from ltodo.perception.synth import SynthParams, render
>>> rgb = render(7, SynthParams(width=516, height=386)).rgb
>>> det = EndpointDetector.load(DEFAULT_ENDPOINT_WEIGHTS)  # models/endpoints/endpoints.pt
>>> points, scores = det.detect(rgb)  # (K, 2) x, y full-resolution pixels, (K,) in 0..1
>>> points.shape[1], bool(((scores >= 0) & (scores <= 1)).all())
(2, True)
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from ltodo.onnx_runtime import OnnxModel, check_runtime, choose_runtime, load_exported
from ltodo.perception.mask import background, check_rgb
from ltodo.training import Resumable

DOWN = 4  # input scale: 1/4 of the image
STRIDE = 8  # image pixels per output cell (one stride-2 stage after the input)
OFFSET = 1.5  # image x of output cell 0's centre: input pixel 0 of a 4x box filter is centred at 1.5


@dataclass(frozen=True)
class EndpointConfig:
    """Network width and label shape. Saved with the weights."""

    base: int = 16  # channels at 1/4 scale; 2x, 3x, 4x at 1/8, 1/16, 1/32
    sigma: float = 0.8  # Gaussian label, output cells (8 image px each)


@dataclass(frozen=True)
class DetectParams:
    """Inference tunables (image pixels)."""

    threshold: float = 0.4  # peak probability of a detection
    nms_radius: float = 16.0
    max_endpoints: int = 32
    flip: bool = True  # average with the 180-degree rotated image
    threads: int = 1  # one image; a second torch thread is slower on a busy 2-core machine


def _cbr(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride, padding=dilation, dilation=dilation), nn.ReLU(inplace=True)
    )


class EndpointNet(nn.Module):
    """Encoder to 1/32 scale with dilated convs, additive top-down path back to 1/8, 2 logits per cell.

    Additive (not concatenated) skips keep the 1/8 decoder conv narrow, which is most of the cost."""

    def __init__(self, cin: int = 4, base: int = 12) -> None:
        super().__init__()
        b = base
        self.stem = _cbr(cin, b)
        self.e1 = nn.Sequential(_cbr(b, 2 * b, 2), _cbr(2 * b, 2 * b))
        self.e2 = nn.Sequential(_cbr(2 * b, 3 * b, 2), _cbr(3 * b, 3 * b, dilation=2))
        self.e3 = nn.Sequential(_cbr(3 * b, 4 * b, 2), _cbr(4 * b, 4 * b, dilation=2))
        self.lat3 = nn.Conv2d(4 * b, 2 * b, 1)
        self.lat2 = nn.Conv2d(3 * b, 2 * b, 1)
        self.dec = nn.Sequential(_cbr(2 * b, 2 * b), _cbr(2 * b, 2 * b))
        self.head = nn.Conv2d(2 * b, 2, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        e1 = self.e1(self.stem(x))
        e2 = self.e2(e1)
        e3 = self.e3(e2)
        u = self.lat2(e2) + F.interpolate(self.lat3(e3), size=e2.shape[-2:], mode="nearest")
        u = e1 + F.interpolate(u, size=e1.shape[-2:], mode="nearest")
        return self.head(self.dec(u))


def downscale(rgb: np.ndarray) -> np.ndarray:
    """(H // 4, W // 4, 3) float32 box-filtered image: the mean of each 4 x 4 pixel block
    (``cv2.resize`` with ``INTER_AREA``, which is that mean at an integer factor)."""
    rgb = check_rgb(rgb)
    h, w = rgb.shape[0] // DOWN * DOWN, rgb.shape[1] // DOWN * DOWN
    if h < 4 * DOWN or w < 4 * DOWN:
        raise ValueError(f"image too small for the endpoint detector: {rgb.shape[1]} x {rgb.shape[0]}")
    a = np.ascontiguousarray(rgb[:h, :w], dtype=np.float32)
    return cv2.resize(a, (w // DOWN, h // DOWN), interpolation=cv2.INTER_AREA)


def features_np(rgb: np.ndarray) -> np.ndarray:
    """(4, H // 4, W // 4) float32: R, G, B / 255 and colour distance from the table / 100 (<= 1.5).

    The table colour is estimated on the 1/4-scale image itself (blocks of 12 px there), as the
    shipped weights were trained with. Estimating it once for the image and sharing the cable
    mask's full-resolution estimate would save about a millisecond, but the two differ where
    cable covers a block (up to 0.36 in this channel), which moved detected ends by up to 2 px."""
    small = downscale(rgb)
    bg = background(np.clip(np.rint(small), 0, 255).astype(np.uint8), block=12)
    d = small - bg
    dist = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2])
    x = np.concatenate([small.transpose(2, 0, 1) / 255.0, np.clip(dist / 100.0, 0.0, 1.5)[None]])
    return np.ascontiguousarray(x, dtype=np.float32)


def features(rgb: np.ndarray) -> torch.Tensor:
    """:func:`features_np` as a tensor (training and the torch runtime)."""
    return torch.from_numpy(features_np(rgb))


def to_cells(points: np.ndarray) -> np.ndarray:
    """Image pixels (K, 2) to output-cell coordinates."""
    return (np.asarray(points, dtype=np.float64).reshape(-1, 2) - OFFSET) / STRIDE


def to_image(cells: np.ndarray) -> np.ndarray:
    """Output-cell coordinates (K, 2) to image pixels."""
    return np.asarray(cells, dtype=np.float64).reshape(-1, 2) * STRIDE + OFFSET


def peaks(
    prob: torch.Tensor, threshold: float, nms_cells: float, max_k: int
) -> tuple[np.ndarray, np.ndarray]:
    """Peaks of one (h, w) probability map: ((K, 2) cell coordinates x, y, (K,) scores), best first.

    A peak is a 3 x 3 local maximum above ``threshold``; peaks closer than ``nms_cells`` to a better
    one are dropped; each is moved to the probability-weighted centroid of its 3 x 3 neighbourhood."""
    if prob.ndim != 2:
        raise ValueError(f"expected an (h, w) map, got shape {tuple(prob.shape)}")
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


def _rotated_pass(model: nn.Module, x: torch.Tensor, out_hw: tuple[int, int]) -> torch.Tensor:
    """Probabilities of the 180-degree rotated input, mapped back onto the unrotated cells.

    Output cell j is centred on input pixel 2j; after a flip of an input of odd size n, pixel k goes
    to n - 1 - k, an even pixel again, so the cells line up. An even side is padded by one first."""
    h, w = x.shape[-2:]
    xp = F.pad(x, (0, 1 - w % 2, 0, 1 - h % 2))
    out = torch.sigmoid(model(xp.flip(-1, -2)[None]))[0].flip(-1, -2)
    return out[:, : out_hw[0], : out_hw[1]]


class EndpointDetector:
    """Trained :class:`EndpointNet` with its config; ``detect`` gives free ends of a full image."""

    def __init__(
        self,
        model: EndpointNet | None,
        cfg: EndpointConfig,
        params: DetectParams | None = None,
        onnx: OnnxModel | None = None,
    ) -> None:
        self.model, self.runtime = choose_runtime(model, onnx)
        self.onnx = onnx
        self.cfg = cfg
        self.params = params or DetectParams()

    @classmethod
    def load(
        cls, path: str | Path, params: DetectParams | None = None, runtime: str = "torch"
    ) -> EndpointDetector:
        """Weights written by :meth:`save` (FileNotFoundError / ValueError when missing or not ours);
        ``runtime`` ``onnx``: the network exported from them (``endpoints.onnx`` beside them)."""
        if check_runtime(runtime) == "onnx":
            net = load_exported(path, "ltodo-endpoints", (params or DetectParams()).threads)
            return cls(None, EndpointConfig(**net.config), params, onnx=net)
        ck = torch.load(Path(path), map_location="cpu", weights_only=False)
        if not isinstance(ck, dict) or ck.get("kind") != "ltodo-endpoints":
            raise ValueError(f"{path}: not an ltodo endpoint model")
        cfg = EndpointConfig(**ck["config"])
        model = EndpointNet(4, cfg.base)
        model.load_state_dict(ck["model"])
        return cls(model, cfg, params)

    def save(self, path: str | Path) -> None:
        """Half-precision weights (keeps the file small) and the config."""
        if self.model is None:
            raise ValueError("an exported (onnx) detector has no torch weights to save")
        state = {k: v.half() for k, v in self.model.state_dict().items()}
        torch.save({"kind": "ltodo-endpoints", "config": asdict(self.cfg), "model": state}, Path(path))

    def heatmaps(self, rgb: np.ndarray) -> torch.Tensor:
        """(2, ceil(H / 8), ceil(W / 8)) probabilities (cells of 8 x 8 px): free ends, plugged ends.

        With ``params.flip`` the mean of the image's and its 180-degree rotation's maps (fewer
        spurious peaks, twice the network time)."""
        if self.onnx is not None:
            x = features_np(rgb)
            prob = self.onnx(x[None])[0]
            if self.params.flip:
                # as _rotated_pass: an even side padded by one, so the flipped cells line up
                h, w = x.shape[-2:]
                xp = np.pad(x, ((0, 0), (0, 1 - h % 2), (0, 1 - w % 2)))
                back = self.onnx(np.ascontiguousarray(xp[:, ::-1, ::-1])[None])[0][:, ::-1, ::-1]
                prob = 0.5 * (prob + back[:, : prob.shape[1], : prob.shape[2]])
            return torch.from_numpy(np.ascontiguousarray(prob, dtype=np.float32))
        return self._torch_heatmaps(rgb)

    @torch.inference_mode()
    def _torch_heatmaps(self, rgb: np.ndarray) -> torch.Tensor:
        x = features(rgb)
        n = torch.get_num_threads()
        torch.set_num_threads(self.params.threads)
        try:
            model = self.model.float()
            prob = torch.sigmoid(model(x[None]))[0]
            if self.params.flip:
                prob = 0.5 * (prob + _rotated_pass(model, x, prob.shape[-2:]))
            return prob
        finally:
            torch.set_num_threads(n)

    def detect(self, rgb: np.ndarray, channel: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """((K, 2) ends x, y in image pixels, (K,) confidences in 0..1), most certain first.

        ``channel`` 0: free cable ends (trace starts); 1: ends in a plug or adapter."""
        return self.detect_from(self.heatmaps(rgb), channel)

    def detect_from(self, probs: torch.Tensor, channel: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`detect` on maps already computed by :meth:`heatmaps` (both channels, one forward)."""
        p = self.params
        cells, scores = peaks(probs[channel], p.threshold, p.nms_radius / STRIDE, p.max_endpoints)
        return to_image(cells), scores


# ----------------------------------------------------------------------------------------- training


@dataclass
class EndpointImage:
    """An RGB image with its free ends and plugged ends (each (K, 2) x, y image pixels) and its
    crossings, where a strand passing under another looks like two ends: the hard negatives."""

    rgb: np.ndarray
    free: np.ndarray
    plugged: np.ndarray
    source: str = ""
    crossings: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))


def add_plugs(
    rgb: np.ndarray, cables: list[np.ndarray], widths: list[float], rng: np.random.Generator, p: float = 0.35
) -> tuple[np.ndarray, list[int]]:
    """Draw a plug (an oriented box, dark or coloured) on the first end of some cables.

    Returns the new image and the indices of the plugged cables. The procedural renderer's own plugs
    are not recorded in its labels, so training renders are made without them and plugged here."""
    img = rgb.astype(np.float32).copy()
    h, w = img.shape[:2]
    plugged = []
    for i, (pts, width) in enumerate(zip(cables, widths, strict=True)):
        if len(pts) < 6 or rng.random() >= p:
            continue
        end = pts[0]
        d = pts[0] - pts[5]
        d = d / (np.linalg.norm(d) + 1e-9)
        length = rng.uniform(18.0, 40.0)
        half = width * rng.uniform(0.8, 1.4)
        ys, xs = np.mgrid[0:h, 0:w]
        rx, ry = xs - end[0], ys - end[1]
        along = rx * d[0] + ry * d[1]
        across = -rx * d[1] + ry * d[0]
        box = (along > -1.0) & (along < length) & (np.abs(across) < half)
        if rng.random() < 0.6:
            col = rng.uniform(10.0, 70.0, 3)
        else:
            col = rng.uniform(0.0, 255.0, 3) * rng.uniform(0.4, 1.0)
        shade = 1.0 - 0.35 * (np.abs(across) / half) ** 2
        img[box] = (col[None, :] * shade[box][:, None]) + rng.normal(0.0, 3.0, (int(box.sum()), 3))
        plugged.append(i)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), plugged


def from_truth(rgb: np.ndarray, truth: dict, source: str = "sim") -> EndpointImage:
    """Ends of a simulator ``truth.json``: ``endpoint_b`` is free; ``endpoint_a`` is free unless the
    cable has an ``adapter_pixel`` (it then sits in the plug)."""
    free, plugged = [], []
    for c in truth["cables"]:
        free.append(c["endpoint_b"])
        (plugged if c.get("adapter_pixel") is not None else free).append(c["endpoint_a"])
    cross = np.asarray([x["pixel"] for x in truth.get("crossings", [])], float).reshape(-1, 2)
    return EndpointImage(
        check_rgb(rgb),
        np.asarray(free, float).reshape(-1, 2),
        np.asarray(plugged, float).reshape(-1, 2),
        source,
        cross,
    )


def synth_image(seed: int, width: int = 1032, height: int = 772, p_plug: float = 0.35) -> EndpointImage:
    """A procedural render (renderer plugs off) with plugs drawn by :func:`add_plugs`, labelled."""
    from ltodo.perception.synth import SynthParams, render

    s = render(seed, SynthParams(width=width, height=height, p_plug=0.0))
    cables = [c.pixels for c in s.cables]
    rgb, plugged = add_plugs(
        s.rgb, cables, [c.width for c in s.cables], np.random.default_rng([seed, 7]), p_plug
    )
    free = [c[-1] for c in cables] + [c[0] for i, c in enumerate(cables) if i not in plugged]
    plug = [cables[i][0] for i in plugged]
    cross = np.asarray([x.pixel for x in s.crossings], float).reshape(-1, 2)
    return EndpointImage(
        rgb, np.asarray(free).reshape(-1, 2), np.asarray(plug).reshape(-1, 2), "synth", cross
    )


@dataclass(frozen=True)
class EndpointTrainSettings:
    """Optimisation settings."""

    steps: int = 3000
    batch: int = 16
    crop: int = 96  # 1/4-scale pixels (multiple of 8)
    lr: float = 3e-3
    weight_decay: float = 1e-4
    seed: int = 0
    pos_weight: float = 30.0  # extra BCE weight on label pixels
    p_centred: float = 0.45  # share of crops centred near a labelled end
    p_crossing: float = 0.35  # share centred near a crossing (under-strands look like ends)
    checkpoint_every: int = 250
    threads: int = 1
    config: EndpointConfig = field(default_factory=EndpointConfig)


class _Pool:
    """Features of every image and its ends in 1/4-scale pixel coordinates."""

    def __init__(self, images: list[EndpointImage]) -> None:
        if not images:
            raise ValueError("no training images")
        self.feats = [features(im.rgb).half() for im in images]
        # Ends at input scale: image px -> 1/4-scale px (centre of input pixel k is image 4k + 1.5).
        self.ends = [
            [(np.asarray(e, dtype=np.float64).reshape(-1, 2) - OFFSET) / DOWN for e in (im.free, im.plugged)]
            for im in images
        ]
        self.crossings = [(np.asarray(im.crossings, float).reshape(-1, 2) - OFFSET) / DOWN for im in images]


def _labels(pts: list[np.ndarray], size: int, sigma: float) -> torch.Tensor:
    """(2, size, size) max-combined Gaussians at points given in output cells."""
    g = torch.arange(size, dtype=torch.float32)
    yy, xx = torch.meshgrid(g, g, indexing="ij")
    out = torch.zeros(2, size, size)
    for c, p in enumerate(pts):
        for x, y in p:
            if -3 < x < size + 3 and -3 < y < size + 3:
                out[c] = torch.maximum(out[c], torch.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma**2)))
    return out


def make_batch(pool: _Pool, st: EndpointTrainSettings, rng: np.random.Generator):
    """(input (B, 4, S, S), labels (B, 2, S / 2, S / 2)) of random, augmented crops."""
    s = st.crop
    xs, ys = [], []
    for _ in range(st.batch):
        i = int(rng.integers(len(pool.feats)))
        f = pool.feats[i]
        h, w = f.shape[-2:]
        ends = pool.ends[i]
        allp = np.concatenate(ends)
        cross = pool.crossings[i]
        r = rng.random()
        if len(allp) and r < st.p_centred:
            c = allp[int(rng.integers(len(allp)))] + rng.uniform(-s * 0.35, s * 0.35, 2)
        elif len(cross) and r < st.p_centred + st.p_crossing:
            c = cross[int(rng.integers(len(cross)))] + rng.uniform(-s * 0.35, s * 0.35, 2)
        else:
            c = np.array([rng.uniform(0, w), rng.uniform(0, h)])
        # Even crop origin at 1/4 scale, so output cells of the crop are output cells of the image.
        x0 = int(np.clip(round(c[0] - s / 2), 0, max(0, w - s))) // 2 * 2
        y0 = int(np.clip(round(c[1] - s / 2), 0, max(0, h - s))) // 2 * 2
        crop = torch.zeros(4, s, s)
        part = f[:, y0 : y0 + s, x0 : x0 + s].float()
        crop[:, : part.shape[1], : part.shape[2]] = part
        pts = [(e - [x0, y0]) / 2.0 for e in ends]  # output cells of the crop (input px / 2)
        # Dihedral augmentation in input pixels: a flip maps input k to s - 1 - k, cell (s - 1 - k) / 2.
        if rng.random() < 0.5:
            crop = crop.flip(-1)
            pts = [np.stack([(s - 1) / 2.0 - p[:, 0], p[:, 1]], 1) for p in pts]
        if rng.random() < 0.5:
            crop = crop.flip(-2)
            pts = [np.stack([p[:, 0], (s - 1) / 2.0 - p[:, 1]], 1) for p in pts]
        if rng.random() < 0.5:
            crop = crop.transpose(-1, -2)
            pts = [p[:, ::-1].copy() for p in pts]
        # A flip puts cell centres half a cell off the grid; the network still sees the same pixels.
        # Photometric: channel permutation, gain, offset, noise; distance gain.
        crop[:3] = crop[:3][torch.from_numpy(rng.permutation(3))]
        crop[:3] = (crop[:3] - 0.5) * float(rng.uniform(0.7, 1.3)) + 0.5 + float(rng.uniform(-0.12, 0.12))
        crop[:3] += torch.from_numpy(rng.normal(0.0, 0.04, (3, 1, 1)).astype(np.float32))
        crop[3] *= float(rng.uniform(0.75, 1.25))
        crop += torch.from_numpy(rng.normal(0.0, 0.02, crop.shape).astype(np.float32))
        xs.append(crop)
        ys.append(_labels(pts, s // 2, st.config.sigma))
    return torch.stack(xs), torch.stack(ys)


def _loss(logits: torch.Tensor, label: torch.Tensor, pos_weight: float) -> torch.Tensor:
    return F.binary_cross_entropy_with_logits(logits, label, weight=1.0 + pos_weight * label)


def match(det: np.ndarray, truth: np.ndarray, tol: float) -> tuple[int, int]:
    """(true points with a detection within ``tol``, detections farther than ``tol`` from all truth)."""
    det, truth = np.asarray(det).reshape(-1, 2), np.asarray(truth).reshape(-1, 2)
    if len(det) == 0 or len(truth) == 0:
        return 0, len(det)
    d = np.sqrt(((det[:, None] - truth[None]) ** 2).sum(-1))
    return int((d.min(0) <= tol).sum()), int((d.min(1) > tol).sum())


def evaluate(det: EndpointDetector, images: list[EndpointImage], tol: float = 20.0) -> dict:
    """Recall of free ends and false detections (farther than ``tol`` from any end) on full images."""
    hit = total = false = 0
    for im in images:
        pts, _ = det.detect(im.rgb)
        h, _ = match(pts, im.free, tol)
        _, f = match(pts, np.concatenate([im.free, im.plugged]), tol)
        hit, total, false = hit + h, total + len(im.free), false + f
    return {"images": len(images), "free_ends": total, "recall": hit / max(total, 1), "false": false}


def train(
    images: list[EndpointImage],
    out: str | Path,
    settings: EndpointTrainSettings | None = None,
    val_images: list[EndpointImage] | None = None,
    progress: bool = True,
    stop_at: int | None = None,
) -> dict:
    """Train; write ``OUT/endpoints.pt`` and ``OUT/metrics.json``; return the metrics.

    Resumes from ``OUT/checkpoint.pt`` when it exists: batches come from a per-step random stream,
    so an interrupted run ends with the same weights as an uninterrupted one. ``stop_at``: stop
    after that step with only the checkpoint written (an interruption on purpose; returns
    ``{"stopped_at": step}``), e.g. to split a long run."""
    st = settings or EndpointTrainSettings()
    if st.crop % 8:
        raise ValueError(f"crop must be a multiple of 8, got {st.crop}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(st.threads)
    torch.manual_seed(st.seed)
    pool = _Pool(images)
    model = EndpointNet(4, st.config.base)
    ckpt = out / "checkpoint.pt"
    run = Resumable.adamw(model, st.lr, st.weight_decay, st.steps, pct_start=0.1)
    run.load(ckpt)
    losses, t_prev = run.losses, run.seconds
    t0 = time.monotonic()
    model.train()
    while run.step < st.steps:
        if stop_at is not None and run.step >= stop_at:
            return {"stopped_at": run.step}
        x, y = make_batch(pool, st, np.random.default_rng([st.seed, run.step]))
        run.update(_loss(model(x), y, st.pos_weight))
        run.report(st.steps, t0, progress, ckpt, st.checkpoint_every, last=run.step == stop_at)
    if progress:
        sys.stderr.write("\n")
    det = EndpointDetector(model, st.config)
    det.save(out / "endpoints.pt")
    det = EndpointDetector.load(out / "endpoints.pt")  # evaluate what is shipped (half precision)
    metrics = {
        "train_seconds": round(t_prev + time.monotonic() - t0, 1),
        "steps": st.steps,
        "final_train_loss": float(np.mean(losses[-100:])) if losses else None,
        "validation": evaluate(det, val_images) if val_images else None,
        "parameters": sum(p.numel() for p in model.parameters()),
        "settings": {k: v for k, v in asdict(st).items() if k != "config"},
        "config": asdict(st.config),
        "detect": asdict(DetectParams()),
        "images": len(images),
        "sources": {s: sum(im.source == s for im in images) for s in sorted({im.source for im in images})},
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    return metrics


def write_model_card(out: Path, metrics: dict) -> Path:
    """``OUT/MODEL_CARD.md`` from the metrics of :func:`train` (data, settings, figures)."""
    cfg, st, val, dp = metrics["config"], metrics["settings"], metrics.get("validation"), metrics["detect"]
    size = (out / "endpoints.pt").stat().st_size if (out / "endpoints.pt").exists() else 0
    b = cfg["base"]
    val_text = (
        f"- {val['images']} images, {val['free_ends']} free ends: recall (a detection within 20 px) "
        f"{100 * val['recall']:.1f} %, {val['false']} false detections (farther than 20 px from any end)"
        if val
        else "- none"
    )
    text = f"""# Learned endpoint detector (`endpoints.pt`)

Written by `{metrics.get("command", "ltodo train endpoints")}`; reproduce with the same command
(seeded: same data, same batches, same weights on the same torch build).

## Model
`ltodo.perception.endpoint_model.EndpointNet`: a fully convolutional heatmap network on the image
box-filtered to 1/4 scale (4 channels: R, G, B, colour distance from the table); encoder to 1/32
({b}/{2 * b}/{3 * b}/{4 * b} channels, dilated convs), additive top-down path to 1/8, two logits per
8 x 8 image pixels (free ends, plugged ends). {metrics["parameters"]} parameters, {size / 1024:.0f} KiB
(half precision). Detections: 3 x 3 local maxima above {dp["threshold"]}, non-maximum suppression
within {dp["nms_radius"]} px, sub-cell centroid refinement; the peak probability is the confidence
({"maps averaged with those of the 180-degree rotated image" if dp.get("flip") else "one pass"}).

## Data
{metrics["images"]} training images: {json.dumps(metrics.get("sources", {}))}. Simulator frames of the
training tiers at seeds below 1000 (free ends: `endpoint_b`, and `endpoint_a` unless the cable has an
adapter; then `endpoint_a` is a plugged end); procedural renders of `ltodo.perception.synth` at
1032 x 772 without the renderer's own (unlabelled) plugs, with boxes drawn on some first ends as
plugs (`add_plugs`). The benchmark uses seeds from 1000 and the `unseen` tier, never trained on.

## Training
{metrics["steps"]} steps of batch {st["batch"]} random {st["crop"]} x {st["crop"]} crops at 1/4 scale
({int(100 * st["p_centred"])} % centred near an end, {int(100 * st.get("p_crossing", 0))} % near a
crossing), dihedral flips, RGB permutation, gain, offset,
noise; AdamW lr {st["lr"]} (one-cycle), weight decay {st["weight_decay"]}, BCE with label weight
1 + {st["pos_weight"]}, Gaussian labels sigma {cfg["sigma"]} cells; seed {st["seed"]}, {st["threads"]}
CPU thread(s), {metrics["train_seconds"]} s of training (+ {metrics.get("data_seconds", 0)} s making the
data; simulator frames are reused from the `--cache` directory when present). Wall times depend on
the machine's load.

## Metrics (validation: procedural renders with seeds never used in training, full images)
{val_text}

Held-out simulator tiers, both detectors side by side: `ltodo bench endpoints` (BENCHMARKS.md).

## Limits
Trained on rendered and simulated cables only (no real images), cables 7-16 px wide at 1032 x 772.
Two ends closer than about {dp["nms_radius"]} px give one detection. Ends hidden under other cable are
rarely found. False detections come mostly where a strand passes under another cable (at 1/4 scale
the under-strand looks like it ends there) and at tight hairpin bends of thin cables. Procedural
renders (with distractors, textures, many crossings) are harder than the simulator's frames: the
validation figures above are lower than the benchmark's.
"""
    path = out / "MODEL_CARD.md"
    path.write_text(text)
    return path
