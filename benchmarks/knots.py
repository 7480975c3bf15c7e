"""Knot detection benchmark: the full cable-state pipeline and its ablations on held-out simulator scenes.

``ltodo bench knots [--n 30] [--seed 1000] [--tiers loops,overhand,figure8,knot_distractors]
[--verdict-count 60] [--no-write]``.

**Scenes.** Scenario seeds ``seed .. seed + n - 1`` of each tier (training used seeds below 1000).
Frames are read from the tracing benchmark's cache (``/tmp/ltodo-bench-tracing/{tier}-s1000-n20-*``,
rendered by this code) where it exists and the rest are rendered once into ``/tmp/ltodo-bench-knots``.
The paper's tiers C1-C3 are matched by ``loops`` (trivial loops only, some with a "fake knot": an
unknot that looks knotted), ``overhand`` (one knot; ``figure8`` is a second one-knot tier the paper
has no number for) and ``knot_distractors`` (a knot with trivial loops on its tails, plus unknotted
distractor cables). The cable of interest is cable 0 of the scene, the one whose knot the scenario
builds. Truth is its ``knot_type`` in truth.json, which the simulator verified on the settled cable.

**Systems** (each traces the cable of interest from its free end ``endpoint_b``, with every true end
of the image given to the tracer as a place to stop, as the tracing benchmark does):

- ``full``: learned tracer -> crossings -> shipped over/under classifier -> two-visit posterior
  (correction) -> R1/R2 cancellation -> potential knots by the three conditions of appendix 7.3.4 ->
  our exact invariant check (:func:`ltodo.topology.knots.analyze_knots`; grasps are computed too);
- ``-LT``: the analytic tracer instead of the learned one;
- ``-CC``: no crossing cancellation (``X' = X``); the exact check stays;
- ``-EX``: no exact check: every potential knot of 7.3.4 is reported, i.e. the paper's own LTODO
  pipeline run on our perception (not in the paper's table; it isolates what the exact check adds);
- ``-CC-EX``: neither cancellation nor the exact check: the paper's own -CC ablation;
- ``GT``: the true centreline as the trace and over/under from the true depths (nearer the camera is
  over): an upper bound that isolates the topology code.

A system **reports a knot** when it returns at least one knot (``analysis.knots``; the candidates for
``-EX``). The appendix does not spell out how a detection is scored; from its failure modes (A missed
knot, B knot where there is none, E knot not isolated from surrounding trivial loops) we score:

- an unknotted cable is **correct** when no knot is reported;
- a knotted cable is **correct** when a knot is reported, the first one reported contains at least
  one crossing of the true knot, and it contains no crossing of a trivial loop. The true knot's
  crossings are the cable's true self-crossings that survive R1/R2 cancellation of the *true*
  crossing sequence (exact labels); the others are its trivial loops and bigons. Found crossings are
  matched to true ones by position (within 12 px, nearest first).

**Failure modes** of a failing case (several can apply to one case; each is a rule on truth vs result):

- A: knotted cable, no knot reported.
- B: unknotted cable and a knot reported, or the first knot reported contains no true knot crossing
  (a knot in the wrong place).
- C: the tracer retraced: it stopped on ``RETRACE``, or for >= 30 px it ran back over true centreline
  it had already covered.
- D: a found crossing matched to a true one has the wrong over/under label after correction.
- E: the first knot reported contains a crossing of a trivial loop of the cable.
- F: part of the true cable is missing from the trace: a true centreline point more than 20 px from
  every trace point (a skipped section or a trace that ended early).
- G: a trace error (>= 20 px off the cable, or a jump along the cable to a part not next in line)
  within 30 px of two or more true crossings. The appendix says "a series of close parallel
  crossings"; the parallelism is not tested.
- H: such a trace error anywhere else (an incorrect turn onto another cable or another segment).
- X (ours, not the paper's): the trace has no fault (no C, F, G, H) but a true self-crossing of the
  cable was not found or a found crossing has no true one: crossing extraction itself failed.

C, F, G and H are not computed for ``GT`` (its trace is the truth). The modes are counted only over
failing cases, as the appendix's table does; they do not cover every cause (a wrong label on an
unmatched crossing shows only as X).

**Crossing accuracy** (full system): the corrected label of every found self-crossing of the cable of
interest that matches a true one (within 12 px; the visit heading along the true over strand is the
over visit); ECE over visits, 10 bins, of the classifier's calibrated probability. **Time per cable**:
trace (with mask and features), crossings, classifier, correction + cancellation + knots + exact
verdict + grasps; the verdict alone is timed too. The **closed-cable verdict table** reuses
:mod:`ltodo.topology._bench_invariants` (random walks, messy known knots, hard unknots, torus knots).

The paper's figures (appendix Table 9, out of 30 each) are quoted constants, labelled as the paper's.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import statistics
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from unittest import mock

import numpy as np

TIERS = ("loops", "overhand", "figure8", "knot_distractors")
SYSTEMS = ("full", "-LT", "-CC", "-EX", "-CC-EX", "GT")
MODES = ("A", "B", "C", "D", "E", "F", "G", "H", "X")
MATCH_TOL = 12.0  # px: a found crossing is a true one
PATH_TOL = 12.0  # px: a trace point is on the cable (about one cable width)
COVER_TOL = 20.0  # px: a true centreline point is covered by the trace
MIN_RUN = 30.0  # px of trace: a stretch long enough not to be a crossing's flicker
OFF_RUN = 20.0  # px of trace off the cable that count as an error
CLUSTER_RADIUS = 30.0  # px: "a series of close crossings" around a trace error
SHARED_CACHE = "/tmp/ltodo-bench-tracing"
OWN_CACHE = "/tmp/ltodo-bench-knots"

# Appendix Table 9 (out of 30 scenes per tier): quoted, not measured here.
PAPER_TIER = {"loops": "C1", "overhand": "C2", "knot_distractors": "C3"}
PAPER = {
    "loops": {"LTODO": 24, "LTODO (-LT)": 14, "LTODO (-CC)": 20, "SGTM 2.0": 2},
    "overhand": {"LTODO": 26, "LTODO (-LT)": 8, "LTODO (-CC)": 21, "SGTM 2.0": 28},
    "knot_distractors": {"LTODO": 19, "LTODO (-LT)": 14, "LTODO (-CC)": 0, "SGTM 2.0": 12},
}
PAPER_OUT_OF = 30


# --------------------------------------------------------------------------------------------------
# scoring rules (pure; unit-tested on hand-made cases in tests/topology/test_bench_knots.py)


def true_knot_crossings(visits: Sequence[tuple[float, int, bool]]) -> tuple[frozenset[int], frozenset[int]]:
    """(knot crossings, trivial crossings) of a cable from its true visits ``(param, id, over)``.

    The knot's crossings are those left after R1/R2 cancellation of the true sequence (exact labels):
    a curl or a bigon cancels, the crossings a knot needs do not. The order along the cable is by
    ``param`` (either direction gives the same cancellation).
    """
    from ltodo.topology.cancellation import cancel
    from ltodo.topology.crossing import Crossing

    seq = [Crossing(int(cid), bool(over)) for _, cid, over in sorted(visits)]
    every = frozenset(c.id for c in seq)
    if not seq:
        return frozenset(), frozenset()
    core = frozenset(c.id for c in cancel(seq).crossings)
    return core, every - core


def detection_outcome(
    knotted: bool, first_knot: frozenset[int] | None, core: frozenset[int], trivial: frozenset[int]
) -> tuple[bool, set[str]]:
    """Is the detection correct, and which of A, B, E apply.

    Args:
        knotted: the true verdict for the cable of interest.
        first_knot: the true crossings matched by the first reported knot's crossings; ``None`` when
            no knot was reported.
        core: the true knot's crossings; trivial: the cable's other true self-crossings.
    """
    if not knotted:
        return (first_knot is None), (set() if first_knot is None else {"B"})
    if first_knot is None:
        return False, {"A"}
    modes = set()
    if not first_knot & core:
        modes.add("B")
    if first_knot & trivial:
        modes.add("E")
    return not modes, modes


@dataclass
class TraceFaults:
    """What went wrong with one trace against its true cable (modes C, F, G, H)."""

    retrace: bool = False
    skipped: bool = False
    errors: list[tuple[str, tuple[float, float]]] = field(default_factory=list)  # (kind, xy)
    clustered: bool = False  # some error lies in a series of close crossings (G)
    elsewhere: bool = False  # some error does not (H)

    def modes(self) -> set[str]:
        """The letters that apply."""
        out = set()
        if self.retrace:
            out.add("C")
        if self.skipped:
            out.add("F")
        if self.clustered:
            out.add("G")
        if self.elsewhere:
            out.add("H")
        return out


def _nearest(points: np.ndarray, line: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance to, and index of, the nearest vertex of a densely sampled ``line`` per point."""
    d = np.full(len(points), np.inf)
    idx = np.zeros(len(points), dtype=int)
    for i in range(0, len(points), 256):
        chunk = points[i : i + 256]
        dd = ((chunk[:, None] - line[None]) ** 2).sum(-1)
        idx[i : i + 256] = dd.argmin(1)
        d[i : i + 256] = np.sqrt(dd.min(1))
    return d, idx


