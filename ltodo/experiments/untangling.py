"""Untangling experiments scored like appendix Table 10: tiers, per-episode scores, the table.

Tiers are drawn from the simulator's scenario tiers as they are (so the results stand beside the
perception benchmarks): D1 = ``overhand`` and ``figure8`` alternating (one knot), D2 =
``knot_distractors`` (one knot among trivial loops and other cables, which must be left alone),
D3 = ``two_knots`` (two knots in series).

An episode is scored from what the simulator's ground truth says at its start and end (knot type of
each cable closed above everything, the physics checks of the whole episode) and from what the
policy said (its stop reason). The policy never sees any of it. A knot counts as undone only when
the final ground truth says so, in a physically valid episode.

Failure modes, as appendix 7.1.5 numbers them, assigned first match in this order:
invalid physics (chain torn, cage escaped, strands through each other; not one of the paper's
modes, counted apart) -> (3) cable left the workspace -> (4) cable draped on the robot -> (5) false
termination (the policy stopped saying untangled with a knot left) -> (1) the actions made a more
complex knot (more crossings than at the start, or a distractor knotted) -> (6) manipulation
failure (a motion failed, or nothing near the grasp could be reached) -> (2) missed grasps (at
least one gripper closing in three found no cable) -> (7) timeout (action or time limit).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

TIERS: dict[str, tuple[str, ...]] = {
    "D1": ("overhand", "figure8"),
    "D2": ("knot_distractors",),
    "D3": ("two_knots",),
}

# Physical validity limits (issue 15): a chain joint gap over 10 mm, a cage centre further from the
# cable axis than its bars (cable radius 5 mm + 6 mm gap + 3 mm bar), strands overlapping by more
# than the 5 mm radius.
MAX_JOINT_GAP = 0.010
MAX_CAGE_OFFSET = 0.014
MAX_PENETRATION = 0.005

MODES = {
    "1": "complex knot",
    "2": "missed grasp",
    "3": "fell off workspace",
    "4": "draped on robot",
    "5": "false termination",
    "6": "manipulation failure",
    "7": "timeout",
}

# Appendix Table 10, 15 trials per tier: knots undone (first, second on D3) and what the paper says.
PAPER = {
    "LTODO": {"D1": 12, "D2": 11, "D3": 14, "D3 second": 6},
    "SGTM 2.0": {"D1": 11, "D2": 6, "D3": 9, "D3 second": None},
}
PAPER_TRIALS = 15


class UnknownTier(ValueError):
    """The tier is not one of :data:`TIERS`."""


def scenario_for(tier: str, trial: int) -> str:
    """The scenario of ``trial`` (0-based) in ``tier``; D1 alternates overhand and figure8."""
    if tier not in TIERS:
        raise UnknownTier(f"unknown tier {tier!r}; tiers: {', '.join(TIERS)}")
    names = TIERS[tier]
    return names[trial % len(names)]


def knot_components(knot_type: str) -> int:
    """Prime knots in a connected sum by name: ``0_1`` 0, ``3_1`` 1, ``3_1#4_1`` 2."""
    if not knot_type or knot_type == "0_1":
        return 0
    return len([p for p in knot_type.split("#") if p and p != "0_1"])


def crossing_number(knot_type: str) -> int:
    """Sum of the Rolfsen crossing numbers (``3_1#4_1`` -> 7); unknown names count 99."""
    total = 0
    for part in knot_type.split("#"):
        if not part or part == "0_1":
            continue
        head = part.split("_")[0]
        total += int(head) if head.isdigit() else 99
    return total


@dataclass
class Health:
    """The simulator's physics checks over an episode (``SceneHealth``)."""

    max_joint_gap: float = 0.0
    max_penetration: float = 0.0
    max_cage_offset: float = 0.0
    cable_off_table: bool = False
    cable_on_robot: bool = False
    grasps_missed: int = 0
    grasps_made: int = 0

    def invalid(self) -> str:
        """Why the episode is not physically valid ('' when it is)."""
        why = []
        if self.max_joint_gap > MAX_JOINT_GAP:
            why.append(f"joint gap {self.max_joint_gap * 1000:.1f} mm")
        if self.max_cage_offset > MAX_CAGE_OFFSET:
            why.append(f"cage {self.max_cage_offset * 1000:.1f} mm off the cable")
        if self.max_penetration > MAX_PENETRATION:
            why.append(f"strands overlap {self.max_penetration * 1000:.1f} mm")
        return ", ".join(why)


@dataclass
class EpisodeResult:
    """Everything needed to score one episode."""

    tier: str
    scenario: str
    seed: int
    initial_types: list[str]  # per cable, ground truth at the start
    final_types: list[str]  # per cable, ground truth at the end
    health: Health
    stop_reason: str  # the policy's (untangled, action_limit, ...)
    verified: bool
    actions: int
    sim_seconds: float
    wall_seconds: float
    compute_seconds: list[float] = field(default_factory=list)
    error: str = ""  # the episode could not run (a service failed)


@dataclass
class EpisodeScore:
    knots_at_start: int
    knots_undone: int
    first_knot: bool
    second_knot: bool
    false_termination: bool
    mode: str  # "" (success), "invalid", or "1".."7"
    note: str


