"""Training of the learned tracer (:mod:`ltodo.perception.learned`): seeded, resumable, small.

Training crops are cut on the fly from a pool of images with exact centrelines (procedural
renders of :mod:`ltodo.perception.synth` and, when given, simulator frames). A sample is a random
position ``s`` along a random cable in a random direction; the conditioning points sit
``step_px x U(0.8, 1.2)`` apart behind ``s`` (jittered by 1 px), the heading has 0.1 rad of noise,
and the label is a Gaussian on the centreline point ``step_px x U(0.8, 1.2)`` ahead, or an empty
map when the cable ends before that (this teaches the ENDPOINT stop; 10 % of samples are taken
near a cable end). 40 % are taken
where the cable passes close to other cable (crossings, parallel runs), the hard cases. Crops are
randomly mirrored across the heading; grey level, contrast and noise are jittered.

Example, a few steps on one procedural image (``ltodo train tracer`` runs thousands):

>>> import tempfile
>>> from ltodo.perception.synth import SynthParams, render
>>> from ltodo.perception.train import TrainImage, TrainSettings, train
>>> sample = render(7, SynthParams(width=516, height=386))
>>> images = [TrainImage(sample.rgb, [c.pixels for c in sample.cables])]
>>> with tempfile.TemporaryDirectory() as out:
...     metrics = train(images, out, TrainSettings(steps=3, batch=4, seed=0))
>>> metrics["steps"], metrics["images"]
(3, 1)
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ltodo.perception.learned import LearnedTracer, TracerConfig, image_features
from ltodo.perception.trace import arc_length, resample
from ltodo.perception.tracer_net import TinyUNet, make_input, to_crop
from ltodo.torch_import import F, torch
from ltodo.training import Resumable


@dataclass
class TrainImage:
    """An RGB image and the ordered centrelines (each (N, 2), x, y) of its cables."""

    rgb: np.ndarray
    cables: list[np.ndarray]
    source: str = ""


@dataclass(frozen=True)
class TrainSettings:
    """Optimisation settings."""

    steps: int = 3000
    batch: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-4
    seed: int = 0
    pos_weight: float = 20.0  # extra BCE weight on label pixels
    p_hard: float = 0.4  # share of samples near other cable
    checkpoint_every: int = 250
    threads: int = 1  # a second thread slows these small ops down badly when the machine is busy
    config: TracerConfig = field(default_factory=TracerConfig)


class _Pool:
    """Images as feature tensors and cables as 1-px polylines with their arc lengths."""

    def __init__(self, images: list[TrainImage]) -> None:
        if not images:
            raise ValueError("no training images")
        self.feats = [torch.from_numpy(image_features(im.rgb)) for im in images]
        self.cables: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        for i, im in enumerate(images):
            dense_all = [resample(np.asarray(c, dtype=np.float64), 1.0) for c in im.cables if len(c) >= 2]
            for k, dense in enumerate(dense_all):
                s = arc_length(dense)
                if s[-1] < 60:
                    continue
                coarse = dense[::4]
                others = [d[::4] for j, d in enumerate(dense_all) if j != k]
                near = np.zeros(len(coarse), dtype=bool)
                for o in others:
                    dd = np.sqrt(((coarse[:, None] - o[None]) ** 2).sum(-1)).min(1)
                    near |= dd < 20
                # same cable, far along the arc but close in the image
                dd = np.sqrt(((coarse[:, None] - coarse[None]) ** 2).sum(-1))
                sep = np.abs(np.arange(len(coarse))[:, None] - np.arange(len(coarse))[None]) > 12
                near |= ((dd < 20) & sep).any(1)
                near |= _bends(coarse) > 0.5  # tight bends: the heading there says little
                hard = np.nonzero(near)[0] * 4
                self.cables.append((i, dense, s, hard))
        if not self.cables:
            raise ValueError("no cable of 60 px or more in the training images")


def _bends(coarse: np.ndarray, reach: int = 4) -> np.ndarray:
    """Turning angle (rad) at each point of a 4-px-spaced polyline over +-``reach`` points (16 px)."""
    n = len(coarse)
    idx = np.arange(n)
    a = coarse[np.clip(idx - reach, 0, n - 1)]
    b = coarse[np.clip(idx + reach, 0, n - 1)]
    u, v = coarse - a, b - coarse
    nu, nv = np.linalg.norm(u, axis=1), np.linalg.norm(v, axis=1)
    cos = (u * v).sum(1) / np.maximum(nu * nv, 1e-9)
    ang = np.arccos(np.clip(cos, -1.0, 1.0))
    return np.where((nu > 1e-6) & (nv > 1e-6), ang, 0.0)


def _point_at(dense: np.ndarray, s: np.ndarray, at: np.ndarray) -> np.ndarray:
    at = np.clip(at, 0.0, s[-1])
    return np.stack([np.interp(at, s, dense[:, 0]), np.interp(at, s, dense[:, 1])], -1)


def make_batch(pool: _Pool, cfg: TracerConfig, n: int, rng: np.random.Generator, p_hard: float = 0.4):
    """(input (n, 3, S, S), label (n, S, S)) for ``n`` random samples, grouped by image."""
    xs, ys = [], []
    per = 8
    for g in range(0, n, per):
        m = min(per, n - g)
        img = int(rng.integers(len(pool.feats)))
        idx = [j for j, c in enumerate(pool.cables) if c[0] == img] or list(range(len(pool.cables)))
        cen, ang, hist, tgt, has = [], [], [], [], []
        for _ in range(m):
            _, dense, s, hard = pool.cables[int(rng.choice(idx))]
            if rng.random() < 0.5:
                dense = dense[::-1]
                s = s[-1] - s[::-1]
                hard = len(dense) - 1 - hard
            r = rng.random()
            if r < 0.1:  # near the end of the cable: teaches the stop
                at = s[-1] - rng.uniform(0.0, 1.5 * cfg.step_px)
            elif len(hard) and r < 0.1 + p_hard:
                at = float(s[int(rng.choice(hard))]) + rng.uniform(-cfg.step_px, cfg.step_px)
            else:
                at = rng.uniform(0.0, s[-1])
            at = float(np.clip(at, cfg.step_px * 0.5, s[-1]))
            gaps = cfg.step_px * rng.uniform(0.8, 1.2, cfg.history - 1)
            back = at - np.concatenate([np.cumsum(gaps[::-1])[::-1], [0.0]])
            h = _point_at(dense, s, back) + rng.normal(0.0, 1.0, (cfg.history, 2))
            h[-1] = _point_at(dense, s, np.array([at]))[0] + rng.normal(0.0, 0.7, 2)
            d = h[-1] - h[-2]
            a = math.atan2(d[1], d[0]) + rng.normal(0.0, 0.1)
            ahead = at + cfg.step_px * rng.uniform(0.8, 1.2)
            ok = ahead <= s[-1] or s[-1] - at > 0.4 * cfg.step_px
            cen.append(h[-1])
            ang.append(a)
            hist.append(h)
            tgt.append(_point_at(dense, s, np.array([ahead]))[0])
            has.append(ok)
        cen_t = torch.tensor(np.array(cen), dtype=torch.float32)
        ang_t = torch.tensor(np.array(ang), dtype=torch.float32)
        flip = torch.from_numpy(rng.random(m) < 0.5)
        x = make_input(
            cfg, pool.feats[img], cen_t, ang_t, torch.tensor(np.array(hist), dtype=torch.float32), flip
        )
        tc = to_crop(cfg, torch.tensor(np.array(tgt), dtype=torch.float32)[:, None], cen_t, ang_t, flip)[:, 0]
        gr = torch.arange(cfg.crop_px, dtype=torch.float32)
        yy, xx = torch.meshgrid(gr, gr, indexing="ij")
        lab = torch.exp(
            -((xx[None] - tc[:, 0, None, None]) ** 2 + (yy[None] - tc[:, 1, None, None]) ** 2)
            / (2 * cfg.sigma**2)
        )
        lab = lab * torch.tensor(has, dtype=torch.float32)[:, None, None]
        xs.append(x)
        ys.append(lab)
    x = torch.cat(xs)
    y = torch.cat(ys)
    # Photometric jitter of the grey channel, gain of the distance channel, noise.
    gen = torch.Generator().manual_seed(int(rng.integers(2**31)))
    b = len(x)
    x[:, 0] = (
        (x[:, 0] - 0.5) * (0.7 + 0.6 * torch.rand(b, 1, 1, generator=gen))
        + 0.5
        + 0.2 * (torch.rand(b, 1, 1, generator=gen) - 0.5)
    )
    x[:, 1] = x[:, 1] * (0.75 + 0.5 * torch.rand(b, 1, 1, generator=gen))
    x[:, :2] += 0.03 * torch.randn(b, 2, cfg.crop_px, cfg.crop_px, generator=gen)
    return x, y


def _loss(logits: torch.Tensor, label: torch.Tensor, pos_weight: float) -> torch.Tensor:
    w = 1.0 + pos_weight * label
    return F.binary_cross_entropy_with_logits(logits, label, weight=w)


@torch.no_grad()
def evaluate(model: TinyUNet, pool: _Pool, cfg: TracerConfig, n: int = 512, seed: int = 12345) -> dict:
    """Crop-level metrics on ``n`` fixed samples: hit rate (argmax within 4 image px of the label
    peak), stop accuracy (peak below 0.2 exactly when the label is empty), and mean loss."""
    model.eval()
    x, y = make_batch(pool, cfg, n, np.random.default_rng(seed), p_hard=0.4)
    logits = model(x)
    prob = torch.sigmoid(logits)
    has = y.flatten(1).amax(1) > 0.5
    s = cfg.crop_px
    k = prob.flatten(1).argmax(1)
    kt = y.flatten(1).argmax(1)
    dist = torch.sqrt(((k // s - kt // s) ** 2 + (k % s - kt % s) ** 2).float()) * cfg.crop_scale
    peak = prob.flatten(1).amax(1)
    hit = ((dist <= 4.0) & has & (peak >= 0.2)).float().sum() / has.float().sum().clamp_min(1)
    stop_ok = ((peak < 0.2) == ~has).float().mean()
    model.train()
    return {
        "hit_rate_4px": float(hit),
        "stop_accuracy": float(stop_ok),
        "loss": float(_loss(logits, y, 20.0)),
        "samples": n,
        "empty_labels": int((~has).sum()),
    }


def train(
    images: list[TrainImage],
    out: str | Path,
    settings: TrainSettings | None = None,
    val_images: list[TrainImage] | None = None,
    progress: bool = True,
) -> dict:
    """Train from ``images``; write ``OUT/tracer.pt`` and ``OUT/metrics.json``; return the metrics.

    Resumes from ``OUT/checkpoint.pt`` when it exists (same settings), so an interrupted run picks
    up where it stopped and ends with the same weights as an uninterrupted one."""
    st = settings or TrainSettings()
    cfg = st.config
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(st.threads)
    torch.manual_seed(st.seed)
    pool = _Pool(images)
    val = _Pool(val_images) if val_images else pool
    model = TinyUNet(3, cfg.base)
    ckpt_path = out / "checkpoint.pt"
    run = Resumable.adamw(model, st.lr, st.weight_decay, st.steps, pct_start=0.1)
    run.load(ckpt_path)
    losses, t_prev = run.losses, run.seconds
    t0 = time.monotonic()
    model.train()
    while run.step < st.steps:
        rng = np.random.default_rng([st.seed, run.step])  # per-step stream: resuming changes nothing
        x, y = make_batch(pool, cfg, st.batch, rng, st.p_hard)
        run.update(_loss(model(x), y, st.pos_weight))
        run.report(st.steps, t0, progress, ckpt_path, st.checkpoint_every)
    if progress:
        sys.stderr.write("\n")
    metrics = {
        "train_seconds": round(t_prev + time.monotonic() - t0, 1),
        "steps": st.steps,
        "final_train_loss": float(np.mean(losses[-100:])) if losses else None,
        "validation": evaluate(model, val, cfg),
        "parameters": sum(p.numel() for p in model.parameters()),
        "settings": {k: v for k, v in asdict(st).items() if k != "config"},
        "config": asdict(cfg),
        "images": len(images),
        "val_images": len(val_images or []),
        "cables": len(pool.cables),
    }
    LearnedTracer(model, cfg).save(out / "tracer.pt")
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    return metrics


def write_model_card(out: Path, metrics: dict) -> Path:
    """``OUT/MODEL_CARD.md`` from the metrics of :func:`train` (data, settings, figures)."""
    cfg, st, val = metrics["config"], metrics["settings"], metrics["validation"]
    size = (out / "tracer.pt").stat().st_size if (out / "tracer.pt").exists() else 0
    text = f"""# Learned cable tracer (`tracer.pt`)