def _unit(v: np.ndarray) -> np.ndarray:
    return v / (np.linalg.norm(v) + 1e-12)


def trace_faults(
    path: np.ndarray,
    own: np.ndarray,
    others: Sequence[np.ndarray] = (),
    crossings_xy: np.ndarray | None = None,
    retrace_stop: bool = False,
    step: float = 2.0,
) -> TraceFaults:
    """Faults of a trace ``path`` of the cable whose true centreline is ``own`` (pixels, ordered from
    the trace's start), with the other cables' centrelines and every true crossing pixel.

    The trace is resampled every ``step`` px and each sample is placed at the arc position of the
    nearest point of ``own`` (extended by ``COVER_TOL`` beyond both ends, where the cable's tip is).
    Stretches of >= ``MIN_RUN`` px whose position changes smoothly are the trace following its cable
    (shorter ones are the flicker where it passes a crossing). A stretch that gets more than
    ``MIN_RUN`` behind the farthest position already reached is a retrace (C); one that starts farther on
    than the trace has travelled since the last stretch is a jump (an error); ``OFF_RUN`` px of samples
    off the cable are an error too. Errors within ``CLUSTER_RADIUS`` of two or more true crossings
    are G, the others H. F: a true centreline point farther than ``COVER_TOL`` from the trace.
    """
    from ltodo.perception.trace import arc_length, resample

    out = TraceFaults(retrace=retrace_stop)
    own = np.asarray(own, dtype=float)
    path = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(path) < 2:
        path = np.repeat(path[:1] if len(path) else own[:1], 2, 0)
    head = own[0] + _unit(own[0] - own[1]) * COVER_TOL
    tail = own[-1] + _unit(own[-1] - own[-2]) * COVER_TOL
    line = resample(np.concatenate([head[None], own, tail[None]]), 1.0)
    s_line = arc_length(line)
    pts = resample(path, step)
    d_own, near = _nearest(pts, line)
    s = s_line[near]
    cover, _ = _nearest(resample(own, 4.0), resample(path, 1.0))
    out.skipped = bool(cover.max() > COVER_TOL)

    # off-cable stretches
    off = d_own > PATH_TOL
    k = 0
    while k < len(pts):
        if not off[k]:
            k += 1
            continue
        j = k
        while j < len(pts) and off[j]:
            j += 1
        if (j - k) * step >= OFF_RUN:
            out.errors.append(("off", (float(pts[k, 0]), float(pts[k, 1]))))
        k = j
    # smooth stretches along the cable
    runs: list[tuple[int, int]] = []
    k = 0
    while k < len(pts):
        if off[k]:
            k += 1
            continue
        j = k + 1
        while j < len(pts) and not off[j] and abs(s[j] - s[j - 1]) <= 4 * step:
            j += 1
        if (j - 1 - k) * step >= MIN_RUN:
            runs.append((k, j - 1))
        k = j
    reach = -math.inf
    prev: tuple[int, int] | None = None
    for a, b in runs:
        if prev is not None and s[a] >= reach - MIN_RUN:
            travelled = (a - prev[1]) * step
            if s[a] - s[prev[1]] > travelled + MIN_RUN:
                out.errors.append(("jump", (float(pts[prev[1], 0]), float(pts[prev[1], 1]))))
        # behind the farthest position reached so far, by more than a crossing's flicker: retrace
        ahead = np.maximum.accumulate(np.concatenate([[reach], s[a : b + 1]]))[1:]
        if np.any(ahead - s[a : b + 1] > MIN_RUN):
            out.retrace = True
        reach = float(ahead[-1])
        prev = (a, b)
    xs = np.asarray(crossings_xy if crossings_xy is not None else np.zeros((0, 2)), dtype=float).reshape(
        -1, 2
    )
    for _, xy in out.errors:
        near_count = (
            int((np.linalg.norm(xs - np.asarray(xy), axis=1) <= CLUSTER_RADIUS).sum()) if len(xs) else 0
        )
        if near_count >= 2:
            out.clustered = True
        else:
            out.elsewhere = True
    del others  # the rule does not need them: any wrong turn is an error, onto whichever cable
    return out


