"""Crossing over/under benchmark: the shipped classifier on held-out simulator frames.

``ltodo bench crossings [--n 20] [--seed 1000] [--cache DIR] [--paths truth,jittered,learned]
[--weights FILE] [--no-write]``. Frames are the tracing benchmark's (scenario seeds
``seed .. seed + n - 1``, never used in training; the ``unseen`` tier's colours and radii were never
trained on either). For each frame the cables' paths are

- ``truth``: the true centrelines (``pixels`` of truth.json, one point per capsule, about 23 px
  apart);
- ``jittered``: the true centrelines moved sideways by a smooth offset of a few pixels and sampled
  every 4-20 px (:func:`ltodo.topology.train_classifier.jitter_path`, seeded per frame), as a
  tracer's paths are;
- ``learned``: every cable traced by the learned tracer from its free end (``endpoint_b``) with the
  true endpoints given, as the tracing benchmark does.

Crossings are found on those paths (:func:`ltodo.topology.trace_crossings.crossings_from_traces`)
and matched to the true ones: on centreline-based paths by position and strand (both visits within
12 px along the true strands); on traced paths by position (12 px) and direction (the visit whose
heading runs along the true over strand is the over visit). **Visit accuracy**: the classifier's
``p >= 0.5`` (temperature does not change it); **crossing accuracy**: after the two-visit
posterior of :func:`ltodo.topology.correction.correct_crossings`; **ECE**: 10 bins of the top-label
confidence, with the raw ``sigmoid(logit)`` and with the shipped temperature; **time**: the
classifier's ``p_over`` (crops and network) per crossing. ``matched`` counts true crossings found
and matched; ``spurious`` found crossings with no true one.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from benchmarks import held_out
from benchmarks.held_out import TIERS

MATCH_TOL = 12.0
PATHS = ("truth", "jittered", "learned")


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / (np.linalg.norm(v) + 1e-12)


def _strand_direction(line: np.ndarray, param: float) -> np.ndarray:
    k = min(max(int(math.floor(param)), 0), len(line) - 2)
    return _unit(line[k + 1] - line[k])


def label_by_direction(scene, visits, tol: float = MATCH_TOL):
    """Matched visits of traced paths: ``[(trace, k, label, key)]`` and the count of found
    crossings with no true one. Each found crossing takes the nearest unused true crossing within
    ``tol`` px; the visit whose heading is closer to the true over strand's direction is over."""
    by_id: dict[int, list[tuple[int, int]]] = {}
    for ti, row in enumerate(visits):
        for k, v in enumerate(row):
            by_id.setdefault(v.id, []).append((ti, k))
    used: set[int] = set()
    out, spurious = [], 0
    for cid, pair in sorted(by_id.items()):
        if len(pair) != 2:
            continue
        (ta, ka), (tb, kb) = pair
        va, vb = visits[ta][ka], visits[tb][kb]
        best, arg = tol, None
        for j, tc in enumerate(scene.crossings):
            d = math.dist(va.xy, tc.pixel)
            if j not in used and d <= best:
                best, arg = d, j
        if arg is None:
            spurious += 1
            continue
        used.add(arg)
        tc = scene.crossings[arg]
        do = _strand_direction(scene.cables[tc.over[0]], tc.over[1])
        du = _strand_direction(scene.cables[tc.under[0]], tc.under[1])
        ha, hb = _unit(va.heading), _unit(vb.heading)
        a_over = abs(ha @ do) + abs(hb @ du) >= abs(ha @ du) + abs(hb @ do)
        out += [(ta, ka, int(a_over), cid), (tb, kb, int(not a_over), cid)]
    return out, spurious


def _learned_paths(rgb, truth, tracer) -> list[np.ndarray]:
    from ltodo.perception.learned import image_features
    from ltodo.perception.mask import cable_mask, colour_distance

    ends = np.array([c[e] for c in truth["cables"] for e in ("endpoint_a", "endpoint_b")], dtype=float)
    dist = colour_distance(rgb)
    mask = cable_mask(rgb, dist=dist)
    feats = image_features(rgb, dist)
    paths = []
    for cable in truth["cables"]:
        res = tracer.trace(rgb, cable["endpoint_b"], endpoints=ends, mask=mask, feats=feats)
        path = np.asarray(res.path, dtype=float)
        paths.append(
            path if len(path) >= 2 else np.repeat(np.asarray(cable["endpoint_b"], float)[None], 2, 0)
        )
    return paths


