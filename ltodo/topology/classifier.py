"""Over/under classifier: a small CNN on a heading-aligned crop around each crossing visit.

Design (handloom-notes section 3, made small for CPU):

* **Input** (:func:`visit_crops`): a ``size x size`` crop (32 px at ``scale`` 1.0) centred on the
  crossing, rotated so that *this visit's* strand runs along +x. Over/under does not depend on the
  direction of travel, so the angle is folded into ``[-90, 90)`` degrees: headings ``h`` and ``-h``
  give the same crop. Channels: (0) grey level of the image in ``[0, 1]``; (1) this visit's piece
  of trace (within ``trace_reach`` crop pixels of arc length either side, so a loop coming back
  through the crop is not drawn) 1 px wide, dilated to 3 px; (2) a
  Gaussian (``sigma`` 1.5 px) marking the crossing point; with ``colour`` (the default) also
  (3-5) the chroma ``R - grey``, ``G - grey``, ``B - grey``, because where two differently
  coloured cables cross the top one's colour at the crossing is the strongest cue (grey alone can
  make two colours alike). The model is thus asked "is the strand drawn in channel 1 the top one
  at the marked point?".
* **Model** (:class:`~ltodo.topology.classifier_net.OverUnderNet`): three conv3x3-BN-ReLU-maxpool
  blocks (16, 32, 64 channels), global average pooling, one linear logit. About 25 k parameters.
  Which strand is on top does not change when the crop is mirrored across or along the strand, so
  :func:`~ltodo.topology.classifier_net.symmetric_logits` averages the logit over those four flips
  (training sees them as augmentation).
* **Output**: ``p_over = sigmoid(logit / temperature)``, with the temperature fitted on held-out
  data (:func:`ltodo.topology.calibration.fit_temperature`) so the crossing correction gets
  calibrated probabilities.

:class:`CnnClassifier` implements :class:`~ltodo.topology.cable_state.OverUnderClassifier`.
Weights are saved with :meth:`CnnClassifier.save` (state dict, net shape, temperature and crop
parameters in one ``torch.save`` file). :mod:`ltodo.topology.train_classifier` trains them on the
simulator's and the procedural renderer's ground-truth crossings (``ltodo train classifier``);
the shipped weights are ``models/classifier/classifier.pt`` (:data:`DEFAULT_WEIGHTS`).

The network runs on onnxruntime (``runtime="onnx"``: its export, ``classifier.onnx`` beside the
weights) or in torch (``runtime="torch"``, the default here); the crops are numpy either way. The
network, torch inference and loading are in :mod:`ltodo.topology.classifier_net`, imported only on
the torch path, so classifying on onnx needs no torch installed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ltodo.image_ops import bilinear, rotated_grid
from ltodo.onnx_runtime import OnnxModel, check_runtime, choose_runtime, load_exported
from ltodo.topology.trace_crossings import TraceVisit

if TYPE_CHECKING:
    from ltodo.topology.classifier_net import OverUnderNet

_SQUARE3 = np.ones((3, 3), np.uint8)
DEFAULT_WEIGHTS = Path(__file__).resolve().parents[2] / "models" / "classifier" / "classifier.pt"


@dataclass(frozen=True)
class CropParameters:
    """Crop geometry.

    Attributes:
        size: crop side in crop pixels (32).
        scale: image pixels per crop pixel (1.0: a 32 px window, about three cable widths).
        trace_reach: arc length of trace drawn on either side of the visit, crop pixels (the
            crop's half-width: the strand reaches the crop's edge).
        sigma: width of the crossing marker, crop pixels.
        colour: add the three chroma channels (6 channels instead of 3).
    """

    size: int = 32
    scale: float = 1.0
    trace_reach: float = 16.0
    sigma: float = 1.5
    colour: bool = True

    @property
    def channels(self) -> int:
        """Channels of a crop."""
        return 6 if self.colour else 3


def _channels(image: np.ndarray) -> tuple[np.ndarray, float]:
    """The image as ``(H, W, C)`` (C = 1 grey or 3 colour, unconverted) and the factor to ``[0, 1]``.

    Nothing is converted here: only the crops' pixels are read and scaled, which is what makes a
    crop cost well under a millisecond on a full frame."""
    img = np.asarray(image)
    if img.ndim == 2:
        img = img[..., None]
    elif img.ndim == 3:
        img = img[..., :3] if img.shape[2] >= 3 else img[..., :1]
    else:
        raise ValueError(f"image must have shape (H, W) or (H, W, C), got {img.shape}")
    return img, (1.0 / 255.0 if img.dtype == np.uint8 else 1.0)


def folded_angle(heading: Sequence[float]) -> float:
    """The heading's angle folded into ``[-pi/2, pi/2)`` (travel direction does not matter)."""
    a = math.atan2(heading[1], heading[0])
    return (a + math.pi / 2) % math.pi - math.pi / 2