def match_found(
    found: Sequence[tuple[int, tuple[float, float]]], true_xy: dict[int, tuple[float, float]]
) -> dict[int, int]:
    """Found crossing id -> true crossing id: each found crossing (in id order) takes the nearest
    unused true crossing within ``MATCH_TOL`` px."""
    used: set[int] = set()
    out: dict[int, int] = {}
    for cid, xy in sorted(found):
        best, arg = MATCH_TOL, None
        for tid, txy in true_xy.items():
            d = math.dist(xy, txy)
            if tid not in used and d <= best:
                best, arg = d, tid
        if arg is not None:
            used.add(arg)
            out[cid] = arg
    return out


# --------------------------------------------------------------------------------------------------
# measurement


@contextlib.contextmanager
def no_cancellation() -> Iterator[None]:
    """Run :func:`~ltodo.topology.knots.analyze_knots` with ``X' = X`` (the -CC ablation): its
    ``cancel`` is swapped for the identity, so the rest of the analysis is the same code."""
    from ltodo.topology.cancellation import Cancellation
    from ltodo.topology.crossing import visits_by_id

    def identity(crossings):
        visits_by_id(crossings)
        return Cancellation(tuple(range(len(crossings))), tuple(crossings), ())

    with mock.patch("ltodo.topology.knots.cancel", identity):
        yield


