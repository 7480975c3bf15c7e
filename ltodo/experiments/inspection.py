"""Multi-cable inspection experiments scored like appendix Table 7: tiers, per-episode scores, table.

Tiers come from the simulator's multi-cable scenarios as they are drawn (so the results stand
beside the tracing benchmark's multi tiers): A1 = ``multi2``, A2 = ``multi3``, A3 = ``multi4``
(2, 3, 4 cables, each plugged into an adapter at one end, crossing each other, with loops from
A2 on). Trial ``k`` of a run from seed ``S`` inspects scenario seed ``S + k`` and the cable
``(S + k) mod cables``; the request is that cable's free end as the camera sees it.

An answer is scored against the simulator's ground truth, which the policy never reads:

- the answered adapter is the true adapter nearest the answered pixel, within ``ADAPTER_TOL``;
- the path is **wrong** when more than ``WRONG_FRACTION`` of it (resampled every 2 px) lies farther
  than ``PATH_TOL`` from the true centreline of the cable of interest (continued through its plug
  to the adapter and a little beyond its tip), or more than ``WRONG_FRACTION`` of that centreline
  lies farther than ``COVER_TOL`` from the path (a skipped section, as appendix 7.1.2 describes).

Modes, as appendix 7.1.2 numbers them: (I) no adapter reached, (II) the wrong adapter, (III) the
right adapter on a wrong path. Beyond the paper the policy may decline: *unsure* is not a success
and not one of the paper's modes; it is counted apart, and so are episodes with no answer at all
(*error*: the plug was not found, a motion failed, a service did not answer).

Each episode is scored twice: its **first look** (the adapter at the end of the first trace,
whatever the policy thought of it: what a policy without the look-again would have answered, as
the paper's tracer did) and its **final** answer. Their difference is what looking again changed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

TIERS: dict[str, str] = {"A1": "multi2", "A2": "multi3", "A3": "multi4"}
TRACERS = ("learned", "analytic")

ADAPTER_TOL = 60.0  # px: an answer this close to a true adapter's centre names it
PATH_TOL = 12.0  # px: about one cable width, as the tracing benchmark
COVER_TOL = 20.0  # px
WRONG_FRACTION = 0.05
TIP = 25.0  # px the true centreline is continued beyond its end capsules (the tip, the plug)

MODES = {"I": "no adapter reached", "II": "wrong adapter", "III": "right adapter, wrong path"}

# Appendix Table 7: successes of 30 trials per tier, and the failure counts over the 90 trials.
PAPER = {"learned": {"A1": 27, "A2": 23, "A3": 23}, "analytic": {"A1": 3, "A2": 2, "A3": 1}}
PAPER_FAILURES = {"learned": {"I": 14, "II": 1, "III": 2}, "analytic": {"I": 3, "II": 45, "III": 36}}
PAPER_TRIALS = 30


class UnknownTier(ValueError):
    """The tier is not one of :data:`TIERS`."""


def scenario_for(tier: str) -> str:
    if tier not in TIERS:
        raise UnknownTier(f"unknown tier {tier!r}; tiers: {', '.join(TIERS)}")
    return TIERS[tier]


def cable_for(seed: int, cables: int) -> int:
    """The cable of interest of scenario seed ``seed`` with ``cables`` cables."""
    if cables < 1:
        raise ValueError(f"a scene needs at least one cable, got {cables}")
    return seed % cables


@dataclass
class TrueCable:
    """What scoring needs of one cable's ground truth: its centreline pixels ``(N, 2)`` from the
    plugged end (``endpoint_a``) to the free end, and its adapter's centre pixel (None: none)."""

    pixels: np.ndarray
    adapter: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.pixels = np.asarray(self.pixels, dtype=float).reshape(-1, 2)
        if len(self.pixels) < 2:
            raise ValueError("a true cable needs at least 2 centreline pixels")
        if self.adapter is not None:
            self.adapter = np.asarray(self.adapter, dtype=float).reshape(2)


def _resample(path: np.ndarray, spacing: float) -> np.ndarray:
    if len(path) < 2:
        return path.copy()
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return path[:1].copy()
    t = np.linspace(0.0, s[-1], max(int(np.ceil(s[-1] / spacing)) + 1, 2))
    return np.column_stack([np.interp(t, s, path[:, 0]), np.interp(t, s, path[:, 1])])


