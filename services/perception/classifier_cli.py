"""``ltodo train classifier``: the over/under classifier from simulator frames and procedural renders.

The library (:mod:`ltodo.topology.train_classifier`) is pure; this reads the simulator frames (made
when absent, in the same cache as the tracer's training frames), splits them into training and
validation frames, renders the procedural scenes and writes ``OUT/classifier.pt``,
``OUT/metrics.json`` and ``OUT/MODEL_CARD.md``. Simulator seeds 1000 and up (the benchmarks'
held-out frames) are never read.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

VAL_EVERY = 6  # simulator frame k is a validation frame when k % VAL_EVERY == VAL_EVERY - 1
SYNTH_VAL_SEED = 20_000_000


def add_parser(sub) -> None:
    """The ``classifier`` subcommand of ``ltodo train``."""
    p = sub.add_parser("classifier", help="train models/classifier/classifier.pt (over/under)")
    p.add_argument("--out", default="models/classifier")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--width", type=int, default=16, help="channels of the first conv block")
    p.add_argument("--sim", type=int, default=24, help="simulator frames per training tier (seeds seed..)")
    p.add_argument("--sim-repeats", type=int, default=8, help="jittered paths per simulator frame")
    p.add_argument("--synth", type=int, default=120, help="procedural renders (seeds 100000*seed + k)")
    p.add_argument("--synth-repeats", type=int, default=2, help="jittered paths per render")
    p.add_argument("--cache", default="/tmp/ltodo-tracer-data", help="where simulator frames are kept")
    p.add_argument("--threads", type=int, default=1, help="torch threads (a second one is slower when busy)")


def scenes(args: argparse.Namespace) -> tuple[list, list]:
    """Training and validation scenes (simulator frames split by index, procedural renders)."""
    from ltodo.perception.synth import render
    from ltodo.topology.train_classifier import scene_from_synth, scene_from_truth
    from services.perception.cli import SIM_TRAIN_TIERS, read_dataset

    train, val = [], []
    if args.sim > 0:
        from services.simulator.frame_cache import cached_frames

        for tier in SIM_TRAIN_TIERS:
            d = cached_frames(args.cache, tier, args.seed, args.sim)
            for k, (rgb, truth) in enumerate(read_dataset(d)):
                sc = scene_from_truth(rgb, truth, "sim")
                (val if k % VAL_EVERY == VAL_EVERY - 1 else train).append(sc)
    for k in range(args.synth):
        train.append(scene_from_synth(render(args.seed * 100_000 + k)))
    for k in range(max(args.synth // 8, 1) if args.synth else 0):
        val.append(scene_from_synth(render(SYNTH_VAL_SEED + k), source="synth"))
    return train, val


def main(args: argparse.Namespace, argv: list[str] | None) -> int:
    """Build the crops, train, fit the temperature, write the weights and the model card."""
    from ltodo.topology.classifier import CropParameters
    from ltodo.topology.train_classifier import ClassifierTrainSettings, build_crops, train, write_model_card
    from ltodo.torch_import import torch

    torch.set_num_threads(args.threads)
    t0 = time.monotonic()
    train_scenes, val_scenes = scenes(args)
    crop = CropParameters()
    sim_tr = [s for s in train_scenes if s.source == "sim"]
    syn_tr = [s for s in train_scenes if s.source != "sim"]
    parts = [
        build_crops(sim_tr, args.sim_repeats, args.seed, crop, progress=True),
        build_crops(syn_tr, args.synth_repeats, args.seed + 1, crop, progress=True),
    ]
    train_set = _concat(parts)
    val_set = build_crops(val_scenes, 4, args.seed + 2, crop, progress=True)
    data_s = time.monotonic() - t0
    st = ClassifierTrainSettings(
        steps=args.steps,
        batch=args.batch,
        lr=args.lr,
        seed=args.seed,
        threads=args.threads,
        width=args.width,
        crop=crop,
    )
    metrics = train(train_set, val_set, args.out, st)
    metrics["data_seconds"] = round(data_s, 1)
    metrics["command"] = "ltodo train " + " ".join(argv or sys.argv[1:])
    metrics["data"] = (
        f"simulator tiers seeds {args.seed}..{args.seed + args.sim - 1} ({len(sim_tr)} training frames, "
        f"every {VAL_EVERY}th frame to validation), {args.sim_repeats} jittered paths each; "
        f"{len(syn_tr)} procedural renders x {args.synth_repeats}; validation: "
        f"{sum(s.source == 'sim' for s in val_scenes)} simulator frames and "
        f"{sum(s.source != 'sim' for s in val_scenes)} renders (seeds {SYNTH_VAL_SEED}..), 4 paths each"
    )
    (Path(args.out) / "metrics.json").write_text(json.dumps(metrics, indent=1))
    write_model_card(args.out, metrics)
    v = metrics["validation"]
    print(
        json.dumps(
            {
                k: v[k]
                for k in (
                    "visits",
                    "crossings",
                    "visit_accuracy",
                    "crossing_accuracy",
                    "ece_before",
                    "ece_after",
                )
            }
            | {"temperature": metrics["temperature"]}
        )
    )
    return 0


def _concat(parts):
    import numpy as np

    from ltodo.topology.train_classifier import CropSet

    return CropSet(
        np.concatenate([p.x for p in parts]),
        np.concatenate([p.y for p in parts]),
        np.concatenate([p.key for p in parts]),
        np.concatenate([p.source for p in parts]),
    )
