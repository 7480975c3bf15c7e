"""Training of the learned endpoint detector (:mod:`ltodo.perception.endpoint_model`): seeded,
resumable (``ltodo train endpoints``).

Random 96 x 96 crops of the 1/4-scale features (384 image pixels), most of them centred near a
labelled end or a crossing (hard negatives), with dihedral flips, RGB channel permutation, gain,
offset and noise, and Gaussian labels rendered after the flip (so a label never lands half a cell
off). The labelled images come from :func:`~ltodo.perception.endpoint_model.synth_image` and
:func:`~ltodo.perception.endpoint_model.from_truth`. Needs torch (the ``train`` extra).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ltodo.perception.endpoint_model import (
    DOWN,
    OFFSET,
    DetectParams,
    EndpointConfig,
    EndpointDetector,
    EndpointImage,
    evaluate,
)
from ltodo.perception.endpoint_net import EndpointNet, features
from ltodo.torch_import import F, torch
from ltodo.training import Resumable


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
`ltodo.perception.endpoint_net.EndpointNet`: a fully convolutional heatmap network on the image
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