def _frames(tier: str, n: int, seed: int, shared: Path, own: Path) -> list[tuple[np.ndarray, dict]]:
    """``n`` frames of ``tier`` from seed ``seed``: the shared cache first, the rest rendered once."""
    from services.perception.cli import read_dataset
    from services.simulator.frame_cache import cached_frames, code_digest

    frames: list[tuple[np.ndarray, dict]] = []
    # the tracing benchmark's frames of this code, the most numerous first
    pattern = f"{tier}-s{seed}-n*-1032x772-{code_digest()}"
    have = [p for p in shared.glob(pattern) if (p / "index.json").exists()]
    have.sort(key=lambda p: -int(p.name.split("-n", 1)[1].split("-", 1)[0]))
    if have:
        frames = read_dataset(have[0])[:n]
    if len(frames) < n:
        start, rest = seed + len(frames), n - len(frames)
        frames += read_dataset(cached_frames(own, tier, start, rest))
    for k, (_, truth) in enumerate(frames):
        if int(truth["seed"]) != seed + k:
            raise RuntimeError(f"{tier}: frame {k} has seed {truth['seed']}, expected {seed + k}")
    return frames


@dataclass
class SceneTruth:
    """What one scene's truth says about its cable of interest."""

    knot_type: str
    knotted: bool
    own: np.ndarray  # centreline pixels, ordered from the trace's start (endpoint_b)
    depth: np.ndarray  # depth along the optical axis per centreline point, same order
    others: list[np.ndarray]
    self_xy: dict[int, tuple[float, float]]  # true self-crossings of the cable: id -> pixel
    over_dir: dict[int, np.ndarray]  # id -> direction of the over strand there
    all_xy: np.ndarray  # every true crossing of the image
    core: frozenset[int]
    trivial: frozenset[int]


def scene_truth(truth: dict, cable: int = 0) -> SceneTruth:
    """The cable of interest's truth, oriented from ``endpoint_b`` (where every trace starts)."""
    c = truth["cables"][cable]
    px = np.asarray(c["pixels"], dtype=float)
    n = len(px)
    cam = truth["camera"]
    world_from_camera = np.asarray(cam["world_from_camera"], dtype=float)
    pts = np.column_stack([np.asarray(c["centreline"], dtype=float), np.ones(n)])
    depth = (np.linalg.inv(world_from_camera) @ pts.T)[2]
    self_xy, over_dir, visits = {}, {}, []
    for j, x in enumerate(truth["crossings"]):
        if x["over_cable"] != cable or x["under_cable"] != cable:
            continue
        self_xy[j] = (float(x["pixel"][0]), float(x["pixel"][1]))
        seg = min(int(x["over_segment"]), n - 2)
        over_dir[j] = _unit(px[seg + 1] - px[seg])
        visits += [(float(x["over_segment"]), j, True), (float(x["under_segment"]), j, False)]
    core, trivial = true_knot_crossings(visits)
    others = [np.asarray(o["pixels"], dtype=float) for k, o in enumerate(truth["cables"]) if k != cable]
    all_xy = np.array([x["pixel"] for x in truth["crossings"]], dtype=float).reshape(-1, 2)
    return SceneTruth(
        c["knot_type"],
        c["knot_type"] != "0_1",
        px[::-1].copy(),
        depth[::-1].copy(),
        others,
        self_xy,
        over_dir,
        all_xy,
        core,
        trivial,
    )


def _first_knot_true(analysis_knots, crossings, matched: dict[int, int]) -> frozenset[int] | None:
    if not analysis_knots:
        return None
    return frozenset(matched[c] for c in analysis_knots[0].crossing_ids if c in matched)


