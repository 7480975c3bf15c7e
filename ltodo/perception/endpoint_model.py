"""Learned endpoint detector: a small fully convolutional heatmap network on a 1/4-scale image.

Why learned: the analytic detector (:mod:`ltodo.perception.endpoints`) reads the cable mask, so an
end that touches other cable, a plug or a distractor has no "single short arc" and is missed (it
found 73 % of free ends on 4-cable scenes). The network sees colour and context and learns those
cases from labelled renders.

Input (:func:`features_np`): the image box-filtered to 1/4 scale (1032 x 772 -> 258 x 193), with four
channels: R, G, B in 0..1 and the colour distance from the table / 100 (the background estimate of
:mod:`ltodo.perception.mask`, on the small image). Output: two heatmap logits per 8 x 8 image pixels,
channel 0 free cable ends (where a trace can start), channel 1 plugged ends (a cable entering a
plug or adapter: not a free end, but where a trace should stop). Peaks (:func:`peaks`): local maxima
over a 3 x 3 window above a threshold, thinned by non-maximum suppression in image pixels, refined
to sub-cell precision by the probability-weighted centroid of the 3 x 3 neighbourhood.

The network runs on onnxruntime (``runtime="onnx"``: its export, ``models/endpoints/endpoints.onnx``)
or in torch (``runtime="torch"``, the default here: the weights themselves); features and peaks are
numpy either way. The network itself, torch inference and loading are in
:mod:`ltodo.perception.endpoint_net` and the training (random crops near ends and crossings,
augmented) in :mod:`ltodo.perception.endpoint_train`, both imported only where torch is wanted, so
detecting on onnx needs no torch installed. This module keeps the labelled training images:
procedural renders get their plugs drawn here (:func:`add_plugs`), so which end is plugged is known.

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

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ltodo.onnx_runtime import OnnxModel, check_runtime, choose_runtime, load_exported
from ltodo.perception.mask import background, check_rgb

if TYPE_CHECKING:
    from torch import nn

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


def to_cells(points: np.ndarray) -> np.ndarray:
    """Image pixels (K, 2) to output-cell coordinates."""
    return (np.asarray(points, dtype=np.float64).reshape(-1, 2) - OFFSET) / STRIDE


def to_image(cells: np.ndarray) -> np.ndarray:
    """Output-cell coordinates (K, 2) to image pixels."""
    return np.asarray(cells, dtype=np.float64).reshape(-1, 2) * STRIDE + OFFSET


def peaks(prob: np.ndarray, threshold: float, nms_cells: float, max_k: int) -> tuple[np.ndarray, np.ndarray]:
    """Peaks of one (h, w) probability map: ((K, 2) cell coordinates x, y, (K,) scores), best first.

    A peak is a 3 x 3 local maximum above ``threshold``; peaks closer than ``nms_cells`` to a better
    one are dropped; each is moved to the probability-weighted centroid of its 3 x 3 neighbourhood.

    numpy, so that detection needs no torch; the numbers are those of the torch version it
    replaced, bit for bit (a test checks): the window is summed in float32 row by row and then
    the rows (the order torch summed in; the centroid's last bit depends on it). One difference:
    equal scores are taken in row-major order, where torch's sort left more than 16 of them in no
    defined order (the shipped network's maps have no equal peaks: they stay below 0.93)."""
    prob = np.asarray(prob)
    if prob.ndim != 2:
        raise ValueError(f"expected an (h, w) map, got shape {tuple(prob.shape)}")
    around = np.lib.stride_tricks.sliding_window_view(np.pad(prob, 1, constant_values=-np.inf), (3, 3))
    is_max = (around.max(axis=(2, 3)) == prob) & (prob >= threshold)
    ys, xs = np.nonzero(is_max)
    if len(xs) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    scores = prob[ys, xs]
    order = np.argsort(-scores, kind="stable")
    pad = np.pad(prob, 1)
    d = np.arange(-1.0, 2.0, dtype=np.float32)
    out: list[np.ndarray] = []
    sc: list[float] = []
    for i in order:
        y, x = int(ys[i]), int(xs[i])
        win = pad[y : y + 3, x : x + 3]
        wsum = float(win.sum(1).sum())
        cx = x + float((win.sum(0) * d).sum()) / wsum
        cy = y + float((win.sum(1) * d).sum()) / wsum
        c = np.array([cx, cy])
        if all(np.hypot(*(c - o)) >= nms_cells for o in out):
            out.append(c)
            sc.append(float(scores[i]))
        if len(out) >= max_k:
            break
    return np.asarray(out), np.asarray(sc)


class EndpointDetector:
    """Trained :class:`~ltodo.perception.endpoint_net.EndpointNet` with its config; ``detect``
    gives free ends of a full image. ``model`` (a torch network, runtime torch) or ``onnx`` (its
    export, runtime onnx: no torch imported at all)."""

    def __init__(
        self,
        model: nn.Module | None,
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
        ``runtime`` ``onnx``: the network exported from them (``endpoints.onnx`` beside them), with
        no torch; ``torch`` needs torch (the ``train`` extra; ImportError saying so without it)."""
        if check_runtime(runtime) == "onnx":
            net = load_exported(path, "ltodo-endpoints", (params or DetectParams()).threads)
            return cls(None, EndpointConfig(**net.config), params, onnx=net)
        from ltodo.perception.endpoint_net import load_weights

        model, cfg = load_weights(path)
        return cls(model, cfg, params)

    def save(self, path: str | Path) -> None:
        """Half-precision weights (keeps the file small) and the config."""
        if self.model is None:
            raise ValueError("an exported (onnx) detector has no torch weights to save")
        from ltodo.perception.endpoint_net import save_weights

        save_weights(path, self.model, self.cfg)

    def heatmaps(self, rgb: np.ndarray) -> np.ndarray:
        """(2, ceil(H / 8), ceil(W / 8)) float32 probabilities (cells of 8 x 8 px): free ends,
        plugged ends.

        With ``params.flip`` the mean of the image's and its 180-degree rotation's maps (fewer
        spurious peaks, twice the network time)."""
        x = features_np(rgb)
        if self.onnx is None:
            from ltodo.perception.endpoint_net import heatmaps

            return heatmaps(self.model, x, self.params.flip, self.params.threads)
        prob = self.onnx(x[None])[0]
        if self.params.flip:
            # as endpoint_net._rotated_pass: an even side padded by one, so the flipped cells line up
            h, w = x.shape[-2:]
            xp = np.pad(x, ((0, 0), (0, 1 - h % 2), (0, 1 - w % 2)))
            back = self.onnx(np.ascontiguousarray(xp[:, ::-1, ::-1])[None])[0][:, ::-1, ::-1]
            prob = 0.5 * (prob + back[:, : prob.shape[1], : prob.shape[2]])
        return np.ascontiguousarray(prob, dtype=np.float32)

    def detect(self, rgb: np.ndarray, channel: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """((K, 2) ends x, y in image pixels, (K,) confidences in 0..1), most certain first.

        ``channel`` 0: free cable ends (trace starts); 1: ends in a plug or adapter."""
        return self.detect_from(self.heatmaps(rgb), channel)

    def detect_from(self, probs: np.ndarray, channel: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`detect` on maps already computed by :meth:`heatmaps` (both channels, one forward)."""
        p = self.params
        cells, scores = peaks(probs[channel], p.threshold, p.nms_radius / STRIDE, p.max_endpoints)
        return to_image(cells), scores


# -------------------------------------------- training data and evaluation (the training: endpoint_train)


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
