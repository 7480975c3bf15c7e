"""Training of the over/under classifier (:mod:`ltodo.topology.classifier`) from exact crossings.

Data. A :class:`Scene` is an image, the true centreline of every cable and the true crossings, each
with the over and the under strand given as ``(cable, fractional centreline index)``: from a
simulator frame (:func:`scene_from_truth`, ``truth.json`` of ``services/simulator/DATASET.md``) or a
procedural render (:func:`scene_from_synth`, over/under from the exact heights). The classifier
runs on *traced* paths at inference, so training does not crop on the centreline itself:
:func:`jitter_path` turns a centreline into a tracer-like path (a smooth sideways offset of a few
pixels, straight segments every 4 to 20 px), the crossings are found on those paths with the same
code as at inference (:func:`~ltodo.topology.trace_crossings.crossings_from_traces`) and each found
crossing is matched to a true one (:func:`label_visits`); visits with no true crossing near them are
left out. Each visit's crop is taken at a random scale (0.8-1.25 x) so that thinner and thicker
cables than the training tiers' look familiar.

Training (:func:`train`): BCE on the raw logit with random flips, chroma channel permutations and
contrast changes of the crops; AdamW with a one-cycle schedule. Every step draws its batch from its
own seeded stream, and ``OUT/checkpoint.pt`` is written every ``checkpoint_every`` steps, so an
interrupted run resumes where it stopped and ends with the same weights. The temperature is then
fitted on the validation scenes (never the benchmark's held-out seeds) and the model card
(:func:`write_model_card`) reports accuracy and calibration before and after it.

Pure torch/numpy: the command line (``ltodo train classifier``, ``services/perception/cli.py``)
reads the simulator frames and hands scenes in.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ltodo.topology.calibration import calibrated, expected_calibration_error, fit_temperature, sigmoid
from ltodo.topology.classifier import CnnClassifier, CropParameters, visit_crops
from ltodo.topology.classifier_net import OverUnderNet, symmetric_logits
from ltodo.topology.correction import posterior_over
from ltodo.topology.trace_crossings import TraceVisit, crossings_from_traces
from ltodo.torch_import import nn, torch
from ltodo.training import Resumable, progress_bar

Strand = tuple[int, float]  # (cable, fractional index into that cable's centreline)


@dataclass(frozen=True)
class TrueCrossing:
    """One crossing of the true centrelines: pixel, the over and the under strand."""

    pixel: tuple[float, float]
    over: Strand
    under: Strand


@dataclass
class Scene:
    """An image with its true centrelines (``(N_i, 2)`` pixels) and crossings."""

    rgb: np.ndarray
    cables: list[np.ndarray]
    crossings: list[TrueCrossing]
    source: str = ""


def _fraction_on_segment(line: np.ndarray, seg: int, pixel: Sequence[float]) -> float:
    seg = min(max(int(seg), 0), len(line) - 2)
    a, b = line[seg], line[seg + 1]
    d = b - a
    t = float(np.dot(np.asarray(pixel) - a, d) / max(float(np.dot(d, d)), 1e-12))
    return seg + min(max(t, 0.0), 1.0)


def scene_from_truth(rgb: np.ndarray, truth: dict, source: str = "sim") -> Scene:
    """A simulator frame: ``pixels`` of every cable and its ``crossings`` (segment ``i`` joins
    centreline points ``i`` and ``i + 1``; the over strand is the higher one)."""
    cables = [np.asarray(c["pixels"], dtype=float) for c in truth["cables"]]
    out = []
    for c in truth.get("crossings", []):
        px = (float(c["pixel"][0]), float(c["pixel"][1]))
        oc, uc = int(c["over_cable"]), int(c["under_cable"])
        over = (oc, _fraction_on_segment(cables[oc], c["over_segment"], px))
        under = (uc, _fraction_on_segment(cables[uc], c["under_segment"], px))
        out.append(TrueCrossing(px, over, under))
    return Scene(np.asarray(rgb), cables, out, source)


def scene_from_synth(sample, min_gap: float = 0.1, source: str = "synth") -> Scene:
    """A procedural render (:class:`ltodo.perception.synth.SynthSample`). Crossings whose two
    heights differ by less than ``min_gap`` are left out: the tube's own relief (up to 0.08 of a
    height unit) then decides the z-buffer pixel by pixel, and the picture shows two cables
    passing through each other, which no label describes."""
    cables = [np.asarray(c.pixels, dtype=float) for c in sample.cables]
    out = []
    for c in sample.crossings:
        px = (float(c.pixel[0]), float(c.pixel[1]))
        so = _fraction_on_segment(cables[c.over_cable], c.over_segment, px)
        su = _fraction_on_segment(cables[c.under_cable], c.under_segment, px)
        # the renderer's segments span 3 centreline points; refine on the two nearest
        so = _nearest_param(cables[c.over_cable], px, so)
        su = _nearest_param(cables[c.under_cable], px, su)
        h_over = np.interp(so, np.arange(len(cables[c.over_cable])), sample.cables[c.over_cable].heights)
        h_under = np.interp(su, np.arange(len(cables[c.under_cable])), sample.cables[c.under_cable].heights)
        if h_over - h_under < min_gap:
            continue
        out.append(TrueCrossing(px, (c.over_cable, so), (c.under_cable, su)))
    return Scene(np.asarray(sample.rgb), cables, out, source)


def _nearest_param(line: np.ndarray, pixel: Sequence[float], near: float, reach: int = 4) -> float:
    lo = max(int(near) - reach, 0)
    hi = min(int(near) + reach, len(line) - 2)
    best, arg = math.inf, near
    for seg in range(lo, hi + 1):
        s = _fraction_on_segment(line, seg, pixel)
        q = line[seg] + (s - seg) * (line[seg + 1] - line[seg])
        d = float(np.hypot(*(q - np.asarray(pixel))))
        if d < best:
            best, arg = d, s
    return arg


@dataclass(frozen=True)
class JitterParameters:
    """How a tracer's path differs from the centreline (pixels).

    Attributes:
        step: range of the spacing of path points (the learned tracer steps about 16 px).
        offset: standard deviation of the smooth sideways offset.
        max_offset: the offset is clipped here (a tracer stays on the cable).
        wavelength: range of the wavelength of the offset's variation along the cable.
    """

    step: tuple[float, float] = (4.0, 20.0)
    offset: float = 1.5
    max_offset: float = 4.0
    wavelength: tuple[float, float] = (40.0, 200.0)


def _resample_with_param(
    line: np.ndarray, spacing: float, phase: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``spacing`` px of arc length (first and last kept) and their fractional index."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    t = np.arange(phase, arc[-1], spacing)
    t = np.unique(np.concatenate([[0.0], t[t > 0], [arc[-1]]]))
    idx = np.interp(t, arc, np.arange(len(line), dtype=float))
    pts = np.stack([np.interp(t, arc, line[:, 0]), np.interp(t, arc, line[:, 1])], axis=1)
    return pts, idx


def jitter_path(
    line: np.ndarray, rng: np.random.Generator, params: JitterParameters | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """A tracer-like path along the centreline ``line`` and each point's fractional index on it.

    The centreline is resampled every pixel, shifted sideways by a smooth random offset (a constant
    plus two sinusoids, clipped to ``max_offset``) and then sampled every ``step`` px with a random
    phase, so straight segments cut the corners of bends as a tracer's do."""
    p = params or JitterParameters()
    dense, idx = _resample_with_param(np.asarray(line, dtype=float), 1.0)
    if len(dense) < 3:
        return dense, idx
    tangent = np.gradient(dense, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True) + 1e-12
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    s = np.arange(len(dense), dtype=float)
    off = np.full(len(dense), rng.normal(0.0, p.offset))
    for _ in range(2):
        lam = rng.uniform(*p.wavelength)
        off += rng.normal(0.0, p.offset) * np.sin(2 * np.pi * s / lam + rng.uniform(0, 2 * np.pi))
    off = np.clip(off, -p.max_offset, p.max_offset)
    moved = dense + normal * off[:, None]
    step = rng.uniform(*p.step)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(moved, axis=0), axis=1))])
    t = np.arange(rng.uniform(0, step), arc[-1], step)
    t = np.unique(np.concatenate([[0.0], t, [arc[-1]]]))
    pts = np.stack([np.interp(t, arc, moved[:, 0]), np.interp(t, arc, moved[:, 1])], axis=1)
    return pts, np.interp(t, arc, idx)


