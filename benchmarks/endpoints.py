"""Endpoint-detection benchmark: analytic vs learned detector on held-out simulator tiers.

``ltodo bench endpoints [--n 20] [--seed 1000] [--cache DIR] [--no-write]``. For every sample of
each tier (scenario seeds ``seed .. seed + n - 1``; training used seeds below 1000 and never the
``unseen`` tier) both detectors see the full 1032 x 772 RGB image.

- **Free ends** are where a trace can start: every cable's ``endpoint_b``, and its ``endpoint_a``
  unless the cable has an ``adapter_pixel`` (the end then sits in a plug).
- **Recall**: share of free ends with a detection within ``TOL`` = 20 px.
- **False detections**: detections farther than ``TOL`` from every true end, plugged end and
  adapter pixel (a detection on a plug is not a free end, but it is not noise on the table either).
- **Time per image**: the analytic detector with its cable mask, the learned one with its features;
  one torch thread.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from benchmarks import held_out
from benchmarks.held_out import TIERS

TOL = 20.0


def truth_ends(truth: dict) -> tuple[np.ndarray, np.ndarray]:
    """(free ends (K, 2), every end, plugged end and adapter pixel (M, 2)) of a ``truth.json``."""
    free, other = [], []
    for c in truth["cables"]:
        free.append(c["endpoint_b"])
        if c.get("adapter_pixel") is not None:
            other += [c["endpoint_a"], c["adapter_pixel"]]
        else:
            free.append(c["endpoint_a"])
    free_a = np.asarray(free, dtype=np.float64).reshape(-1, 2)
    return free_a, np.concatenate([free_a, np.asarray(other, dtype=np.float64).reshape(-1, 2)])


def run(
    n: int = 20,
    seed: int = 1000,
    cache: str | Path = "/tmp/ltodo-bench-tracing",
    tiers=TIERS,
    weights: str | None = None,
) -> dict:
    """Both detectors on ``n`` samples per tier; return the figures."""
    from ltodo.perception.endpoint_model import EndpointDetector, match
    from ltodo.perception.endpoints import detect_endpoints
    from ltodo.perception.mask import cable_mask
    from ltodo.perception.pipeline import DEFAULT_ENDPOINT_WEIGHTS
    from ltodo.torch_import import torch
    from services.perception.cli import read_dataset
    from services.simulator.frame_cache import cached_frames

    torch.set_num_threads(1)
    learned = EndpointDetector.load(weights or DEFAULT_ENDPOINT_WEIGHTS)
    detectors = {
        "analytic": lambda rgb: detect_endpoints(cable_mask(rgb)),
        "learned": lambda rgb: learned.detect(rgb)[0],
    }
    cache = Path(cache)
    out: dict = {"tiers": {}, "n": n, "seed": seed, "tol_px": TOL}
    from ltodo.progress import progress

    for tier in progress(tiers, "endpoints: tiers"):
        d = cached_frames(cache, tier, seed, n)
        data = read_dataset(d)
        learned.detect(data[0][0])  # warm-up: first torch call allocates
        row: dict = {name: {"hits": 0, "false": 0, "seconds": []} for name in detectors}
        free_total = 0
        for rgb, truth in data:
            free, every = truth_ends(truth)
            free_total += len(free)
            for name, det in detectors.items():
                t0 = time.perf_counter()
                pts = det(rgb)
                row[name]["seconds"].append(time.perf_counter() - t0)
                row[name]["hits"] += match(pts, free, TOL)[0]
                row[name]["false"] += match(pts, every, TOL)[1]
        out["tiers"][tier] = {
            "images": len(data),
            "free_ends": free_total,
            **{
                name: {
                    "hits": r["hits"],
                    "recall": r["hits"] / max(free_total, 1),
                    "false": r["false"],
                    "mean_ms": 1000 * float(np.mean(r["seconds"])),
                }
                for name, r in row.items()
            },
        }
    tot = sum(v["free_ends"] for v in out["tiers"].values())
    out["all"] = {
        "free_ends": tot,
        **{
            name: {
                "hits": sum(v[name]["hits"] for v in out["tiers"].values()),
                "false": sum(v[name]["false"] for v in out["tiers"].values()),
                "mean_ms": float(np.mean([v[name]["mean_ms"] for v in out["tiers"].values()])),
            }
            for name in detectors
        },
    }
    for name in detectors:
        out["all"][name]["recall"] = out["all"][name]["hits"] / max(tot, 1)
    out["learned_parameters"] = sum(p.numel() for p in learned.model.parameters())
    out["learned_file_kib"] = Path(weights or DEFAULT_ENDPOINT_WEIGHTS).stat().st_size / 1024
    return out


def report(r: dict) -> str:
    """The BENCHMARKS.md section."""
    lines = [
        "### Endpoint detection (analytic vs learned)",
        "",
        f"Held-out simulator seeds {r['seed']}..{r['seed'] + r['n'] - 1} per tier, 1032 x 772. "
        f"Recall: free ends (not in a plug) with a detection within {r['tol_px']:.0f} px. "
        f"False: detections farther than {r['tol_px']:.0f} px from every end, plug or adapter. "
        "Time per image includes the cable mask (analytic) or the image features (learned), 1 torch thread. "
        "Target: learned recall >= 97 % on every tier with few false detections.",
        "",
        "| tier | images | free ends | analytic recall | learned recall | analytic false | learned false "
        "| analytic ms/image | learned ms/image |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    rows = list(r["tiers"].items()) + [("**all**", {"images": "", **r["all"]})]
    for tier, v in rows:
        a, lr = v["analytic"], v["learned"]
        lines.append(
            f"| {tier} | {v['images']} | {v['free_ends']} | {a['hits']}/{v['free_ends']} "
            f"({100 * a['recall']:.1f} %) | {lr['hits']}/{v['free_ends']} ({100 * lr['recall']:.1f} %) | "
            f"{a['false']} | {lr['false']} | {a['mean_ms']:.0f} | {lr['mean_ms']:.0f} |"
        )
    lines += [
        "",
        f"Learned detector: {r['learned_parameters']} parameters, {r['learned_file_kib']:.0f} KiB "
        "(`models/endpoints/endpoints.pt`, `ltodo train endpoints`).",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``ltodo bench endpoints``: measure, print, write the BENCHMARKS.md section."""
    parser = held_out.parser("endpoints", __doc__)
    parser.add_argument("--weights", default=None)
    args = parser.parse_args(argv)
    r = run(args.n, args.seed, args.cache, tuple(args.tiers.split(",")), args.weights)
    text = report(r)
    return held_out.emit("endpoints", text, r, args.no_write)


if __name__ == "__main__":
    raise SystemExit(main())