def visit_crops(
    image: np.ndarray | None,
    trace: np.ndarray,
    visits: Sequence[TraceVisit],
    params: CropParameters | None = None,
) -> np.ndarray:
    """The classifier's input for each visit: ``(len(visits), channels, size, size)`` float32.

    Args:
        image: ``(H, W)`` or ``(H, W, C)`` image (uint8 scaled to ``[0, 1]``); ``None`` leaves the
            image channels zero, a grey image the chroma channels.
        trace: the visits' ``(N, 2)`` pixel trace.
        visits: crossing visits on that trace (``index``, ``xy``, ``heading``).
    """
    p = params or CropParameters()
    pts = np.asarray(trace, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
        raise ValueError(f"trace must have shape (N >= 2, 2), got {pts.shape}")
    img, to_unit = (None, 1.0) if image is None else _channels(image)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    s = p.size
    half = (s - 1) / 2.0
    u, v = np.meshgrid(np.arange(s) - half, np.arange(s) - half)  # u along the strand, v across
    su, sv = p.scale * u, p.scale * v
    marker = np.exp(-(u**2 + v**2) / (2 * p.sigma**2)).astype(np.float32)
    out = np.zeros((len(visits), p.channels, s, s), dtype=np.float32)
    for k, vis in enumerate(visits):
        a = folded_angle(vis.heading)
        c, sn = math.cos(a), math.sin(a)
        cx, cy = vis.xy
        if img is not None:
            x, y = rotated_grid((cx, cy), a, su, sv)
            # (H, W, C) sampled as (C, H, W); float32 as the net was trained (see image_ops)
            vals = np.moveaxis(bilinear(np.moveaxis(img, 2, 0), x, y), 0, -1).astype(np.float32)
            vals *= np.float32(to_unit)
            out[k, 0] = vals.mean(axis=2)
            if p.colour and vals.shape[2] == 3:
                out[k, 3:6] = np.moveaxis(vals, 2, 0) - out[k, 0]
        reach = p.trace_reach * p.scale
        t0, t1 = max(vis.arc - reach, 0.0), min(vis.arc + reach, float(arc[-1]))
        t = np.linspace(t0, t1, max(int((t1 - t0) / (0.5 * p.scale)) + 2, 2))
        dense = np.stack([np.interp(t, arc, pts[:, 0]), np.interp(t, arc, pts[:, 1])], axis=1)
        rel = (dense - (cx, cy)) / p.scale
        cu = c * rel[:, 0] + sn * rel[:, 1] + half
        cv = -sn * rel[:, 0] + c * rel[:, 1] + half
        iu, iv = np.round(cu).astype(int), np.round(cv).astype(int)
        ok = (iu >= 0) & (iu < s) & (iv >= 0) & (iv < s)
        line = np.zeros((s, s), dtype=np.float32)
        line[iv[ok], iu[ok]] = 1.0
        # 1 px line grown to 3 px: a 3 x 3 dilation (zero beyond the crop, as before)
        out[k, 1] = cv2.dilate(line, _SQUARE3, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        out[k, 2] = marker
    return out


class CnnClassifier:
    """:class:`~ltodo.topology.classifier_net.OverUnderNet` behind the ``OverUnderClassifier``
    interface, with a temperature. ``net`` (a torch network, runtime torch) or ``onnx`` (its
    export, runtime onnx: no torch imported at all)."""

    #: Labels come from image crops: without the image only the trace channels are left, and the
    #: answer means nothing (services refuse such requests).
    needs_image = True

    def __init__(
        self,
        net: OverUnderNet | None,
        temperature: float = 1.0,
        crop: CropParameters | None = None,
        symmetric: bool = True,
        onnx: OnnxModel | None = None,
    ) -> None:
        if not temperature > 0:
            raise ValueError(f"temperature must be positive, got {temperature}")
        self.net, self.runtime = choose_runtime(net, onnx)
        self.onnx = onnx
        self.temperature = float(temperature)
        channels = net.in_channels if net is not None else int(onnx.session.get_inputs()[0].shape[1])
        self.crop = crop or CropParameters(colour=channels == 6)
        if self.crop.channels != channels:
            raise ValueError(f"crops have {self.crop.channels} channels, the net takes {channels}")
        self.symmetric = symmetric

    def logits(self, image: np.ndarray | None, trace: np.ndarray, visits: Sequence[TraceVisit]) -> np.ndarray:
        """Raw logits per visit (what :func:`~ltodo.topology.calibration.fit_temperature` takes)."""
        if not visits:
            return np.zeros(0)
        x = visit_crops(image, trace, visits, self.crop)
        if self.onnx is not None:
            if not self.symmetric:
                return self.onnx(x).astype(np.float64)
            # the four views of symmetric_logits in one batch, summed in the same order
            z = self.onnx(np.concatenate([x, x[..., ::-1], x[..., ::-1, :], x[..., ::-1, ::-1]]))
            z = z.reshape(4, len(x))
            return (np.float32(0.25) * (z[0] + z[1] + z[2] + z[3])).astype(np.float64)
        from ltodo.topology.classifier_net import torch_logits

        return torch_logits(self.net, x, self.symmetric)

    def p_over(self, image: np.ndarray | None, trace: np.ndarray, visits: Sequence[TraceVisit]) -> np.ndarray:
        """Calibrated probability that each visit is over."""
        z = self.logits(image, trace, visits) / self.temperature
        return 1.0 / (1.0 + np.exp(-z))

    def save(self, path: str | Path) -> None:
        """Weights, net shape, temperature and crop parameters in one file
        (:func:`~ltodo.topology.classifier_net.save_weights`)."""
        if self.net is None:
            raise ValueError("an exported (onnx) classifier has no torch weights to save")
        from ltodo.topology.classifier_net import save_weights

        save_weights(path, self.net, self.temperature, self.crop, self.symmetric)

    @classmethod
    def load(cls, path: str | Path, runtime: str = "torch", threads: int = 1) -> CnnClassifier:
        """A classifier saved by :meth:`save`; raises ``FileNotFoundError`` if there are no weights.
        ``runtime`` ``onnx``: the network exported from them (``classifier.onnx`` beside them),
        in an onnxruntime session of ``threads`` threads, with no torch; ``torch`` needs torch (the
        ``train`` extra; ImportError saying so without it)."""
        if check_runtime(runtime) == "onnx":
            net = load_exported(path, "ltodo-classifier", threads)
            cfg = net.config
            return cls(
                None, float(cfg["temperature"]), CropParameters(**cfg["crop"]), bool(cfg["symmetric"]), net
            )
        from ltodo.topology.classifier_net import load_weights

        net, temperature, crop, symmetric = load_weights(path)
        return cls(net, temperature, crop, symmetric)
