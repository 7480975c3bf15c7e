"""Episodes run end to end over the bus and scored by the simulator's ground truth.

:func:`run_episode` is what ``ltodo episode`` and ``ltodo experiment untangle`` do for each trial:
load a seeded scenario (``ltodo/sim/scenario``), read its ground truth, ask the policy for an
episode (``ltodo/policy/episode``) while following its decisions (``ltodo/policy/decision``),
then read the ground truth again. The policy itself never sees ground truth; only this scorer
does. :func:`run_experiment` repeats it over a tier and writes the Table-10-shaped results to
``EXPERIMENTS.md`` (:mod:`ltodo.experiments.untangling` scores and formats);
:func:`run_inspect_experiment` does the same for inspection (:mod:`ltodo.experiments.inspection`).
Both are :func:`run_trials` with a per-trial scorer of their own.
"""

from __future__ import annotations

import functools
import json
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

from ltodo.experiments import inspection as I
from ltodo.experiments import untangling as U
from ltodo_msgs import common_pb2, policy_pb2, sim_pb2, trace_pb2
from services.runtime.bus import Bus, BusError

RESULTS = Path(__file__).resolve().parents[1] / "EXPERIMENTS.md"
HEADER = (
    "# Experiments\n\nWritten by `ltodo experiment untangle|inspect` (one section per tier, the latest run); "
    "do not edit by hand.\nScored by the simulator's ground truth, which the policy never reads.\n"
)


class ExperimentError(ValueError):
    """A request the runner refuses before anything moves (unknown tier, no cable, ...)."""


def _truth(bus: Bus) -> sim_pb2.GroundTruth:
    (reply,) = bus.query(
        "ltodo/sim/ground_truth", sim_pb2.GroundTruthRequest(), sim_pb2.GroundTruthReply, timeout=60
    )
    return reply.truth


def load_scenario(bus: Bus, scenario: str, seed: int) -> sim_pb2.ScenarioReply:
    """Load ``scenario`` / ``seed``; :class:`ExperimentError` for an unknown one or one with no cable."""
    try:
        (reply,) = bus.query(
            "ltodo/sim/scenario",
            sim_pb2.ScenarioRequest(name=scenario, seed=seed),
            sim_pb2.ScenarioReply,
            timeout=120,
        )
    except BusError as exc:
        raise ExperimentError(f"scenario {scenario!r} seed {seed}: {exc}") from exc
    if reply.error.code:
        raise ExperimentError(f"scenario {scenario!r} seed {seed}: {reply.error.message}")
    if reply.cable_count == 0:
        raise ExperimentError(f"scenario {scenario!r} seed {seed} has no cable: nothing to untangle")
    return reply