Written by `{metrics.get("command", "ltodo train tracer")}`; reproduce with the same command
(seeded: same data, same batches, same weights on the same torch build).

## Model
`ltodo.perception.tracer_net.TinyUNet`: a three-level U-Net ({cfg["base"]}/{2 * cfg["base"]}/{4 * cfg["base"]}
channels, one dilated conv at the bottom), {metrics["parameters"]} parameters, {size / 1024:.0f} KiB.
Input: a {cfg["crop_px"]} x {cfg["crop_px"]} crop at {cfg["crop_scale"]} image px per crop px, rotated to the
heading, with 3 channels (grey, colour distance from the table, last {cfg["history"]} trace points drawn
0.5 -> 1.0). Output: one heatmap logit per crop pixel; the next point is {cfg["step_px"]} px ahead on
average. Stopping: heatmap peak < 0.2 (cable end), image edge, retrace, step limit.

## Data
{metrics["images"]} training images: {json.dumps(metrics.get("sources", {}))} (procedural renders of
`ltodo.perception.synth` at 1032 x 772, and simulator frames of the training tiers at seeds 0.. -
the benchmark uses seeds from 1000 and the `unseen` tier, never trained on). {metrics["cables"]}
cables. Validation: {metrics["val_images"]} procedural renders with seeds never used in training.