@dataclass(frozen=True)
class LabelledVisits:
    """Matched visits of one trace: the visits, 1 (over) or 0 (under) each, and a crossing key
    that the two visits of one physical crossing share (scene-wide)."""

    trace: int
    visits: tuple[TraceVisit, ...]
    labels: np.ndarray
    keys: tuple[int, ...]


def _strand_distance(a: Strand, b: Strand, lines: Sequence[np.ndarray]) -> float:
    """Pixels along cable ``a[0]`` between two fractional indices (inf on different cables)."""
    if a[0] != b[0]:
        return math.inf
    line = lines[a[0]]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    at = np.interp([a[1], b[1]], np.arange(len(line), dtype=float), arc)
    return float(abs(at[1] - at[0]))


def label_visits(
    scene: Scene,
    traces: Sequence[np.ndarray],
    params: Sequence[np.ndarray],
    tol: float = 12.0,
) -> list[LabelledVisits]:
    """Crossings of ``traces`` (one per cable of ``scene``, point ``k`` of trace ``i`` at
    fractional centreline index ``params[i][k]``) with their true over/under.

    A found crossing takes the true crossing within ``tol`` px whose two strands are nearest to
    the found visits' strands (within ``tol`` px along each cable); the visit on the true over
    strand is labelled 1. Found crossings with no such true crossing (a jittered path crossing
    where the cables only run close) are left out, and so are true crossings matched twice."""
    visits = crossings_from_traces(list(traces))
    lines = scene.cables
    by_id: dict[int, list[tuple[int, int, Strand]]] = {}
    for ti, row in enumerate(visits):
        for k, v in enumerate(row):
            s = float(np.interp(v.index, np.arange(len(params[ti]), dtype=float), params[ti]))
            by_id.setdefault(v.id, []).append((ti, k, (ti, s)))
    label: dict[tuple[int, int], int] = {}
    key: dict[tuple[int, int], int] = {}
    used: dict[int, int] = {}
    for cid, pair in by_id.items():
        if len(pair) != 2:
            continue
        (ta, ka, sa), (tb, kb, sb) = pair
        xy = visits[ta][ka].xy
        best, arg = math.inf, None
        for j, tc in enumerate(scene.crossings):
            if math.dist(xy, tc.pixel) > tol:
                continue
            for a_over in (True, False):
                first, second = (tc.over, tc.under) if a_over else (tc.under, tc.over)
                d = max(_strand_distance(sa, first, lines), _strand_distance(sb, second, lines))
                if d <= tol and d < best:
                    best, arg = d, (j, a_over)
        if arg is None:
            continue
        j, a_over = arg
        used[j] = used.get(j, 0) + 1
        label[(ta, ka)], label[(tb, kb)] = int(a_over), int(not a_over)
        key[(ta, ka)] = key[(tb, kb)] = cid
    twice = {j for j, n in used.items() if n > 1}
    out = []
    for ti, row in enumerate(visits):
        ks = [k for k in range(len(row)) if (ti, k) in label]
        if twice:  # a true crossing claimed by two found ones: drop both (a near-tangent touch)
            ks = [k for k in ks if not _claims(scene, row[k], twice, tol)]
        if ks:
            out.append(
                LabelledVisits(
                    ti,
                    tuple(row[k] for k in ks),
                    np.array([label[(ti, k)] for k in ks], dtype=np.int64),
                    tuple(key[(ti, k)] for k in ks),
                )
            )
    return out