class EpisodeRunner:
    """Runs scored episodes on one bus; follows ``ltodo/policy/decision`` with one subscription."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self._lock = threading.Lock()
        self._decisions: list[policy_pb2.PolicyDecision] = []
        self.on_decision: Callable[[policy_pb2.PolicyDecision], None] | None = None
        bus.subscribe("ltodo/policy/decision", policy_pb2.PolicyDecision, self._got)

    def _got(self, msg: policy_pb2.PolicyDecision, _key: str) -> None:
        with self._lock:
            self._decisions.append(msg)
        if self.on_decision is not None:
            self.on_decision(msg)

    def _ask(
        self, request: policy_pb2.EpisodeRequest, timeout: float
    ) -> tuple[policy_pb2.EpisodeStatus, str, float, sim_pb2.GroundTruth, list[policy_pb2.PolicyDecision]]:
        """Ask the policy for the episode of ``request`` and wait for it: its status, the error
        said ('' when none), wall seconds, the ground truth after it and its decisions."""
        with self._lock:
            self._decisions = []
        t0 = time.monotonic()
        error = ""
        try:
            (status,) = self.bus.query(
                "ltodo/policy/episode", request, policy_pb2.EpisodeStatus, timeout=timeout
            )
        except BusError as exc:
            status = policy_pb2.EpisodeStatus(outcome=policy_pb2.EPISODE_OUTCOME_FAILED)
            error = str(exc)
        wall = time.monotonic() - t0
        if status.error.code:
            error = status.error.message
        end = _truth(self.bus)
        with self._lock:
            return status, error, wall, end, list(self._decisions)

    def run(
        self,
        tier: str,
        scenario: str,
        seed: int,
        max_actions: int,
        task: str = "untangle",
        timeout: float = 1200.0,
    ) -> tuple[U.EpisodeResult, policy_pb2.EpisodeStatus, list[policy_pb2.PolicyDecision]]:
        """One scored episode (see the module docs)."""
        if max_actions < 1:
            raise ExperimentError(f"an episode needs at least one action, got max_actions={max_actions}")
        bus = self.bus
        load_scenario(bus, scenario, seed)
        start = _truth(bus)
        request = policy_pb2.EpisodeRequest(task=task, scenario=scenario, seed=seed, max_actions=max_actions)
        status, error, wall, end, decisions = self._ask(request, timeout)
        details = {kv.key: kv.value for kv in status.details}
        h = end.health
        result = U.EpisodeResult(
            tier=tier,
            scenario=scenario,
            seed=seed,
            initial_types=[c.knot_type for c in start.cables],
            final_types=[c.knot_type for c in end.cables],
            health=U.Health(
                max_joint_gap=h.max_joint_gap,
                max_penetration=h.max_penetration,
                max_cage_offset=h.max_cage_offset,
                cable_off_table=h.cable_off_table,
                cable_on_robot=h.cable_on_robot,
                grasps_missed=h.grasps_missed,
                grasps_made=h.grasps_made,
            ),
            stop_reason=details.get("reason", "error"),
            verified=details.get("verified") == "true",
            actions=status.actions,
            sim_seconds=(end.header.stamp_ns - start.header.stamp_ns) / 1e9,
            wall_seconds=wall,
            compute_seconds=[float(x) for x in details.get("compute_seconds", "").split(",") if x],
            error=error,
        )
        return result, status, decisions


def true_cables(truth: sim_pb2.GroundTruth) -> list[I.TrueCable]:
    """The scorer's view of each cable: centreline pixels and adapter pixel (None: none)."""
    return [
        I.TrueCable(
            np.array([(p.x, p.y) for p in c.pixels]).reshape(-1, 2),
            np.array([c.adapter_pixel.x, c.adapter_pixel.y]) if c.HasField("adapter_pixel") else None,
        )
        for c in truth.cables
    ]


def _pixel(text: str) -> np.ndarray | None:
    return np.array([float(v) for v in text.split(",")]) if text else None


def _path(text: str) -> np.ndarray:
    return np.array([[float(v) for v in q.split(",")] for q in text.split(";") if q]).reshape(-1, 2)


class InspectRunner(EpisodeRunner):
    """Runs scored inspection episodes (task ``inspect``)."""

    def inspect(
        self,
        tier: str,
        seed: int,
        tracer: str = "learned",
        max_actions: int = 2,
        timeout: float = 1200.0,
    ) -> tuple[I.InspectResult, policy_pb2.EpisodeStatus, list[policy_pb2.PolicyDecision]]:
        """Load the tier's scene for ``seed``, ask the policy which adapter the cable of interest
        (see :mod:`ltodo.experiments.inspection`) reaches, from its free end's pixel, and score it."""
        if max_actions < 1:
            raise ExperimentError(f"an episode needs at least one action, got max_actions={max_actions}")
        if tracer not in I.TRACERS:
            raise ExperimentError(f"tracer must be one of {', '.join(I.TRACERS)}, got {tracer!r}")
        scenario = I.scenario_for(tier)
        bus = self.bus
        load_scenario(bus, scenario, seed)
        start = _truth(bus)
        cable = I.cable_for(seed, len(start.cables))
        if not start.cables[cable].HasField("adapter_pixel"):
            raise ExperimentError(f"{scenario} seed {seed}: cable {cable} has no adapter to find")
        plug = start.cables[cable].endpoint_b
        kind = {"learned": trace_pb2.TRACER_KIND_LEARNED, "analytic": trace_pb2.TRACER_KIND_ANALYTIC}[tracer]
        request = policy_pb2.EpisodeRequest(
            task="inspect",
            scenario=scenario,
            seed=seed,
            max_actions=max_actions,
            plug_pixel=common_pb2.Vector2(x=plug.x, y=plug.y),
            tracer=kind,
        )
        status, error, wall, end, decisions = self._ask(request, timeout)
        details = {kv.key: kv.value for kv in status.details}
        final = first = None
        if "path" in details:
            final = I.score_answer(
                _pixel(details.get("adapter_pixel", "")), _path(details["path"]), true_cables(end), cable
            )
        looks = [d for d in decisions if d.branch == "look" and d.traces]
        if looks:
            d0 = looks[0]
            path0 = np.array([(p.pixel.x, p.pixel.y) for p in d0.traces[0].points]).reshape(-1, 2)
            kv = {k.key: k.value for k in d0.details}
            first = I.score_answer(_pixel(kv.get("adapter_pixel", "")), path0, true_cables(start), cable)
        result = I.InspectResult(
            tier=tier,
            scenario=scenario,
            seed=seed,
            cable=cable,
            tracer=tracer,
            answer=details.get("answer", ""),
            stop_reason=details.get("reason", "error"),
            final=final,
            first=first,
            first_sure=details.get("first_sure") == "true",
            looks=int(details.get("looks", len(looks)) or 0),
            perturbations=int(details.get("perturbations", status.actions) or 0),
            confidence=float(details.get("confidence", 0) or 0),
            doubts=details.get("doubts", ""),
            wall_seconds=wall,
            sim_seconds=(end.header.stamp_ns - start.header.stamp_ns) / 1e9,
            error=error,
        )
        return result, status, decisions