def _label_errors(crossings, st: SceneTruth, matched: dict[int, int]) -> tuple[int, int]:
    """(correct, matched) crossings: the visit whose heading runs along the true over strand should be
    the over visit."""
    by_id: dict[int, list] = {}
    for c in crossings:
        by_id.setdefault(c.id, []).append(c)
    right = n = 0
    for cid, tid in matched.items():
        a, b = by_id[cid]
        d = st.over_dir[tid]
        a_over_true = abs(np.dot(_unit(np.asarray(a.heading)), d)) >= abs(
            np.dot(_unit(np.asarray(b.heading)), d)
        )
        right += int(a.over == a_over_true)
        n += 1
    return right, n


def _gt_probs(visits, st: SceneTruth) -> list[float]:
    """Over/under of the true centreline's crossings from the true depths (nearer is over)."""
    idx = np.arange(len(st.depth), dtype=float)
    z = {k: float(np.interp(v.index, idx, st.depth)) for k, v in enumerate(visits)}
    pos: dict[int, list[int]] = {}
    for k, v in enumerate(visits):
        pos.setdefault(v.id, []).append(k)
    p = [0.5] * len(visits)
    for a, b in pos.values():
        p[a], p[b] = (1.0, 0.0) if z[a] < z[b] else (0.0, 1.0)
    return p


def _evaluate(system, st, crossings, analysis, faults, visits_probs=None) -> dict:
    """Score one system on one scene: correctness, modes and what it found."""
    found = [(c.id, c.xy) for c in crossings]
    uniq = dict(found)
    matched = match_found(list(uniq.items()), st.self_xy)
    knots = analysis.candidates if system.endswith("-EX") else analysis.knots
    first = _first_knot_true(knots, crossings, matched)
    correct, modes = detection_outcome(st.knotted, first, st.core, st.trivial)
    right, n = _label_errors(crossings, st, matched)
    if right < n:
        modes.add("D")
    trace_modes = faults.modes() if faults is not None else set()
    modes |= trace_modes
    missed = len(set(st.self_xy) - set(matched.values()))
    spurious = len(set(uniq) - set(matched))
    if not trace_modes and (missed or spurious):
        modes.add("X")
    return {
        "correct": bool(correct),
        "reported": bool(knots),
        "modes": sorted(modes) if not correct else [],
        "trace_modes": sorted(trace_modes),
        "verdict": analysis.verdict.knot_type,
        "type_right": analysis.verdict.knot_type == st.knot_type,
        "crossings": len(uniq),
        "left": len(analysis.cancellation),
        "matched": n,
        "labels_right": right,
        "missed": missed,
        "spurious": spurious,
    }