def _distances(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance of each point to the polyline ``line`` (densely resampled, nearest neighbour)."""
    from scipy.spatial import cKDTree

    return cKDTree(_resample(line, 1.0)).query(points)[0]


def true_line(cable: TrueCable) -> np.ndarray:
    """The centreline continued by :data:`TIP` beyond its tip and through the plug to the adapter."""
    px = cable.pixels

    def unit(v):
        return v / (np.linalg.norm(v) + 1e-12)

    head = [px[0] + unit(px[0] - px[1]) * TIP]
    if cable.adapter is not None:
        head = [cable.adapter + unit(cable.adapter - px[0]) * TIP, cable.adapter]
    tail = px[-1] + unit(px[-1] - px[-2]) * TIP
    return np.vstack([*head, px, tail])


def path_fractions(path: np.ndarray, cable: TrueCable) -> tuple[float, float]:
    """(fraction of the path off the cable, fraction of the cable not covered by the path)."""
    path = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(path) < 2:
        return 1.0, 1.0
    off = _distances(_resample(path, 2.0), true_line(cable)) > PATH_TOL
    skipped = _distances(_resample(cable.pixels, 4.0), path) > COVER_TOL
    return float(off.mean()), float(skipped.mean())


@dataclass
class AnswerScore:
    """One answer against the truth: mode ('' for a success), the cable whose adapter it named
    (None: none), and the path's fractions."""

    mode: str
    answered_cable: int | None
    off_fraction: float
    skipped_fraction: float

    @property
    def success(self) -> bool:
        return self.mode == ""


def score_answer(
    adapter_pixel: np.ndarray | None, path: np.ndarray, cables: Sequence[TrueCable], cable: int
) -> AnswerScore:
    """Score an answer (the adapter pixel it names, None for none, and its path) for the cable of
    interest ``cable`` among ``cables``."""
    if not 0 <= cable < len(cables):
        raise ValueError(f"cable {cable} is not one of the {len(cables)} cables")
    off, skipped = path_fractions(path, cables[cable])
    answered = None
    if adapter_pixel is not None:
        a = np.asarray(adapter_pixel, dtype=float).reshape(2)
        best = ADAPTER_TOL
        for i, c in enumerate(cables):
            if c.adapter is None:
                continue
            d = float(np.linalg.norm(c.adapter - a))
            if d <= best:
                best, answered = d, i
    if answered is None:
        mode = "I"
    elif answered != cable:
        mode = "II"
    elif off > WRONG_FRACTION or skipped > WRONG_FRACTION:
        mode = "III"
    else:
        mode = ""
    return AnswerScore(mode, answered, off, skipped)


@dataclass
class InspectResult:
    """Everything needed to score one inspection episode (filled by the runner from the bus)."""

    tier: str
    scenario: str
    seed: int
    cable: int
    tracer: str
    answer: str  # adapter | unsure | '' (no answer: see stop_reason, error)
    stop_reason: str
    final: AnswerScore | None  # the final answer or best guess (None: no look at all)
    first: AnswerScore | None  # the first look's adapter and path
    first_sure: bool = False
    looks: int = 0
    perturbations: int = 0
    confidence: float = 0.0
    doubts: str = ""
    wall_seconds: float = 0.0
    sim_seconds: float = 0.0
    error: str = ""

    def outcome(self) -> str:
        """'success', 'unsure', 'error', or the failure mode of the final answer."""
        if self.answer == "unsure":
            return "unsure"
        if self.answer != "adapter" or self.final is None:
            return "error"
        return "success" if self.final.success else self.final.mode

    def first_outcome(self) -> str:
        """'success', 'error' (no first look), or the first look's failure mode."""
        if self.first is None:
            return "error"
        return "success" if self.first.success else self.first.mode


@dataclass
class TierSummary:
    tier: str
    tracer: str
    trials: int
    first: dict[str, int] = field(default_factory=dict)  # first_outcome -> count
    final: dict[str, int] = field(default_factory=dict)  # outcome -> count
    looked_again: int = 0
    fixed: int = 0  # first look wrong, final answer right
    declined_wrong: int = 0  # first look wrong, final unsure (a wrong answer avoided)
    declined_right: int = 0  # first look right, final unsure (a right answer lost)
    broke: int = 0  # first look right, final answer wrong
    perturbations: int = 0
    wall_seconds: float = 0.0


def summarise(tier: str, tracer: str, results: Sequence[InspectResult]) -> TierSummary:
    s = TierSummary(tier, tracer, len(results))
    for r in results:
        f, o = r.first_outcome(), r.outcome()
        s.first[f] = s.first.get(f, 0) + 1
        s.final[o] = s.final.get(o, 0) + 1
        s.perturbations += r.perturbations
        s.wall_seconds += r.wall_seconds
        if r.looks > 1:
            s.looked_again += 1
        if f != "success" and o == "success":
            s.fixed += 1
        if f not in ("success", "error") and o == "unsure":
            s.declined_wrong += 1
        if f == "success" and o == "unsure":
            s.declined_right += 1
        if f == "success" and o in MODES:
            s.broke += 1
    return s


def _frac(k: int, n: int) -> str:
    return f"{k}/{n}"


def table(summaries: Sequence[TierSummary]) -> str:
    """The results beside appendix Table 7 (the paper's successes of 30 trials per tier)."""
    lines = [
        "| tier | tracer | trials | paper (of 30) | first look: success | (I) | (II) | (III) "
        "| final: success | unsure | (I) | (II) | (III) | no answer | looked again | fixed "
        "| wrong answer avoided | right answer lost | made wrong | perturbations | s per episode |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summaries:
        n = s.trials
        f, o = s.first, s.final
        lines.append(
            f"| {s.tier} | {s.tracer} | {n} | {PAPER[s.tracer][s.tier]}/30 "
            f"| {_frac(f.get('success', 0), n)} | {f.get('I', 0)} | {f.get('II', 0)} | {f.get('III', 0)} "
            f"| **{_frac(o.get('success', 0), n)}** | {o.get('unsure', 0)} "
            f"| {o.get('I', 0)} | {o.get('II', 0)} "
            f"| {o.get('III', 0)} | {o.get('error', 0)} | {s.looked_again} | {s.fixed} | {s.declined_wrong} "
            f"| {s.declined_right} | {s.broke} | {s.perturbations} | {s.wall_seconds / max(n, 1):.0f} |"
        )
    return "\n".join(lines)


def paper_note() -> str:
    pl, pa = PAPER_FAILURES["learned"], PAPER_FAILURES["analytic"]
    return (
        "Paper (appendix Table 7, 30 physical trials per tier): learned tracer 27, 23, 23 of 30, "
        f"failures over the 90 trials (I) {pl['I']}, (II) {pl['II']}, (III) {pl['III']}; analytic tracer "
        f"3, 2, 1 of 30, (I) {pa['I']}, (II) {pa['II']}, (III) {pa['III']}. The paper's tracer answers from "
        "one trace: compare its numbers with the *first look* columns; the *final* columns add the "
        "look-again, which may decline (*unsure*) instead of answering."
    )
