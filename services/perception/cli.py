"""Perception command lines (the ``ltodo`` command wires these ``main`` functions).

ltodo data make --kind synth|sim --n N --seed S --out DIR     training samples (``data_main``)
ltodo train tracer --out models/tracer --seed 0 ...           train the learned tracer (``train_main``)
ltodo train endpoints --out models/endpoints --seed 0 ...     train the learned endpoint detector
ltodo train classifier --out models/classifier --seed 0 ...   train the over/under classifier
ltodo trace IMAGE [--start X,Y] [--tracer analytic|learned] [--json] [--overlay OUT.png]  (``main``)

Synthetic samples use the simulator's layout (``DIR/index.json``, ``DIR/NNNNNN/rgb.png`` and
``truth.json`` with ordered ``pixels`` per cable, endpoints and crossings; ``services/simulator/
DATASET.md``); ``--kind sim`` calls ``services.simulator.cli.dataset`` for one scenario.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ltodo import image_io

SIM_TRAIN_TIERS = (
    "loops",
    "overhand",
    "figure8",
    "two_knots",
    "knot_distractors",
    "multi2",
    "multi3",
    "multi4",
)


def write_synth(n: int, seed: int, out: str | Path, width: int = 1032, height: int = 772) -> Path:
    """``n`` procedural samples (seeds ``seed .. seed + n - 1``) in the dataset layout."""
    from ltodo.perception.synth import SynthParams, render, to_json

    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    from ltodo.progress import progress

    names = []
    for k in progress(range(n), "synth samples"):
        sample = render(seed + k, SynthParams(width=width, height=height))
        d = out / f"{k:06d}"
        d.mkdir(exist_ok=True)
        image_io.write(d / "rgb.png", sample.rgb)
        (d / "truth.json").write_text(json.dumps(to_json(sample), separators=(",", ":")))
        names.append(d.name)
    index = {"format": "ltodo-synth-dataset/1", "scenario": "synth", "seed": seed, "n": n, "samples": names}
    (out / "index.json").write_text(json.dumps(index, indent=1))
    return out


def read_dataset(path: str | Path) -> list[tuple[np.ndarray, dict]]:
    """(rgb, truth) of every sample of a dataset directory (sim or synth)."""
    path = Path(path)
    index = json.loads((path / "index.json").read_text())
    return [
        (image_io.read_rgb(path / s / "rgb.png"), json.loads((path / s / "truth.json").read_text()))
        for s in index["samples"]
    ]


def data_main(argv: list[str] | None = None) -> int:
    """``ltodo data make --kind synth|sim --n N --seed S --out DIR [--scenario NAME]``."""
    parser = argparse.ArgumentParser(prog="ltodo data", description="training samples for the tracer")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("make", help="write N samples (rgb.png + truth.json each)")
    p.add_argument("--kind", choices=["synth", "sim"], required=True)
    p.add_argument("--n", type=int, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--scenario", default="multi3", help="sim only: scenario tier")
    p.add_argument("--width", type=int, default=1032)
    p.add_argument("--height", type=int, default=772)
    args = parser.parse_args(argv)
    t0 = time.monotonic()
    try:
        if args.kind == "synth":
            path = write_synth(args.n, args.seed, args.out, args.width, args.height)
        else:
            from services.simulator.cli import dataset

            path = dataset(args.scenario, args.n, args.seed, args.out, args.width, args.height)
    except ValueError as exc:
        print(f"ltodo data: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.n} {args.kind} samples to {path} in {time.monotonic() - t0:.1f} s")
    return 0


def _train_images(synth: int, sim: int, seed: int, cache: Path, width: int, height: int):
    from ltodo.perception.synth import SynthParams, render
    from ltodo.perception.train import TrainImage

    images = []
    for k in range(synth):
        s = render(seed * 100_000 + k, SynthParams(width=width, height=height), with_crossings=False)
        images.append(TrainImage(s.rgb, [c.pixels for c in s.cables], "synth"))
    if sim > 0:
        from services.simulator.frame_cache import cached_frames

        for tier in SIM_TRAIN_TIERS:
            d = cached_frames(cache, tier, seed, sim, width, height)
            for rgb, truth in read_dataset(d):
                images.append(TrainImage(rgb, [np.asarray(c["pixels"]) for c in truth["cables"]], tier))
    return images


def train_main(argv: list[str] | None = None) -> int:
    """``ltodo train tracer --out DIR --seed S [--steps N --batch B --synth N --sim N]``."""
    from dataclasses import replace

    from ltodo.perception.learned import TracerConfig

    parser = argparse.ArgumentParser(prog="ltodo train", description="train the learned tracer")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("tracer", help="train models/tracer/tracer.pt")
    p.add_argument("--out", default="models/tracer")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--batch", type=int, default=48)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--synth", type=int, default=40, help="procedural images (seeds 100000*seed + k)")
    p.add_argument("--sim", type=int, default=6, help="simulator frames per training tier (seeds seed..)")
    p.add_argument("--cache", default="/tmp/ltodo-tracer-data", help="where simulator frames are kept")
    p.add_argument(
        "--threads", type=int, default=1, help="torch threads (more than one is slower for these small crops)"
    )
    p.add_argument("--base", type=int, default=TracerConfig().base, help="channels of the first U-Net level")
    _endpoint_parser(sub)
    from services.perception import classifier_cli

    classifier_cli.add_parser(sub)
    args = parser.parse_args(argv)
    if args.command == "endpoints":
        return _train_endpoints(args, argv)
    if args.command == "classifier":
        return classifier_cli.main(args, argv)
    from ltodo.perception.synth import SynthParams, render
    from ltodo.perception.train import TrainImage, TrainSettings, train, write_model_card

    t0 = time.monotonic()
    images = _train_images(args.synth, args.sim, args.seed, Path(args.cache), 1032, 772)
    val = []
    for k in range(6):
        s = render(10_000_000 + k, SynthParams(), with_crossings=False)
        val.append(TrainImage(s.rgb, [c.pixels for c in s.cables], "synth-val"))
    data_s = time.monotonic() - t0
    st = TrainSettings(
        steps=args.steps,
        batch=args.batch,
        lr=args.lr,
        seed=args.seed,
        threads=args.threads,
        config=replace(TracerConfig(), base=args.base),
    )
    metrics = train(images, args.out, st, val_images=val)
    metrics["data_seconds"] = round(data_s, 1)
    metrics["command"] = "ltodo train " + " ".join(argv or sys.argv[1:])
    metrics["sources"] = {
        src: sum(1 for im in images if im.source == src) for src in {im.source for im in images}
    }
    (Path(args.out) / "metrics.json").write_text(json.dumps(metrics, indent=1))
    write_model_card(Path(args.out), metrics)
    print(json.dumps(metrics["validation"]))
    return 0


def _endpoint_parser(sub) -> None:
    p = sub.add_parser("endpoints", help="train models/endpoints/endpoints.pt")
    p.add_argument("--out", default="models/endpoints")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--synth", type=int, default=120, help="procedural images (seeds 100000*seed + k)")
    p.add_argument("--sim", type=int, default=24, help="simulator frames per training tier (seeds seed..)")
    p.add_argument("--cache", default="/tmp/ltodo-tracer-data", help="where simulator frames are kept")
    p.add_argument("--threads", type=int, default=1, help="torch threads (a second one is slower when busy)")
    p.add_argument("--base", type=int, default=16, help="channels at 1/4 scale")


def _train_endpoints(args: argparse.Namespace, argv: list[str] | None) -> int:
    """``ltodo train endpoints``: the learned endpoint detector (``ltodo.perception.endpoint_train``)."""
    from ltodo.perception import endpoint_model as em
    from ltodo.perception import endpoint_train as et

    t0 = time.monotonic()
    images = [em.synth_image(args.seed * 100_000 + k) for k in range(args.synth)]
    if args.sim > 0:
        from services.simulator.frame_cache import cached_frames

        for tier in SIM_TRAIN_TIERS:
            d = cached_frames(args.cache, tier, args.seed, args.sim)
            images += [em.from_truth(rgb, truth, tier) for rgb, truth in read_dataset(d)]
    val = [em.synth_image(10_000_000 + k) for k in range(12)]
    data_s = time.monotonic() - t0
    st = et.EndpointTrainSettings(
        steps=args.steps,
        batch=args.batch,
        lr=args.lr,
        seed=args.seed,
        threads=args.threads,
        config=em.EndpointConfig(base=args.base),
    )
    metrics = et.train(images, args.out, st, val_images=val)
    metrics["data_seconds"] = round(data_s, 1)
    metrics["command"] = "ltodo train " + " ".join(argv or sys.argv[1:])
    (Path(args.out) / "metrics.json").write_text(json.dumps(metrics, indent=1))
    et.write_model_card(Path(args.out), metrics)
    print(json.dumps(metrics["validation"]))
    return 0


def overlay(rgb: np.ndarray, paths: list[np.ndarray], endpoints: np.ndarray | None = None) -> np.ndarray:
    """A copy of ``rgb`` with each path coloured from start to end and the endpoints boxed
    (``ltodo.viz.overlay``)."""
    from ltodo.viz.overlay import Scene, draw

    return draw(rgb, Scene(traces=list(paths), endpoints=endpoints))


# The smallest image side the tracers take (``ltodo.perception.mask.check_rgb``), and the smallest
# in which endpoints can be detected (the endpoint detector works on a 1/4-size image that must itself
# pass that check). tests/perception/test_cli.py pins both against trace_image.
MIN_SIDE = 16
MIN_SIDE_ENDPOINTS = 64


def _check_size(name: str, rgb: np.ndarray, starts_given: bool) -> None:
    """ValueError naming the file when the image is too small for what was asked."""
    h, w = rgb.shape[:2]
    if min(h, w) < MIN_SIDE:
        raise ValueError(f"{name}: {w} x {h} pixels is too small to trace (at least {MIN_SIDE} x {MIN_SIDE})")
    if not starts_given and min(h, w) < MIN_SIDE_ENDPOINTS:
        raise ValueError(
            f"{name}: {w} x {h} pixels is too small to detect endpoints in (at least "
            f"{MIN_SIDE_ENDPOINTS} x {MIN_SIDE_ENDPOINTS}); give --start X,Y"
        )


def _start_pixel(text: str) -> tuple[float, float]:
    """``"X,Y"`` as a pixel; ValueError naming the option otherwise."""
    x, sep, y = text.partition(",")
    try:
        if not sep:
            raise ValueError
        return float(x), float(y)
    except ValueError:
        raise ValueError(f"--start {text!r}: expected X,Y in pixels (e.g. 120,340)") from None


def main(argv: list[str] | None = None) -> int:
    """``ltodo trace IMAGE [--start X,Y ...] [--tracer analytic|learned] [--json] [--overlay OUT]``."""
    from ltodo.perception.pipeline import TRACERS, StartOffCable, trace_image

    parser = argparse.ArgumentParser(
        prog="ltodo trace",
        description="trace the cables of an image (any format OpenCV reads: PNG, JPEG, BMP, TIFF, WebP...)",
    )
    parser.add_argument("image")
    parser.add_argument(
        "--start",
        action="append",
        default=[],
        help="start pixel X,Y (repeatable); default: detected endpoints",
    )
    parser.add_argument("--tracer", choices=TRACERS, default="learned")
    parser.add_argument(
        "--weights", default=None, help="learned tracer weights (default models/tracer/tracer.pt)"
    )
    parser.add_argument("--max-steps", type=int, default=None)
    parser.add_argument("--json", action="store_true", help="print the traces as JSON")
    parser.add_argument(
        "--overlay", default=None, help="write the image with the traces drawn to this file (.png or .jpg)"
    )
    args = parser.parse_args(argv)
    try:
        rgb = image_io.read_rgb(args.image)
        if args.overlay:
            image_io.write_format(args.overlay)  # an unusable --overlay name fails before tracing
        starts = [_start_pixel(s) for s in args.start]
        _check_size(args.image, rgb, bool(starts))
        t0 = time.monotonic()
        out = trace_image(
            rgb, starts or None, tracer=args.tracer, max_steps=args.max_steps, weights=args.weights
        )
        dt = time.monotonic() - t0
    except (OSError, ValueError, StartOffCable) as exc:
        print(f"ltodo trace: {exc}", file=sys.stderr)
        return 2
    if args.json:
        doc = {
            "image": args.image,
            "tracer": args.tracer,
            "seconds": round(dt, 3),
            "endpoints": np.round(out.endpoints, 1).tolist(),
            "traces": [
                {
                    "termination": t.termination.name,
                    "length_px": round(t.length, 1),
                    "points": np.round(t.path, 2).tolist(),
                    "confidence": np.round(t.confidence, 3).tolist(),
                }
                for t in out.traces
            ],
        }
        print(json.dumps(doc))
    else:
        print(
            f"{len(out.traces)} trace(s) in {dt:.2f} s with the {args.tracer} tracer; "
            f"{len(out.endpoints)} endpoint(s) detected"
        )
        for i, t in enumerate(out.traces):
            a, b = t.path[0], t.path[-1]
            print(
                f"  {i}: ({a[0]:.0f}, {a[1]:.0f}) -> ({b[0]:.0f}, {b[1]:.0f}), {len(t.path)} points, "
                f"{t.length:.0f} px, {t.termination.name}, min confidence {t.confidence.min():.2f}"
            )
    if args.overlay:
        try:
            image_io.write(args.overlay, overlay(rgb, [t.path for t in out.traces], out.endpoints))
        except (OSError, ValueError) as exc:
            print(f"ltodo trace: --overlay {args.overlay}: {exc}", file=sys.stderr)
            return 2
    return 0