def run(
    n: int = 30,
    seed: int = 1000,
    tiers: Sequence[str] = TIERS,
    shared_cache: str | Path = SHARED_CACHE,
    cache: str | Path = OWN_CACHE,
    verdict_count: int = 60,
) -> dict:
    """Every system on ``n`` scenes per tier; the closed-cable verdict timing; the figures as a dict."""
    from ltodo.perception.analytic import AnalyticTracer
    from ltodo.perception.learned import LearnedTracer, image_features
    from ltodo.perception.mask import cable_mask, colour_distance
    from ltodo.perception.pipeline import DEFAULT_WEIGHTS as TRACER_WEIGHTS
    from ltodo.perception.trace import Termination
    from ltodo.topology import _bench_invariants
    from ltodo.topology.cable_state import analyze_crossings
    from ltodo.topology.calibration import expected_calibration_error
    from ltodo.topology.classifier import DEFAULT_WEIGHTS, CnnClassifier
    from ltodo.topology.correction import correct_crossings
    from ltodo.topology.knots import analyze_knots, knot_verdict
    from ltodo.topology.trace_crossings import crossings_from_traces
    from ltodo.torch_import import torch

    torch.set_num_threads(1)
    clf = CnnClassifier.load(DEFAULT_WEIGHTS)
    learned = LearnedTracer.load(TRACER_WEIGHTS)
    analytic = AnalyticTracer()
    out: dict = {"n": n, "seed": seed, "tiers": {}, "cases": [], "timing": {}}
    times: dict[str, list[float]] = {k: [] for k in ("trace", "crossings", "classifier", "topology", "total")}
    verdict_ms: list[float] = []
    from ltodo.progress import progress

    for tier in progress(tiers, "knots: tiers"):
        frames = _frames(tier, n, seed, Path(shared_cache), Path(cache))
        per = {s: [] for s in SYSTEMS}
        probs_all, labels_all = [], []
        for rgb, truth in frames:
            st = scene_truth(truth)
            start = truth["cables"][0]["endpoint_b"]
            ends = np.array(
                [c[e] for c in truth["cables"] for e in ("endpoint_a", "endpoint_b")], dtype=float
            )

            def pipeline(tracer_name: str, st=st, rgb=rgb, start=start, ends=ends):
                t0 = time.perf_counter()
                dist = colour_distance(rgb)
                mask = cable_mask(rgb, dist=dist)
                if tracer_name == "learned":
                    res = learned.trace(
                        rgb, start, endpoints=ends, mask=mask, feats=image_features(rgb, dist)
                    )
                else:
                    res = analytic.trace(rgb, start, endpoints=ends, mask=mask)
                path = np.asarray(res.path, dtype=float)
                if len(path) < 2:
                    path = np.repeat(np.asarray(start, float)[None], 2, 0)
                t1 = time.perf_counter()
                own = crossings_from_traces([path])[0]
                t2 = time.perf_counter()
                p = clf.p_over(rgb, path, own)
                t3 = time.perf_counter()
                state = analyze_crossings(correct_crossings(own, p), path, correct=False)
                t4 = time.perf_counter()
                faults = trace_faults(
                    path, st.own, st.others, st.all_xy, retrace_stop=res.termination == Termination.RETRACE
                )
                return state, faults, p, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), res.termination.name

            state, faults, p, dt, term = pipeline("learned")
            for key, v in zip(("trace", "crossings", "classifier", "topology"), dt, strict=True):
                times[key].append(v)
            times["total"].append(sum(dt))
            t0 = time.perf_counter()
            knot_verdict(state.crossings)
            verdict_ms.append(1000 * (time.perf_counter() - t0))
            xs = state.crossings
            rows = {
                "full": _evaluate("full", st, xs, state.analysis, faults),
                "-EX": _evaluate("-EX", st, xs, state.analysis, faults),
            }
            with no_cancellation():
                uncancelled = analyze_knots(xs)
            rows["-CC"] = _evaluate("-CC", st, xs, uncancelled, faults)
            rows["-CC-EX"] = _evaluate("-CC-EX", st, xs, uncancelled, faults)
            rows["full"]["ms"] = 1000 * sum(dt)
            # per-visit calibration on matched crossings of the full system
            uniq = dict((c.id, c.xy) for c in xs)
            matched = match_found(list(uniq.items()), st.self_xy)
            by_id: dict[int, list[int]] = {}
            for k, c in enumerate(xs):
                by_id.setdefault(c.id, []).append(k)
            for cid, tid in matched.items():
                a, b = by_id[cid]
                d = st.over_dir[tid]
                ha, hb = _unit(np.asarray(xs[a].heading)), _unit(np.asarray(xs[b].heading))
                a_over = abs(ha @ d) >= abs(hb @ d)
                probs_all += [float(p[a]), float(p[b])]
                labels_all += [int(a_over), int(not a_over)]
            lt_state, lt_faults, _, lt_dt, lt_term = pipeline("analytic")
            rows["-LT"] = _evaluate("-LT", st, lt_state.crossings, lt_state.analysis, lt_faults)
            rows["-LT"]["ms"] = 1000 * sum(lt_dt)
            gt_visits = crossings_from_traces([st.own])[0]
            gt_xs = correct_crossings(gt_visits, _gt_probs(gt_visits, st))
            rows["GT"] = _evaluate("GT", st, gt_xs, analyze_knots(gt_xs), None)
            for s in SYSTEMS:
                row = {
                    "tier": tier,
                    "seed": int(truth["seed"]),
                    "system": s,
                    "truth": st.knot_type,
                    **rows[s],
                }
                row["termination"] = lt_term if s == "-LT" else None if s == "GT" else term
                per[s].append(row)
                out["cases"].append(row)
        summary = {}
        for s in SYSTEMS:
            r = per[s]
            fails = [x for x in r if not x["correct"]]
            summary[s] = {
                "scenes": len(r),
                "correct": sum(x["correct"] for x in r),
                "correct_faulty_trace": sum(x["correct"] and bool(x["trace_modes"]) for x in r),
                "type_right": sum(x["type_right"] for x in r),
                "modes": {m: sum(m in x["modes"] for x in fails) for m in MODES},
                "failing": [x["seed"] for x in fails],
            }
        full = per["full"]
        summary["crossings"] = {
            "true": sum(len(scene_truth(t).self_xy) for _, t in frames),
            "found": sum(x["crossings"] for x in full),
            "matched": sum(x["matched"] for x in full),
            "right": sum(x["labels_right"] for x in full),
            "missed": sum(x["missed"] for x in full),
            "spurious": sum(x["spurious"] for x in full),
            "ece": expected_calibration_error(np.array(probs_all), np.array(labels_all), bins=10)
            if probs_all
            else math.nan,
            "visits": len(probs_all),
        }
        out["tiers"][tier] = summary
    out["failing"] = [
        {"tier": c["tier"], "seed": c["seed"], "system": c["system"], "modes": c["modes"]}
        for c in out["cases"]
        if not c["correct"]
    ]
    out["timing"] = {
        k: {"mean_ms": 1000 * statistics.fmean(v), "max_ms": 1000 * max(v)} for k, v in times.items() if v
    }
    out["timing"]["verdict"] = {
        "mean_ms": statistics.fmean(verdict_ms) if verdict_ms else 0.0,
        "max_ms": max(verdict_ms) if verdict_ms else 0.0,
    }
    out["verdict_bench"] = _verdict_bench(_bench_invariants.run(verdict_count, 0))
    out["close_above_ms"] = _close_above_ms()
    return out