def _frame_rows(scene, traces, params, clf, rgb):
    """Classify every matched visit of one frame: rows of (label, logit, key) and the timing."""
    from ltodo.topology.trace_crossings import crossings_from_traces
    from ltodo.topology.train_classifier import label_visits

    if params is not None:
        labelled = label_visits(scene, traces, params, MATCH_TOL)
        found = crossings_from_traces(list(traces))
        matched_ids = {k for lv in labelled for k in lv.keys}
        spurious = len({v.id for row in found for v in row} - matched_ids)
        groups = [(lv.trace, list(lv.visits), lv.labels.tolist(), list(lv.keys)) for lv in labelled]
    else:
        found = crossings_from_traces(list(traces))
        rows, spurious = label_by_direction(scene, found)
        per: dict[int, list] = {}
        for ti, k, lab, key in rows:
            per.setdefault(ti, []).append((found[ti][k], lab, key))
        groups = [(ti, [r[0] for r in g], [r[1] for r in g], [r[2] for r in g]) for ti, g in per.items()]
    out, seconds = [], 0.0
    for ti, vis, labs, keys in groups:
        t0 = time.perf_counter()
        z = clf.logits(rgb, traces[ti], vis)
        seconds += time.perf_counter() - t0
        out += [(lab, float(zz), key, v) for lab, zz, key, v in zip(labs, z, keys, vis, strict=True)]
    return out, seconds, spurious


def _score(rows: list, temperature: float, n_true: int, spurious: int, seconds: float) -> dict:
    from ltodo.topology.calibration import calibrated, expected_calibration_error, sigmoid
    from ltodo.topology.correction import correct_crossings

    if not rows:
        return {"true": n_true, "matched": 0, "spurious": spurious, "visits": 0}
    y = np.array([r[0] for r in rows])
    z = np.array([r[1] for r in rows])
    raw, cal = sigmoid(z), calibrated(z, temperature)
    # the crossing correction per crossing (keys are unique per frame and path kind)
    right = n = 0
    by_key: dict = {}
    for i, r in enumerate(rows):
        by_key.setdefault(r[2], []).append(i)
    for idx in by_key.values():
        if len(idx) != 2:
            continue
        fixed = correct_crossings([rows[i][3] for i in idx], [cal[i] for i in idx])
        right += int(fixed[0].over == bool(y[idx[0]]))
        n += 1
    return {
        "true": n_true,
        "matched": n,
        "spurious": spurious,
        "visits": len(y),
        "visit_accuracy": float(np.mean((raw >= 0.5) == (y == 1))),
        "crossing_correct": right,
        "crossing_accuracy": right / n if n else math.nan,
        "ece_raw": expected_calibration_error(raw, y, bins=10),
        "ece_calibrated": expected_calibration_error(cal, y, bins=10),
        "ms_per_crossing": 1000 * seconds / max(n, 1),
    }