class DemoRunner(EpisodeRunner):
    """Roll-outs of a demonstration (task ``demo``), scored by the simulator's ground truth."""

    def run_demo(
        self, scenario: str, seed: int, demo_json: str, max_actions: int = 10, timeout: float = 1200.0
    ) -> tuple[DemoResult, policy_pb2.EpisodeStatus, list[policy_pb2.PolicyDecision]]:
        """Load ``scenario`` / ``seed`` and roll the demonstration (a demo file's text) out on it
        (task ``demo``), from cable 0's free end (its last centreline point, given as the plug
        pixel, as a person pointing at the cable of interest would); the ground truth's knot type
        of cable 0 at the start and the end, and the scene's health, say how it went."""
        if max_actions < 1:
            raise ExperimentError(f"an episode needs at least one action, got max_actions={max_actions}")
        bus = self.bus
        load_scenario(bus, scenario, seed)
        start = _truth(bus)
        plug = start.cables[0].endpoint_b
        request = policy_pb2.EpisodeRequest(
            task="demo",
            scenario=scenario,
            seed=seed,
            max_actions=max_actions,
            plug_pixel=common_pb2.Vector2(x=plug.x, y=plug.y),
            demo_json=demo_json,
        )
        status, error, wall, end, decisions = self._ask(request, timeout)
        details = {kv.key: kv.value for kv in status.details}
        result = DemoResult(
            scenario=scenario,
            seed=seed,
            initial_type=start.cables[0].knot_type,
            final_type=end.cables[0].knot_type,
            perceived_type=details.get("knot_type", ""),
            actions=int(status.actions),
            stop_reason=details.get("reason", "error"),
            max_joint_gap=end.health.max_joint_gap,
            wall_seconds=wall,
            sim_seconds=(end.header.stamp_ns - start.header.stamp_ns) / 1e9,
            error=error,
        )
        return result, status, decisions


@dataclass
class DemoResult:
    """One demo roll-out (:meth:`EpisodeRunner.run_demo`): cable 0's true knot type before and
    after, what the policy perceived at the end, and how the episode ended."""

    scenario: str
    seed: int
    initial_type: str
    final_type: str
    perceived_type: str
    actions: int
    stop_reason: str
    max_joint_gap: float
    wall_seconds: float
    sim_seconds: float
    error: str = ""


def describe(d: policy_pb2.PolicyDecision) -> str:
    """One line for a decision, as ``ltodo episode`` prints them."""
    prim = d.command.WhichOneof("primitive") if d.HasField("command") else None
    extra = f" -> {prim}" if prim and d.branch not in ("outcome", "refused") else ""
    return f"[{d.step:>2} | {d.actions:>2} actions] {d.branch:<11} {d.reason}{extra}"