def score(r: EpisodeResult) -> EpisodeScore:
    """Score one episode from ground truth at its start and end (see the module docs)."""
    start = [knot_components(t) for t in r.initial_types]
    end = [knot_components(t) for t in r.final_types]
    knotted = [i for i, k in enumerate(start) if k > 0]
    before = sum(start[i] for i in knotted)
    invalid = r.health.invalid()
    undone = 0 if invalid or r.error else max(before - sum(end[i] for i in knotted), 0)
    all_done = not invalid and not r.error and all(k == 0 for k in end)
    first = undone >= 1
    second = before >= 2 and undone >= 2
    stopped_untangled = r.stop_reason == "untangled"
    false_term = stopped_untangled and any(k > 0 for k in end)
    more_complex = any(
        crossing_number(r.final_types[i]) > crossing_number(r.initial_types[i]) for i in range(len(end))
    )
    if all_done and stopped_untangled:
        mode, note = "", "untangled"
    elif r.error:
        mode, note = "6", f"episode error: {r.error}"
    elif invalid:
        mode, note = "invalid", invalid
    elif r.health.cable_off_table:
        mode, note = "3", "a cable left the workspace"
    elif r.health.cable_on_robot:
        mode, note = "4", "a cable rests on the robot"
    elif false_term:
        mode, note = "5", f"stopped as untangled with {r.final_types} left"
    elif more_complex:
        mode, note = "1", f"{r.initial_types} became {r.final_types}"
    elif r.stop_reason in ("manipulation_failure", "unreachable", "no_cable"):
        mode, note = "6", r.stop_reason
    elif r.health.grasps_made + r.health.grasps_missed and 3 * r.health.grasps_missed >= (
        r.health.grasps_made + r.health.grasps_missed
    ):
        mode, note = (
            "2",
            f"{r.health.grasps_missed} of {r.health.grasps_made + r.health.grasps_missed} grasps missed",
        )
    elif all_done:
        # untied, but the policy did not stop saying so (it ran out of actions or time)
        mode, note = "7", f"untied but not recognised before the {r.stop_reason}"
    else:
        mode, note = "7", r.stop_reason
    return EpisodeScore(before, undone, first, second, false_term, mode, note)


def _median(xs: Sequence[float]) -> float:
    s = sorted(xs)
    if not s:
        return float("nan")
    m = len(s) // 2
    return s[m] if len(s) % 2 else (s[m - 1] + s[m]) / 2


@dataclass
class TierSummary:
    tier: str
    trials: int
    first: int
    second: int | None
    verified: int
    false_terminations: int
    actions_per_knot: float
    sim_minutes_per_knot: float
    compute_median: float
    compute_p90: float
    modes: dict[str, int]
    episodes_per_hour: float


def summarise(tier: str, results: Sequence[EpisodeResult]) -> TierSummary:
    scores = [score(r) for r in results]
    undone = sum(s.knots_undone for s in scores)
    actions = sum(r.actions for r in results)
    sim = sum(r.sim_seconds for r in results)
    compute = [c for r in results for c in r.compute_seconds]
    modes = {k: 0 for k in [*MODES, "invalid"]}
    for s in scores:
        if s.mode:
            modes[s.mode] += 1
    wall = sum(r.wall_seconds for r in results)
    p90 = sorted(compute)[int(0.9 * (len(compute) - 1))] if compute else float("nan")
    return TierSummary(
        tier=tier,
        trials=len(results),
        first=sum(s.first_knot for s in scores),
        second=sum(s.second_knot for s in scores) if tier == "D3" else None,
        verified=sum(r.verified for r in results),
        false_terminations=sum(s.false_termination for s in scores),
        actions_per_knot=actions / undone if undone else float("nan"),
        sim_minutes_per_knot=sim / 60 / undone if undone else float("nan"),
        compute_median=_median(compute),
        compute_p90=p90,
        modes=modes,
        episodes_per_hour=3600 * len(results) / wall if wall > 0 else float("nan"),
    )


def _pct(n: int, d: int) -> str:
    return f"{n}/{d} ({100 * n / d:.0f} %)" if d else "-"


def table(summaries: Sequence[TierSummary]) -> str:
    """Markdown: our tiers beside the paper's LTODO and SGTM 2.0 (15 physical trials per tier)."""
    lines = [
        "| tier | trials | first knot | second knot (D3) | verified | false terminations | actions / knot "
        "| sim. min / knot | compute / action, median (p90) | episodes / h | paper LTODO first (second) "
        "| paper SGTM 2.0 first |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summaries:
        ours_second = _pct(s.second, s.trials) if s.second is not None else "-"
        lt = PAPER["LTODO"][s.tier]
        sg = PAPER["SGTM 2.0"][s.tier]
        lt_second = f" ({PAPER['LTODO']['D3 second']}/15)" if s.tier == "D3" else ""
        lines.append(
            f"| {s.tier} | {s.trials} | {_pct(s.first, s.trials)} | {ours_second} "
            f"| {_pct(s.verified, s.trials)} "
            f"| {s.false_terminations} | {s.actions_per_knot:.1f} | {s.sim_minutes_per_knot:.2f} "
            f"| {s.compute_median:.2f} s ({s.compute_p90:.2f} s) | {s.episodes_per_hour:.1f} "
            f"| {lt}/{PAPER_TRIALS}{lt_second} | {sg}/{PAPER_TRIALS} |"
        )
    lines += [
        "",
        "| tier | " + " | ".join(f"({k}) {v}" for k, v in MODES.items()) + " | invalid physics |",
        "|---|" + "---|" * (len(MODES) + 1),
    ]
    for s in summaries:
        lines.append(f"| {s.tier} | " + " | ".join(str(s.modes[k]) for k in [*MODES, "invalid"]) + " |")
    return "\n".join(lines)