def run(
    n: int = 20,
    seed: int = 1000,
    cache: str | Path = "/tmp/ltodo-bench-tracing",
    tiers=TIERS,
    paths=PATHS,
    weights: str | None = None,
    tracer_weights: str | None = None,
) -> dict:
    """Classify the crossings of ``n`` held-out frames per tier for each kind of path."""
    from ltodo.topology.classifier import DEFAULT_WEIGHTS, CnnClassifier
    from ltodo.topology.train_classifier import JitterParameters, jitter_path, scene_from_truth
    from ltodo.torch_import import torch
    from services.perception.cli import read_dataset
    from services.simulator.frame_cache import cached_frames

    torch.set_num_threads(1)
    clf = CnnClassifier.load(weights or DEFAULT_WEIGHTS)
    tracer = None
    if "learned" in paths:
        from ltodo.perception.learned import LearnedTracer
        from ltodo.perception.pipeline import DEFAULT_WEIGHTS as TRACER_WEIGHTS

        tracer = LearnedTracer.load(tracer_weights or TRACER_WEIGHTS)
    cache = Path(cache)
    out: dict = {"n": n, "seed": seed, "temperature": clf.temperature, "tiers": {}, "all": {}}
    every: dict = {p: ([], 0, 0, 0.0) for p in paths}
    from ltodo.progress import progress

    for tier in progress(tiers, "crossings: tiers"):
        d = cached_frames(cache, tier, seed, n)
        acc: dict = {p: ([], 0, 0, 0.0) for p in paths}
        for fi, (rgb, truth) in enumerate(read_dataset(d)):
            scene = scene_from_truth(rgb, truth, tier)
            for kind in paths:
                if kind == "truth":
                    traces = [np.asarray(c, dtype=float) for c in scene.cables]
                    params = [np.arange(len(c), dtype=float) for c in scene.cables]
                elif kind == "jittered":
                    rng = np.random.default_rng([seed, fi, TIERS.index(tier) if tier in TIERS else 99])
                    pairs = [jitter_path(c, rng, JitterParameters()) for c in scene.cables]
                    traces, params = [p[0] for p in pairs], [p[1] for p in pairs]
                else:
                    traces, params = _learned_paths(rgb, truth, tracer), None
                rows, secs, spur = _frame_rows(scene, traces, params, clf, rgb)
                rows = [(lab, z, (fi, key), v) for lab, z, key, v in rows]
                r0, t0, s0, sec0 = acc[kind]
                acc[kind] = (r0 + rows, t0 + len(scene.crossings), s0 + spur, sec0 + secs)
        out["tiers"][tier] = {k: _score(*[acc[k][0]], clf.temperature, *acc[k][1:]) for k in paths}
        for k in paths:
            r0, t0, s0, sec0 = every[k]
            rows = [(lab, z, (tier, key), v) for lab, z, key, v in acc[k][0]]
            every[k] = (r0 + rows, t0 + acc[k][1], s0 + acc[k][2], sec0 + acc[k][3])
    out["all"] = {k: _score(every[k][0], clf.temperature, *every[k][1:]) for k in paths}
    return out


def _pct(x) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f} %"


def report(r: dict, paths=PATHS) -> str:
    """The BENCHMARKS.md section."""
    lines = [
        "### Crossing over/under classification",
        "",
        f"Held-out simulator seeds {r['seed']}..{r['seed'] + r['n'] - 1} per tier (never trained on), "
        "shipped weights `models/classifier/classifier.pt` (temperature "
        f"{r['temperature']:.3f}). Paths: **truth** = true centrelines; **jittered** = true centrelines "
        "moved sideways by a few px and sampled every 4-20 px; **learned** = the learned tracer's paths. "
        "Visit accuracy: `p >= 0.5` per visit; crossing accuracy: after the two-visit posterior "
        "(`correct_crossings`); ECE: 10 bins, raw sigmoid / with the temperature; time: crops + network "
        "per crossing. Target >= 97 % per crossing.",
        "",
        "| tier | paths | true crossings | matched | spurious | visit accuracy | crossing accuracy "
        "| ECE raw | ECE calibrated | ms / crossing |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for tier, v in [*r["tiers"].items(), ("**all**", r["all"])]:
        for k in paths:
            s = v[k]
            if not s.get("visits"):
                lines.append(f"| {tier} | {k} | {s['true']} | 0 | {s['spurious']} | - | - | - | - | - |")
                continue
            lines.append(
                f"| {tier} | {k} | {s['true']} | {s['matched']} | {s['spurious']} | "
                f"{_pct(s['visit_accuracy'])} | {s['crossing_correct']}/{s['matched']} "
                f"({_pct(s['crossing_accuracy'])}) | {s['ece_raw']:.3f} | {s['ece_calibrated']:.3f} | "
                f"{s['ms_per_crossing']:.2f} |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``ltodo bench crossings``: measure, print, write the BENCHMARKS.md section."""
    parser = held_out.parser("crossings", __doc__)
    parser.add_argument("--paths", default=",".join(PATHS), help=f"comma-separated subset of {PATHS}")
    parser.add_argument("--weights", default=None, help="classifier weights (default: the shipped ones)")
    parser.add_argument("--tracer-weights", default=None)
    args = parser.parse_args(argv)
    paths = tuple(p for p in args.paths.split(",") if p)
    bad = [p for p in paths if p not in PATHS]
    if bad:
        parser.error(f"unknown path kind(s) {bad}; choose from {PATHS}")
    r = run(
        args.n, args.seed, args.cache, tuple(args.tiers.split(",")), paths, args.weights, args.tracer_weights
    )
    text = report(r, paths)
    return held_out.emit("crossings", text, r, args.no_write)


if __name__ == "__main__":
    raise SystemExit(main())