def _close_above_ms(points: int = 2000, repeats: int = 3) -> float:
    """Best of ``repeats`` timings of ``close_above`` (closing the cable above everything and
    finding its crossings) on a ``points``-point random walk: the diagram step's speed target
    (well under 50 ms), kept here and not in a unit test, whose verdict must not depend on how
    busy the machine is."""
    from ltodo.topology.curves import random_walk
    from ltodo.topology.diagram import close_above

    walk = random_walk(np.random.default_rng(3), 800, n=points)
    close_above(walk)  # warm up
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        close_above(walk)
        best = min(best, time.perf_counter() - t0)
    return 1000 * best


def _verdict_bench(samples) -> dict:
    """Summary of :func:`ltodo.topology._bench_invariants.run`: time of ``identify`` (the verdict and
    the name) per bucket of crossings as detected, and the wrong verdicts of the families whose type
    is known by construction."""
    buckets: dict[str, list] = {}
    for s in samples:
        b = "0-10" if s.raw <= 10 else "11-20" if s.raw <= 20 else "21-30" if s.raw <= 30 else "31+"
        buckets.setdefault(b, []).append(s)
    out = {}
    for b in ("0-10", "11-20", "21-30", "31+"):
        g = buckets.get(b, [])
        if not g:
            continue
        t = [1000 * s.t_identify for s in g]
        out[b] = {
            "diagrams": len(g),
            "reduced_max": max(s.reduced for s in g),
            "p50_ms": statistics.median(t),
            "max_ms": max(t),
            "checked": sum(s.expected is not None for s in g),
            "wrong": sum(s.expected is not None and s.name != s.expected for s in g),
        }
    upto30 = [s for s in samples if s.reduced <= 30]
    return {
        "buckets": out,
        "families": sorted({s.family for s in samples}),
        "worst_upto30_ms": max((1000 * s.t_identify for s in upto30), default=0.0),
        "diagrams": len(samples),
    }


def _frac(k: int, n: int) -> str:
    return f"{k}/{n} ({100 * k / n:.0f} %)" if n else "-"