def _claims(scene: Scene, v: TraceVisit, twice: set[int], tol: float) -> bool:
    return any(math.dist(v.xy, scene.crossings[j].pixel) <= tol for j in twice)


@dataclass
class CropSet:
    """Crops (float16), labels (1 over), crossing keys (two visits per key) and sources."""

    x: np.ndarray
    y: np.ndarray
    key: np.ndarray
    source: np.ndarray

    def __len__(self) -> int:
        return len(self.y)


def scene_crops(
    scene: Scene,
    rng: np.random.Generator,
    crop: CropParameters,
    jitter: JitterParameters | None = None,
    scale_range: tuple[float, float] = (0.8, 1.25),
    key_base: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Crops, labels and keys of one scene's matched visits: jittered paths (``jitter``, or the
    centrelines themselves when ``None``), a random crop scale per scene in ``scale_range``."""
    if jitter is None:
        traces = [np.asarray(c, dtype=float) for c in scene.cables]
        params = [np.arange(len(c), dtype=float) for c in scene.cables]
    else:
        pairs = [jitter_path(c, rng, jitter) for c in scene.cables]
        traces, params = [p[0] for p in pairs], [p[1] for p in pairs]
    ok = [len(t) >= 2 for t in traces]
    if not all(ok):
        return _empty(crop)
    labelled = label_visits(scene, traces, params)
    cp = replace(crop, scale=crop.scale * float(rng.uniform(*scale_range)))
    xs, ys, ks = [], [], []
    for lv in labelled:
        xs.append(visit_crops(scene.rgb, traces[lv.trace], lv.visits, cp))
        ys.append(lv.labels)
        ks.append(np.asarray(lv.keys, dtype=np.int64) + key_base)
    if not xs:
        return _empty(crop)
    return np.concatenate(xs).astype(np.float16), np.concatenate(ys), np.concatenate(ks)


def _empty(crop: CropParameters) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = crop.size
    return np.zeros((0, crop.channels, s, s), np.float16), np.zeros(0, np.int64), np.zeros(0, np.int64)


def build_crops(
    scenes: Sequence[Scene],
    repeats: int,
    seed: int,
    crop: CropParameters | None = None,
    jitter: JitterParameters | None = None,
    scale_range: tuple[float, float] = (0.8, 1.25),
    progress: bool = False,
) -> CropSet:
    """``repeats`` jittered passes over every scene (a new path each time), seeded per scene and
    pass, so the same arguments give the same crops."""
    crop = crop or CropParameters()
    jitter = jitter or JitterParameters()
    xs, ys, ks, src = [], [], [], []
    t0 = time.monotonic()
    for i, sc in enumerate(scenes):
        for r in range(repeats):
            rng = np.random.default_rng([seed, i, r])
            x, y, k = scene_crops(sc, rng, crop, jitter, scale_range, key_base=(i * repeats + r) * 10_000)
            xs.append(x)
            ys.append(y)
            ks.append(k)
            src += [sc.source] * len(y)
        if progress:
            progress_bar(i + 1, len(scenes), t0, f"{sum(len(y) for y in ys)} crops")
    if progress:
        sys.stderr.write("\n")
    if not xs:
        x0, y0, k0 = _empty(crop)
        return CropSet(x0, y0, k0, np.zeros(0, dtype=object))
    return CropSet(np.concatenate(xs), np.concatenate(ys), np.concatenate(ks), np.asarray(src, dtype=object))


@dataclass(frozen=True)
class ClassifierTrainSettings:
    """Optimisation settings (defaults: the shipped model)."""

    steps: int = 3000
    batch: int = 128
    lr: float = 3e-3
    weight_decay: float = 1e-4
    seed: int = 0
    threads: int = 1
    width: int = 16
    checkpoint_every: int = 250
    crop: CropParameters = field(default_factory=CropParameters)


def augment(x: torch.Tensor, rng: np.random.Generator, colour: bool) -> torch.Tensor:
    """Random flips (over/under is unchanged by them), a random chroma channel order (colours the
    training tiers never had), and a random grey contrast, brightness and noise."""
    b = x.shape[0]
    x = x.clone()
    fu = torch.from_numpy(rng.random(b) < 0.5)
    fv = torch.from_numpy(rng.random(b) < 0.5)
    x[fu] = x[fu].flip(-1)
    x[fv] = x[fv].flip(-2)
    gain = torch.from_numpy(rng.uniform(0.6, 1.4, b).astype(np.float32))[:, None, None]
    bias = torch.from_numpy(rng.uniform(-0.2, 0.2, b).astype(np.float32))[:, None, None]
    noise = torch.from_numpy(rng.uniform(0.0, 0.04, b).astype(np.float32))[:, None, None]
    g = x[:, 0]
    x[:, 0] = (g - 0.5) * gain + 0.5 + bias + noise * torch.randn(g.shape, generator=_gen(rng))
    if colour:
        perm = np.stack([rng.permutation(3) for _ in range(b)]) + 3
        chroma = torch.gather(x, 1, torch.from_numpy(perm)[:, :, None, None].expand(-1, -1, *x.shape[2:]))
        x[:, 3:6] = chroma * gain[:, None]
    return x


def _gen(rng: np.random.Generator) -> torch.Generator:
    return torch.Generator().manual_seed(int(rng.integers(2**62)))


def predict_logits(net: nn.Module, x: np.ndarray, symmetric: bool = True, batch: int = 1024) -> np.ndarray:
    """Raw logits of float crops ``x`` (eval mode, no gradients)."""
    net.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(x), batch):
            xb = torch.from_numpy(np.asarray(x[i : i + batch], dtype=np.float32))
            out.append((symmetric_logits(net, xb) if symmetric else net(xb)).double().numpy())
    return np.concatenate(out) if out else np.zeros(0)


def crossing_accuracy(p_over: np.ndarray, labels: np.ndarray, keys: np.ndarray) -> tuple[float, int]:
    """Fraction of crossings (visit pairs sharing a key) labelled right after the two-visit
    posterior (:func:`~ltodo.topology.correction.posterior_over`), and how many pairs there were."""
    where: dict[int, list[int]] = {}
    for i, k in enumerate(keys.tolist()):
        where.setdefault(k, []).append(i)
    right = n = 0
    for idx in where.values():
        if len(idx) != 2:
            continue
        a, b = idx
        post = posterior_over(float(p_over[a]), float(p_over[b]))
        right += int((post >= 0.5) == bool(labels[a] == 1))
        n += 1
    return (right / n if n else math.nan), n


def reliability_table(probs: np.ndarray, labels: np.ndarray, bins: int = 10) -> list[dict]:
    """Per confidence bin (``max(p, 1 - p)`` in ``bins`` equal bins of ``[0.5, 1]``): visits,
    mean confidence and accuracy; the rows behind :func:`expected_calibration_error`."""
    p = np.asarray(probs, dtype=float)
    y = np.asarray(labels)
    conf = np.maximum(p, 1 - p)
    right = (p >= 0.5) == (y == 1)
    which = np.minimum(((conf - 0.5) / 0.5 * bins).astype(int), bins - 1)
    rows = []
    for b in range(bins):
        sel = which == b
        rows.append(
            {
                "lo": 0.5 + 0.5 * b / bins,
                "hi": 0.5 + 0.5 * (b + 1) / bins,
                "n": int(sel.sum()),
                "confidence": float(conf[sel].mean()) if sel.any() else None,
                "accuracy": float(right[sel].mean()) if sel.any() else None,
            }
        )
    return rows


def calibration_report(logits: np.ndarray, labels: np.ndarray, keys: np.ndarray, temperature: float) -> dict:
    """Per-visit and per-crossing accuracy, ECE (10 bins) at ``T = 1`` and at ``temperature``, and
    the reliability table after it."""
    raw = sigmoid(logits)
    cal = calibrated(logits, temperature)
    acc_x, n_x = crossing_accuracy(cal, labels, keys)
    return {
        "visits": int(len(labels)),
        "crossings": n_x,
        "visit_accuracy": float(np.mean((raw >= 0.5) == (labels == 1))) if len(labels) else math.nan,
        "crossing_accuracy": acc_x,
        "ece_before": expected_calibration_error(raw, labels, bins=10) if len(labels) else math.nan,
        "ece_after": expected_calibration_error(cal, labels, bins=10) if len(labels) else math.nan,
        "nll_before": _nll(raw, labels),
        "nll_after": _nll(cal, labels),
        "reliability": reliability_table(cal, labels, 10),
    }


def _nll(p: np.ndarray, y: np.ndarray) -> float:
    q = np.clip(np.where(y == 1, p, 1 - p), 1e-12, 1.0)
    return float(-np.mean(np.log(q))) if len(q) else math.nan


def train(
    train_set: CropSet,
    val_set: CropSet,
    out: str | Path,
    settings: ClassifierTrainSettings | None = None,
    progress: bool = True,
    calibrate_on: str | None = "sim",
    stop_after: int | None = None,
) -> dict:
    """Train on ``train_set``; fit the temperature on ``val_set``; write ``OUT/classifier.pt`` and
    ``OUT/metrics.json``; return the metrics.

    The temperature is fitted on the validation crops of source ``calibrate_on`` when there are
    any (the simulator frames: the procedural renders are harder and would make the model
    under-confident on the scenes it serves), else on all of them. ``stop_after`` ends the run
    (checkpoint written) once that many steps are done and returns ``{"stopped_at": step}``: an
    interruption on purpose, for the resume test.

    Resumes from ``OUT/checkpoint.pt`` when it exists (same settings and data): every step's batch
    and augmentation come from the stream seeded by ``(seed, step)``, so a resumed run ends with
    the same weights as an uninterrupted one."""
    st = settings or ClassifierTrainSettings()
    if len(train_set) == 0 or len(val_set) == 0:
        raise ValueError(f"need training and validation crops, got {len(train_set)} and {len(val_set)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(st.threads)
    torch.manual_seed(st.seed)
    net = OverUnderNet(st.width, st.crop.channels)
    ckpt = out / "checkpoint.pt"
    run = Resumable.adamw(net, st.lr, st.weight_decay, st.steps, pct_start=0.15)
    run.load(ckpt)
    losses, t_prev = run.losses, run.seconds
    loss_fn = nn.BCEWithLogitsLoss()
    t0 = time.monotonic()
    net.train()
    while run.step < st.steps:
        rng = np.random.default_rng([st.seed, 1, run.step])
        idx = rng.integers(0, len(train_set), st.batch)
        xb = augment(torch.from_numpy(train_set.x[idx].astype(np.float32)), rng, st.crop.colour)
        yb = torch.from_numpy(train_set.y[idx].astype(np.float32))
        run.update(loss_fn(net(xb), yb))
        run.report(st.steps, t0, progress, ckpt, st.checkpoint_every)
        saved = run.step % st.checkpoint_every == 0
        if saved and stop_after is not None and run.step >= stop_after and run.step < st.steps:
            return {"stopped_at": run.step}
    if progress:
        sys.stderr.write("\n")
    train_seconds = t_prev + time.monotonic() - t0
    z_val = predict_logits(net, val_set.x)
    fit = val_set.source == calibrate_on
    if not fit.any():
        fit = np.ones(len(val_set), dtype=bool)
    temperature = fit_temperature(z_val[fit], val_set.y[fit])
    clf = CnnClassifier(net, temperature, st.crop, symmetric=True)
    clf.save(out / "classifier.pt")
    per_source = {}
    for src in sorted(set(val_set.source.tolist())):
        sel = val_set.source == src
        per_source[src] = calibration_report(z_val[sel], val_set.y[sel], val_set.key[sel], temperature)
    metrics = {
        "train_seconds": round(train_seconds, 1),
        "steps": st.steps,
        "final_train_loss": float(np.mean(losses[-100:])) if losses else None,
        "temperature": temperature,
        "temperature_fitted_on": calibrate_on if (val_set.source == calibrate_on).any() else "all",
        "validation": calibration_report(z_val, val_set.y, val_set.key, temperature),
        "validation_by_source": per_source,
        "parameters": sum(p.numel() for p in net.parameters()),
        "weights_bytes": (out / "classifier.pt").stat().st_size,
        "settings": {k: v for k, v in asdict(st).items() if k != "crop"},
        "crop": asdict(st.crop),
        "train_crops": len(train_set),
        "train_crops_by_source": {
            s: int((train_set.source == s).sum()) for s in sorted(set(train_set.source))
        },
        "val_crops": len(val_set),
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    return metrics


def _fmt(x: float | None, pct: bool = False) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{100 * x:.1f} %" if pct else f"{x:.4f}"


def write_model_card(out: str | Path, metrics: dict) -> Path:
    """``OUT/MODEL_CARD.md`` from the metrics of :func:`train` (and what the caller added:
    ``command``, ``data``)."""
    out = Path(out)
    v = metrics["validation"]
    lines = [
        "# Over/under classifier (`classifier.pt`)",
        "",
        "Written by `ltodo train classifier` (do not edit by hand). Architecture and inputs: "
        "`ltodo/topology/classifier.py`; training: `ltodo/topology/train_classifier.py`.",
        "",
        f"- Command: `{metrics.get('command', 'ltodo train classifier')}`",
        f"- Parameters: {metrics['parameters']}; file {metrics['weights_bytes'] / 1024:.0f} KiB",
        f"- Crop: {metrics['crop']}",
        f"- Settings: {metrics['settings']}",
        f"- Training crops: {metrics['train_crops']} ({metrics['train_crops_by_source']}); "
        f"validation crops: {metrics['val_crops']}",
        f"- Training time: {metrics['train_seconds']} s ({metrics['steps']} steps); "
        f"data: {metrics.get('data_seconds', '-')} s",
        f"- Temperature (fitted on the validation split): {metrics['temperature']:.3f}",
    ]
    if "data" in metrics:
        lines.append(f"- Data: {metrics['data']}")
    lines += [
        "",
        "## Validation (never the benchmark's held-out seeds)",
        "",
        "| split | visits | crossings | visit accuracy | crossing accuracy (posterior) | ECE before T | "
        "ECE after T | NLL before | NLL after |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in [("all", v), *metrics.get("validation_by_source", {}).items()]:
        lines.append(
            f"| {name} | {r['visits']} | {r['crossings']} | {_fmt(r['visit_accuracy'], True)} | "
            f"{_fmt(r['crossing_accuracy'], True)} | {_fmt(r['ece_before'])} | {_fmt(r['ece_after'])} | "
            f"{_fmt(r['nll_before'])} | {_fmt(r['nll_after'])} |"
        )
    lines += [
        "",
        "ECE: 10 equal bins of the top-label confidence `max(p, 1 - p)` in [0.5, 1]. Reliability after "
        f"the temperature (fitted on the `{metrics.get('temperature_fitted_on', 'all')}` split), per split:",
    ]
    for name, r in [("all", v), *metrics.get("validation_by_source", {}).items()]:
        lines += [
            "",
            f"**{name}**",
            "",
            "| confidence bin | visits | mean confidence | accuracy |",
            "|---|---|---|---|",
        ]
        for row in r["reliability"]:
            lines.append(
                f"| {row['lo']:.2f}-{row['hi']:.2f} | {row['n']} | {_fmt(row['confidence'])} | "
                f"{_fmt(row['accuracy'])} |"
            )
    lines += ["", "Held-out figures (simulator seeds 1000+): `ltodo bench crossings`, BENCHMARKS.md.", ""]
    path = out / "MODEL_CARD.md"
    path.write_text("\n".join(lines))
    return path
