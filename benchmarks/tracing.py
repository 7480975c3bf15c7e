"""Tracing benchmark: analytic vs learned tracer on held-out simulator tiers.

``ltodo bench tracing [--n 20] [--seed 1000] [--cache DIR] [--no-write]``. For every sample of each
tier (scenario seeds ``seed .. seed + n - 1``; training used seeds below 1000 and never the
``unseen`` tier), every cable is traced from its free end (``endpoint_b``) with the true endpoints
of the image given to the tracer, as the untangling loop does.

A trace **succeeds** when
- it ends within ``END_TOL`` = 25 px of the cable's own other end (``endpoint_a``, or its
  adapter/plug pixel in multi-cable tiers), and
- every trace point lies within ``PATH_TOL`` = 12 px of the true centreline (about one cable width;
  the centreline is extended by ``END_TOL`` beyond both end capsules, where the cable's tip is, and
  the plug between ``endpoint_a`` and the adapter counts as centreline), and
- no part of the true centreline is skipped: every true point is within ``COVER_TOL`` = 20 px of
  the trace.
The mean path error is the mean distance of trace points to the true centreline. In multi-cable
tiers it also says which cable's end the trace reached (``wrong end`` = another cable's).
Time per trace includes the cable mask (and, for the learned tracer, the image features). The
reference-sized network (U-Net, ResNet-34 encoder, 96 x 96 input; untrained, plain torch) is timed
for the same number of steps as the learned traces took, one forward per step.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from benchmarks import held_out
from benchmarks.held_out import TIERS

END_TOL = 25.0
PATH_TOL = 12.0
COVER_TOL = 20.0
START_TOL = 20.0  # unattended: a detected end this close to the free end starts the trace


def _dist_to_polyline(pts: np.ndarray, line: np.ndarray) -> np.ndarray:
    from ltodo.perception.trace import resample

    dense = resample(line, 1.0)
    out = np.empty(len(pts))
    for i in range(0, len(pts), 256):
        chunk = pts[i : i + 256]
        out[i : i + 256] = np.sqrt(((chunk[:, None] - dense[None]) ** 2).sum(-1)).min(1)
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    return v / (np.linalg.norm(v) + 1e-12)


def score(path: np.ndarray, cable: dict, cables: list[dict]) -> dict:
    """Success, errors and the reached end of one trace of ``cable`` (a truth.json cable)."""
    from ltodo.perception.trace import resample

    truth = np.asarray(cable["pixels"], dtype=np.float64)
    goal = [np.asarray(cable["endpoint_a"])]
    # The centreline ends at the last capsule centre; the cable's tip lies a radius or so beyond:
    # extend both ends by END_TOL along their tangent (and through the plug, if any).
    head = truth[0] + _unit(truth[0] - truth[1]) * END_TOL
    tail = truth[-1] + _unit(truth[-1] - truth[-2]) * END_TOL
    line = np.concatenate([head[None], truth, tail[None]])
    if cable.get("adapter_pixel") is not None:
        ap = np.asarray(cable["adapter_pixel"], dtype=np.float64)
        goal.append(ap)
        line = np.concatenate([(ap + _unit(ap - truth[0]) * END_TOL)[None], ap[None], line])
    dense_path = resample(path, 2.0)
    dev = _dist_to_polyline(dense_path, line)
    cover = _dist_to_polyline(resample(truth, 4.0), path if len(path) > 1 else np.repeat(path, 2, 0))
    end = path[-1]
    end_ok = min(np.linalg.norm(end - g) for g in goal) <= END_TOL
    reached = None
    best = END_TOL * 1.5
    for c in cables:
        cand = [np.asarray(c["endpoint_a"]), np.asarray(c["endpoint_b"])]
        if c.get("adapter_pixel") is not None:
            cand.append(np.asarray(c["adapter_pixel"]))
        for g in cand:
            d = float(np.linalg.norm(end - g))
            if d < best:
                best, reached = d, c["index"]
    return {
        "success": bool(end_ok and dev.max() <= PATH_TOL and cover.max() <= COVER_TOL),
        "end_ok": bool(end_ok),
        "mean_error": float(dev.mean()),
        "max_error": float(dev.max()),
        "max_skip": float(cover.max()),
        "reached": reached,
    }


FAILURES = ("wrong cable", "stopped early", "skipped", "off path")


def failure_kind(row: dict) -> str | None:
    """Why a scored trace failed, by the appendix's failure modes: it ran onto another cable and
    ended at that cable's end; it stopped (or retraced, or left the image) before its own end; it
    reached its end but skipped part of the cable (a loop); or it reached its end with a point off
    the cable. None for a success."""
    if row["success"]:
        return None
    if not row["end_ok"]:
        return "wrong cable" if row["wrong_end"] else "stopped early"
    return "skipped" if row["max_skip"] > COVER_TOL else "off path"


def run(
    n: int = 20,
    seed: int = 1000,
    cache: str | Path = "/tmp/ltodo-bench-tracing",
    tiers=TIERS,
    weights: str | None = None,
    ref_steps: int = 10,
    unattended: bool = True,
) -> dict:
    """Trace every cable of ``n`` samples per tier with both tracers; return the figures."""
    from ltodo.perception.analytic import AnalyticTracer
    from ltodo.perception.learned import LearnedTracer, image_features
    from ltodo.perception.mask import cable_mask, colour_distance
    from ltodo.perception.pipeline import DEFAULT_WEIGHTS, find_endpoints
    from ltodo.perception.tracer_net import reference_net
    from ltodo.torch_import import torch
    from services.perception.cli import read_dataset
    from services.simulator.frame_cache import cached_frames

    torch.set_num_threads(1)  # as the learned tracer does while tracing; the reference net too
    # The learned tracer as served (onnxruntime) and as trained (torch): same weights, both timed.
    w = weights or DEFAULT_WEIGHTS
    tracers = {
        "analytic": AnalyticTracer(),
        "learned": LearnedTracer.load(w, runtime="onnx"),
        "learned_torch": LearnedTracer.load(w, runtime="torch"),
    }
    cache = Path(cache)
    out: dict = {"tiers": {}, "n": n, "seed": seed}
    learned_steps, learned_time, torch_time = [], [], []
    from ltodo.progress import progress

    for tier in progress(tiers, "tracing: tiers"):
        d = cached_frames(cache, tier, seed, n)
        rows = {k: [] for k in tracers}
        alone: list[bool] = []
        for rgb, truth in read_dataset(d):
            ends = np.array(
                [c[e] for c in truth["cables"] for e in ("endpoint_a", "endpoint_b")], dtype=float
            )
            for cable in truth["cables"]:
                for name, tracer in tracers.items():
                    t0 = time.perf_counter()
                    dist = colour_distance(rgb)
                    mask = cable_mask(rgb, dist=dist)
                    kw = {"feats": image_features(rgb, dist)} if name.startswith("learned") else {}
                    res = tracer.trace(rgb, cable["endpoint_b"], endpoints=ends, mask=mask, **kw)
                    dt = time.perf_counter() - t0
                    row = score(res.path, cable, truth["cables"])
                    row.update(
                        seconds=dt,
                        steps=len(res.path) - 1,
                        termination=res.termination.name,
                        wrong_end=row["reached"] is not None and row["reached"] != cable["index"],
                    )
                    rows[name].append(row)
                    if name == "learned":
                        learned_steps.append(len(res.path) - 1)
                        learned_time.append(dt)
                    if name == "learned_torch":
                        torch_time.append(dt)
            # Unattended: start from the learned detector's end nearest the free end (within
            # START_TOL), stop at the detector's ends; no truth goes into the tracer. Detector and
            # tracer both on onnxruntime: the path a serving image without torch runs.
            if unattended:
                dist = colour_distance(rgb)
                mask = cable_mask(rgb, dist=dist)
                free, found = find_endpoints(rgb, mask, "learned", runtime="onnx")
                for cable in truth["cables"]:
                    d = np.linalg.norm(free - np.asarray(cable["endpoint_b"]), axis=1) if len(free) else []
                    if len(d) == 0 or d.min() > START_TOL:
                        alone.append(False)
                        continue
                    res = tracers["learned"].trace(
                        rgb,
                        free[int(np.argmin(d))],
                        endpoints=found,
                        mask=mask,
                        feats=image_features(rgb, dist),
                    )
                    alone.append(score(res.path, cable, truth["cables"])["success"])
        out["tiers"][tier] = {
            name: {
                "traces": len(r),
                "success": sum(x["success"] for x in r),
                "success_rate": sum(x["success"] for x in r) / max(len(r), 1),
                "end_ok": sum(x["end_ok"] for x in r),
                "wrong_end": sum(x["wrong_end"] for x in r),
                "mean_error_px": float(np.mean([x["mean_error"] for x in r])),
                "mean_seconds": float(np.mean([x["seconds"] for x in r])),
                "failures": {f: sum(failure_kind(x) == f for x in r) for f in FAILURES},
                "terminations": {
                    t: sum(x["termination"] == t for x in r) for t in {x["termination"] for x in r}
                },
            }
            for name, r in rows.items()
        }
        if unattended:
            out["tiers"][tier]["learned"]["unattended_success"] = int(sum(alone))
    # Reference-sized network, same number of steps as the learned traces (mean).
    ref = reference_net()
    x = torch.randn(1, 3, 96, 96)
    with torch.inference_mode():
        ref(x)
        t0 = time.perf_counter()
        for _ in range(ref_steps):
            ref(x)
        per_fwd = (time.perf_counter() - t0) / ref_steps
    tiny = tracers["learned_torch"].model
    xs = torch.randn(1, 3, tracers["learned"].cfg.crop_px, tracers["learned"].cfg.crop_px)
    with torch.inference_mode():
        tiny(xs)
        t0 = time.perf_counter()
        for _ in range(200):
            tiny(xs)
        tiny_fwd = (time.perf_counter() - t0) / 200
    onnx_net = tracers["learned"].onnx
    onnx_net(xs.numpy())
    t0 = time.perf_counter()
    for _ in range(200):
        onnx_net(xs.numpy())
    onnx_fwd = (time.perf_counter() - t0) / 200
    steps = float(np.mean(learned_steps)) if learned_steps else 0.0
    out["timing"] = {
        "learned_mean_steps": steps,
        "learned_mean_trace_s": float(np.mean(learned_time)) if learned_time else 0.0,
        "learned_median_trace_s": float(np.median(learned_time)) if learned_time else 0.0,
        "torch_mean_trace_s": float(np.mean(torch_time)) if torch_time else 0.0,
        "torch_median_trace_s": float(np.median(torch_time)) if torch_time else 0.0,
        "onnx_forward_ms": onnx_fwd * 1000,
        "analytic_mean_trace_s": float(
            np.mean([v["analytic"]["mean_seconds"] for v in out["tiers"].values()])
        ),
        "reference_forward_ms": per_fwd * 1000,
        "tiny_forward_ms": tiny_fwd * 1000,
        "reference_trace_s": per_fwd * steps,
        "ratio_full_trace": (per_fwd * steps) / max(float(np.mean(learned_time)), 1e-9)
        if learned_time
        else 0.0,
        "ratio_network": per_fwd / tiny_fwd,
        "tiny_parameters": sum(p.numel() for p in tiny.parameters()),
        "reference_parameters": sum(p.numel() for p in ref.parameters()),
    }
    return out


def _unattended(row: dict) -> str:
    if "unattended_success" not in row:
        return "-"
    n = row["unattended_success"]
    return f"{n}/{row['traces']} ({100 * n / max(row['traces'], 1):.0f} %)"


def report(r: dict) -> str:
    """The BENCHMARKS.md section."""
    lines = [
        "### Cable tracing (analytic vs learned)",
        "",
        f"Held-out simulator seeds {r['seed']}..{r['seed'] + r['n'] - 1} per tier, 1032 x 772, "
        "every cable traced from its free end (the true end, with every true end given as a place to "
        "stop; *unattended*: from the learned endpoint detector's end nearest it, within "
        f"{START_TOL:.0f} px, stopping at detected ends only). "
        f"Success: ends within {END_TOL:.0f} px of its own other end (or plug), "
        f"every point within {PATH_TOL:.0f} px of the true centreline, "
        f"nothing skipped (every true point within {COVER_TOL:.0f} px of the trace). "
        "Targets: >= 95 % on unseen and each multi tier; <= 0.3 s per trace (issue 16: <= 0.1 s); "
        ">= 10x faster than a reference-sized network. The learned tracer runs on onnxruntime "
        "(`models/tracer/tracer.onnx`, what a serving image without torch runs; unattended: the "
        "endpoint detector too); the torch column runs the same weights in torch (the services' "
        "default runtime).",
        "",
        "| tier | traces | analytic success | learned success | learned success (torch) "
        "| learned unattended | analytic wrong end "
        "| learned wrong end | analytic mean error (px) | learned mean error (px) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for tier, v in r["tiers"].items():
        a, lr, lt = v["analytic"], v["learned"], v["learned_torch"]
        lines.append(
            f"| {tier} | {a['traces']} | {a['success']}/{a['traces']} ({100 * a['success_rate']:.0f} %) | "
            f"{lr['success']}/{lr['traces']} ({100 * lr['success_rate']:.0f} %) | "
            f"{lt['success']}/{lt['traces']} ({100 * lt['success_rate']:.0f} %) | "
            f"{_unattended(lr)} | "
            f"{a['wrong_end']} | {lr['wrong_end']} | "
            f"{a['mean_error_px']:.1f} | {lr['mean_error_px']:.1f} |"
        )
    lines += [
        "",
        "Failures by kind (analytic / learned on onnxruntime): "
        + "; ".join(f"**{f}**" for f in FAILURES)
        + " (see `failure_kind`).",
        "",
        "| tier | " + " | ".join(FAILURES) + " |",
        "|---|" + "---|" * len(FAILURES),
    ]
    for tier, v in r["tiers"].items():
        a, lr = v["analytic"]["failures"], v["learned"]["failures"]
        lines.append(f"| {tier} | " + " | ".join(f"{a[f]} / {lr[f]}" for f in FAILURES) + " |")
    t = r["timing"]
    lines += [
        "",
        "| timing | measured |",
        "|---|---|",
        f"| analytic, full trace incl. mask | {t['analytic_mean_trace_s'] * 1000:.0f} ms (mean) |",
        "| learned (onnxruntime), full trace incl. mask and features | "
        f"{t['learned_mean_trace_s'] * 1000:.0f} ms (mean; median "
        f"{t['learned_median_trace_s'] * 1000:.0f} ms; {t['learned_mean_steps']:.0f} steps) |",
        f"| learned (torch), full trace incl. mask and features | {t['torch_mean_trace_s'] * 1000:.0f} ms "
        f"(mean; median {t['torch_median_trace_s'] * 1000:.0f} ms) |",
        f"| learned network forward, onnxruntime (32 x 32) | {t['onnx_forward_ms']:.2f} ms |",
        f"| learned network forward, torch (32 x 32, {t['tiny_parameters']} parameters) | "
        f"{t['tiny_forward_ms']:.2f} ms |",
        f"| reference-sized U-Net/ResNet-34 forward (96 x 96, {t['reference_parameters']} parameters) | "
        f"{t['reference_forward_ms']:.1f} ms |",
        f"| reference net for the same steps vs our full trace | {t['reference_trace_s'] * 1000:.0f} ms, "
        f"{t['ratio_full_trace']:.1f}x (network alone {t['ratio_network']:.0f}x) |",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``ltodo bench tracing``: measure, print, write the BENCHMARKS.md section."""
    parser = held_out.parser("tracing", __doc__)
    parser.add_argument("--weights", default=None)
    args = parser.parse_args(argv)
    r = run(args.n, args.seed, args.cache, tuple(args.tiers.split(",")), args.weights)
    text = report(r)
    return held_out.emit("tracing", text, r, args.no_write)


if __name__ == "__main__":
    raise SystemExit(main())