def report(r: dict) -> str:
    """The BENCHMARKS.md section."""
    lines = [
        "### Knot detection (full system, ablations, paper)",
        "",
        f"Held-out simulator seeds {r['seed']}..{r['seed'] + r['n'] - 1} per tier (training used "
        "seeds < 1000), cable of interest traced from its free end. **full**: learned tracer -> "
        "crossings -> classifier + two-visit correction -> R1/R2 cancellation -> 7.3.4 conditions -> "
        "exact invariant check; **-LT**: analytic tracer; **-CC**: no cancellation; **-EX**: no exact "
        "check (the paper's pipeline on our perception); **-CC-EX**: neither (the paper's -CC); **GT**: "
        "true centreline and true over/under (upper bound of the topology code). Correct: an unknotted "
        "cable gets no knot; a knotted one gets a knot whose first region holds a true knot crossing and "
        "no trivial-loop crossing (`benchmarks/knots.py`). Faulty trace: C, F, G or H holds (a right "
        "answer on a wrong trace). Paper: appendix Table 9, "
        "quoted. Target >= 95 % per tier.",
        "",
        "| tier | paper tier | scenes | full | -LT | -CC | -EX | -CC-EX | GT | exact type right (full) "
        "| full correct despite a faulty trace | paper LTODO | paper -LT | paper -CC | paper SGTM 2.0 |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for tier, v in r["tiers"].items():
        paper = PAPER.get(tier)
        cells = [_frac(v[s]["correct"], v[s]["scenes"]) for s in SYSTEMS]
        quoted = (
            [f"{paper[k]}/{PAPER_OUT_OF}" for k in ("LTODO", "LTODO (-LT)", "LTODO (-CC)", "SGTM 2.0")]
            if paper
            else ["-"] * 4
        )
        lines.append(
            f"| {tier} | {PAPER_TIER.get(tier, '-')} | {v['full']['scenes']} | "
            + " | ".join(cells)
            + f" | {v['full']['type_right']}/{v['full']['scenes']} | {v['full']['correct_faulty_trace']} | "
            + " | ".join(quoted)
            + " |"
        )
    lines += [
        "",
        "Failure modes of the failing cases (a case can have several): **A** missed knot; **B** knot where "
        "there is none (or in the wrong place); **C** retrace; **D** wrong over/under after correction; "
        "**E** knot not isolated from a trivial loop; **F** part of the cable missing from the trace; "
        "**G** trace error among >= 2 close crossings; **H** trace error elsewhere; **X** (ours) crossings "
        "missed or spurious on a faultless trace. C, F, G, H do not apply to GT.",
        "",
        "| tier | system | " + " | ".join(MODES) + " | failing seeds |",
        "|---|---|" + "---|" * len(MODES) + "---|",
    ]
    for tier, v in r["tiers"].items():
        for s in SYSTEMS:
            m = v[s]["modes"]
            seeds = ", ".join(str(x) for x in v[s]["failing"]) or "-"
            lines.append(f"| {tier} | {s} | " + " | ".join(str(m[k]) for k in MODES) + f" | {seeds} |")
    lines += [
        "",
        "Crossing classification of the full system (self-crossings of the cable of interest matched to "
        "true ones within 12 px; target >= 97 %):",
        "",
        "| tier | true | found | matched | right after correction | missed | spurious | ECE (visits) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    tot = dict.fromkeys(("true", "found", "matched", "right", "missed", "spurious"), 0)
    for tier, v in r["tiers"].items():
        c = v["crossings"]
        for k in tot:
            tot[k] += c[k]
        ece = "-" if math.isnan(c["ece"]) else f"{c['ece']:.3f}"
        lines.append(
            f"| {tier} | {c['true']} | {c['found']} | {c['matched']} | {_frac(c['right'], c['matched'])} "
            f"| {c['missed']} | {c['spurious']} | {ece} |"
        )
    lines.append(
        f"| **all** | {tot['true']} | {tot['found']} | {tot['matched']} "
        f"| {_frac(tot['right'], tot['matched'])} | {tot['missed']} | {tot['spurious']} | |"
    )
    t = r["timing"]
    names = {
        "trace": "learned trace (mask, features, tracer)",
        "crossings": "crossings of the trace",
        "classifier": "over/under classifier",
        "topology": "correction, cancellation, knots, exact verdict, grasps",
        "total": "**per cable, total**",
        "verdict": "exact verdict alone (diagram + identify)",
    }
    lines += ["", "| time per cable (full system) | mean | max |", "|---|---|---|"]
    for k, label in names.items():
        if k in t:
            lines.append(f"| {label} | {t[k]['mean_ms']:.1f} ms | {t[k]['max_ms']:.1f} ms |")
    vb = r["verdict_bench"]
    lines += [
        "",
        f"Closed-cable verdict on {vb['diagrams']} messy diagrams (`ltodo.topology._bench_invariants`: "
        f"{', '.join(vb['families'])}; verdicts of known-type families checked). Target: exact, < 50 ms "
        "per cable up to 30 crossings.",
        "",
        "| crossings as detected | diagrams | most left after simplification | identify p50 | identify max "
        "| checked | wrong |",
        "|---|---|---|---|---|---|---|",
    ]
    for b, v in vb["buckets"].items():
        lines.append(
            f"| {b} | {v['diagrams']} | {v['reduced_max']} | {v['p50_ms']:.2f} ms | {v['max_ms']:.2f} ms "
            f"| {v['checked']} | {v['wrong']} |"
        )
    lines.append(f"\nWorst verdict up to 30 crossings after simplification: {vb['worst_upto30_ms']:.1f} ms.")
    if "close_above_ms" in r:
        lines.append(
            f"\nClosing a 2000-point cable above everything and finding its crossings (`close_above`, "
            f"best of 3): {r['close_above_ms']:.1f} ms (target: well under 50 ms)."
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``ltodo bench knots``: measure, print, write the BENCHMARKS.md section."""
    from benchmarks.results import write_section

    parser = argparse.ArgumentParser(
        prog="ltodo bench knots", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--n", type=int, default=30, help="scenes per tier")
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--tiers", default=",".join(TIERS))
    parser.add_argument(
        "--shared-cache", default=SHARED_CACHE, help="frames rendered by `ltodo bench tracing`"
    )
    parser.add_argument("--cache", default=OWN_CACHE, help="where the missing frames are rendered")
    parser.add_argument("--verdict-count", type=int, default=60, help="diagrams per random family")
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args(argv)
    tiers = tuple(t for t in args.tiers.split(",") if t)
    r = run(args.n, args.seed, tiers, args.shared_cache, args.cache, args.verdict_count)
    text = report(r)
    print(text)
    print(json.dumps(r, default=str))
    if not args.no_write:
        write_section("knots", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