## Training
{metrics["steps"]} steps of batch {st["batch"]}, AdamW lr {st["lr"]} (one-cycle), weight decay
{st["weight_decay"]}, BCE with label-pixel weight 1 + {st["pos_weight"]}, Gaussian labels sigma {cfg["sigma"]}
crop px, {int(100 * st["p_hard"])} % of samples near other cable or in tight bends, mirrored /
photometric jitter;
seed {st["seed"]}, {st["threads"]} CPU threads, {metrics["train_seconds"]} s of training
(+ {metrics.get("data_seconds", 0)} s making the data; simulator frames are reused from the
`--cache` directory when present). Wall times depend on the machine's load.

## Metrics (validation crops, {val["samples"]} samples)
- hit rate (argmax within 4 image px of the label, when the cable goes on): {val["hit_rate_4px"]:.3f}
- stop accuracy (peak below 0.2 exactly when the cable ends): {val["stop_accuracy"]:.3f}
- loss: {val["loss"]:.4f}; final training loss {metrics["final_train_loss"]:.4f}

Full-trace figures on held-out simulator tiers: `ltodo bench tracing` (BENCHMARKS.md).

## Limits
Trained on rendered and simulated cables only (no real images); cables 7-16 px wide at 1032 x 772.
"""
    path = out / "MODEL_CARD.md"
    path.write_text(text)
    return path