def episode_rows(results: list[U.EpisodeResult]) -> str:
    lines = [
        "| scenario | seed | at start | at end | actions | policy stopped | verified | mode | note |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        s = U.score(r)
        lines.append(
            f"| {r.scenario} | {r.seed} | {', '.join(r.initial_types)} | {', '.join(r.final_types)} "
            f"| {r.actions} "
            f"| {r.stop_reason} | {'yes' if r.verified else 'no'} | {s.mode or '-'} | {s.note} |"
        )
    return "\n".join(lines)


def code_version() -> str:
    """The commit the running code comes from, ``+dirty`` with uncommitted changes (taken when a
    run starts: the results file is written at its end, when HEAD may have moved on)."""
    import subprocess

    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=root, check=True
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True, cwd=root
        )
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def write_results(
    tier: str,
    summary: U.TierSummary,
    results: list[U.EpisodeResult],
    argv: str,
    path: Path = RESULTS,
    code: str = "",
) -> None:
    """The tier's section of EXPERIMENTS.md (one per tier, the latest run)."""
    _write_section(
        f"untangle-{tier}",
        f"Untangling, tier {tier} ({', '.join(U.TIERS[tier])})",
        argv,
        code,
        f"{U.table([summary])}\n\n<details><summary>episodes</summary>\n\n{episode_rows(results)}\n\n"
        "</details>\n",
        path,
    )


def _write_section(key: str, heading: str, argv: str, code: str, content: str, path: Path) -> None:
    """Section ``key`` of the results file: ``heading``, the command and the commit it ran from,
    then ``content``. Shared by both kinds of experiment so their sections read alike; a missing
    file is started with :data:`HEADER`."""
    from benchmarks.results import write_section

    commit = code or code_version()
    body = f"### {heading}\n\n`{argv}` (code: commit {commit} when the run started)\n\n{content}"
    if not path.exists():
        path.write_text(HEADER)
    write_section(key, body, path=path, mirror=None)


R = TypeVar("R")


@dataclass(frozen=True)
class Trial(Generic[R]):
    """One finished trial, as a per-trial scorer hands it to :func:`run_trials`."""

    result: R
    line: str  # the trial's line on the terminal
    record: dict[str, Any]  # the trial's line in the jsonl file


def run_trials(
    tiers: Mapping[str, object],
    tier: str,
    trials: int,
    seed: int,
    scorer: Callable[[], Callable[[int, int], Trial[R]]],
    desc: str,
    tally: Callable[[list[R]], str],
    progress: bool = True,
    jsonl: Path | None = None,
    json_default: Callable[[Any], Any] | None = None,
) -> list[R]:
    """``trials`` seeded trials of ``tier`` (a key of ``tiers``), one at a time: what untangling
    and inspection experiments share, so both check, show and keep their trials the same way.

    ``scorer()`` is called once, after the checks (a refused request builds nothing, subscribes to
    nothing), and gives the per-trial function ``(k, seed + k) -> Trial``. A progress bar (``desc``,
    with ``tally(results so far)``) shows on a terminal, else each trial's line is printed; with
    ``jsonl`` each trial's record is appended as soon as it ends (``json_default`` as
    :func:`json.dumps`'s ``default``), so an interrupted run keeps the trials it finished.
    """
    if tier not in tiers:
        raise ExperimentError(f"unknown tier {tier!r}; tiers: {', '.join(tiers)}")
    if trials < 1:
        raise ExperimentError(f"trials must be >= 1, got {trials}")
    from tqdm import tqdm

    score = scorer()
    results: list[R] = []
    bar = tqdm(range(trials), desc=desc, unit="episode", disable=not (progress and sys.stderr.isatty()))
    for k in bar:
        trial = score(k, seed + k)
        results.append(trial.result)
        bar.set_postfix_str(tally(results))
        if bar.disable:
            print(trial.line, flush=True)
        else:
            tqdm.write(trial.line)
        if jsonl is not None:
            with jsonl.open("a") as f:
                f.write(json.dumps(trial.record, default=json_default) + "\n")
    return results


def _untangle_scorer(bus: Bus, tier: str, max_actions: int) -> Callable[[int, int], Trial[U.EpisodeResult]]:
    """Trial ``k`` of an untangling run: an episode of the tier's ``k``-th scenario."""
    runner = EpisodeRunner(bus)

    def trial(k: int, seed: int) -> Trial[U.EpisodeResult]:
        scenario = U.scenario_for(tier, k)
        result, _status, decisions = runner.run(tier, scenario, seed, max_actions)
        s = U.score(result)
        line = (
            f"{tier} {scenario} seed {seed}: {', '.join(result.initial_types)} -> "
            f"{', '.join(result.final_types)}, {result.actions} actions, {result.stop_reason}, "
            f"mode {s.mode or '-'} ({s.note}), {result.wall_seconds:.0f} s"
        )
        return Trial(result, line, {**asdict(result), "score": asdict(s), "decisions": len(decisions)})

    return trial


def run_experiment(
    bus: Bus,
    tier: str,
    trials: int,
    seed: int,
    max_actions: int,
    progress: bool = True,
    jsonl: Path | None = None,
) -> tuple[U.TierSummary, list[U.EpisodeResult]]:
    """``trials`` seeded episodes of ``tier`` (seeds ``seed .. seed + trials - 1``)."""
    results = run_trials(
        U.TIERS,
        tier,
        trials,
        seed,
        functools.partial(_untangle_scorer, bus, tier, max_actions),
        desc=f"untangle {tier}",
        tally=lambda rs: f"first knot {sum(U.score(r).first_knot for r in rs)}/{len(rs)}",
        progress=progress,
        jsonl=jsonl,
    )
    return U.summarise(tier, results), results


def inspect_rows(results: list[I.InspectResult]) -> str:
    lines = [
        "| scenario | seed | cable | first look | final | answer | looks | perturbations | doubts per look "
        "| confidence | off path / skipped | s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        f = r.final
        lines.append(
            f"| {r.scenario} | {r.seed} | {r.cable} | {r.first_outcome()} | {r.outcome()} "
            f"| {r.answer or r.stop_reason} | {r.looks} | {r.perturbations} | {r.doubts or '-'} "
            f"| {r.confidence:.2f} | "
            + (f"{f.off_fraction:.2f} / {f.skipped_fraction:.2f}" if f else "-")
            + f" | {r.wall_seconds:.0f} |"
        )
    return "\n".join(lines)


def write_inspect_results(
    summary: I.TierSummary,
    results: list[I.InspectResult],
    argv: str,
    path: Path = RESULTS,
    code: str = "",
) -> None:
    """The tier's section of EXPERIMENTS.md (one per tier and tracer, the latest run)."""
    t = summary.tier
    _write_section(
        f"inspect-{t}-{summary.tracer}",
        f"Inspection, tier {t} ({I.TIERS[t]}), {summary.tracer} tracer",
        argv,
        code,
        f"{I.table([summary])}\n\n{I.paper_note()}\n\n"
        f"Wrong path: more than {I.WRONG_FRACTION:.0%} of the path farther than {I.PATH_TOL:.0f} px from the "
        f"true centreline, or more than {I.WRONG_FRACTION:.0%} of the centreline farther than "
        f"{I.COVER_TOL:.0f} px from the path.\n\n"
        f"<details><summary>episodes</summary>\n\n{inspect_rows(results)}\n\n</details>\n",
        path,
    )


def _inspect_scorer(
    bus: Bus, tier: str, tracer: str, max_actions: int
) -> Callable[[int, int], Trial[I.InspectResult]]:
    """Trial ``k`` of an inspection run: the tier's one scenario, scenario seed ``seed + k``."""
    runner = InspectRunner(bus)

    def trial(_k: int, seed: int) -> Trial[I.InspectResult]:
        result, _status, decisions = runner.inspect(tier, seed, tracer, max_actions)
        line = (
            f"{tier} {result.scenario} seed {result.seed} cable {result.cable} ({tracer}): first look "
            f"{result.first_outcome()}, final {result.outcome()} ({result.answer or result.stop_reason}), "
            f"{result.looks} look(s), {result.perturbations} perturbation(s), doubts {result.doubts or '-'}, "
            f"{result.wall_seconds:.0f} s" + (f", error: {result.error}" if result.error else "")
        )
        return Trial(result, line, {**asdict(result), "decisions": len(decisions)})

    return trial


def run_inspect_experiment(
    bus: Bus,
    tier: str,
    trials: int,
    seed: int,
    tracer: str = "learned",
    max_actions: int = 2,
    progress: bool = True,
    jsonl: Path | None = None,
) -> tuple[I.TierSummary, list[I.InspectResult]]:
    """``trials`` seeded inspections of ``tier`` (seeds ``seed .. seed + trials - 1``), one at a time."""
    results = run_trials(
        I.TIERS,
        tier,
        trials,
        seed,
        functools.partial(_inspect_scorer, bus, tier, tracer, max_actions),
        desc=f"inspect {tier} {tracer}",
        tally=lambda rs: f"success {sum(r.outcome() == 'success' for r in rs)}/{len(rs)}",
        progress=progress,
        jsonl=jsonl,
        json_default=float,  # numpy numbers in the answer scores
    )
    return I.summarise(tier, tracer, results), results
