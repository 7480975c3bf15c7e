"""The untangling loop of appendix Figure 8 and 7.3.7, over the ports of :mod:`ltodo.policy.ports`.

Each iteration captures a frame and perceives it, then takes the first branch that applies:

1. **no start**: perception found no endpoint to trace from. Perturb the cable near the last endpoint
   seen (a seeded uniform draw in a 10 x 10 cm square) and look again.
2. **exit**: a trace left the image (the workspace), or one of its ends lies at the image border
   (where the cable runs out of view a border cut looks like an end, and a trace that stops
   there says "endpoint": cable out of view cannot be called unknotted). Exposure move at the exit
   point, dragging the cable towards the workspace centre.
3. **retrace**: a trace started to follow cable it had already traced (a dense knot confuses it), or
   ran out of steps. Partial cage-pinch dilation (5 cm) where it got lost, to loosen the knot.
4. **knot**: every trace is complete and topology finds a knot in one of the cables. Full cage-pinch
   dilation on its cage and pinch points.
5. **unclear**: the traces are complete but topology could not give a verdict or grasps. With both
   endpoints of the cable visible, endpoint separation (SGTM 2.0's reveal move); else a perturbation.
6. **no knot**: no cable is knotted. The first time, verify (the paper's verification step): one
   reveal move and a fresh perception pass must agree. When they do, stop: untangled.

Choices the appendix leaves open, taken from what the project measured with perfect perception
(``untangling-feasibility.md``): dilations of 12 cm (clean pulls; 20 cm tore the chain; with the
policy's own perception and virtual grippers 16 cm undid development overhand knots in fewer pulls,
but over the real stack 16 cm pulls pressed strands into each other by more than the cable's
radius, 5.3-5.4 mm, in 2 of 9 episodes, the integration test's scene among them: invalid), a fixed
*working end* (the cable is traced from the same end each time, so the cage stays between that end
and the pinch and the same tail keeps being drawn out of the knot), re-chosen as the end nearer the
knot when the knot type changes (two knots in series: the first one is gone), and about 12 actions.

When the robot refuses a grasp (unreachable, colliding) nothing moved: the policy tries the hand
turned half a turn, the other arm(s), then nearby points on the same cable, and says so in a
decision each time. If nothing on or near the chosen points can be reached, it drags the cable
point nearest them that can be reached towards the workspace centre (an exposure move), which
brings the tangle into reach.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from ltodo.policy.actions import (
    Action,
    CagePinchDilation,
    EndpointSeparation,
    ExposureMove,
    GraspPose,
    Perturbation,
)
from ltodo.policy.base import EpisodeReport, EpisodeSpec, EpisodeStop, Policy, Ports, register
from ltodo.policy.grasp_planning import GraspGeometry, GraspPlanner, alternatives
from ltodo.policy.ports import CableTopology, CableTrace, Frame, MotionOutcome, Traced


@dataclass(frozen=True)
class UntangleParameters:
    """Tunables of the loop. Distances in metres, times in seconds, pixels where said.

    Attributes:
        max_actions: actions (primitives that moved the robot) per episode.
        time_limit: wall-clock seconds per episode (perception, planning and motion).
        dilation_distance: full cage-pinch dilation (12 cm: see the module docs).
        partial_distance: partial dilation after a retrace (the appendix's 5 cm).
        perturb_half_width: half the side of the perturbation's random square (10 x 10 cm).
        exposure_pull: how far an exposure move drags the exit point towards the centre.
        workspace_centre: (x, y) the exposure move drags towards.
        working_end_radius: pixels within which a detected endpoint is the working end again.
        retrace_back: trace points between the two grasps of a partial dilation.
        into_reach_pull: how far a point next to an unreachable tangle is dragged towards the
            workspace centre, at most (both arms reach the centre; the sides only one each).
        min_grasp_separation: least distance between the two grasps of a dilation (the YuMi's
            gripper bases are 6 x 5 cm: with the fingers across the cable, two hands closer than
            about 6 cm collide).
        max_refusals: grasp alternatives tried per decision before falling back.
        same_end_radius: pixels within which two traces' ends are the same cable end (the
            shortened-trace check).
        border_margin: pixels from the image border within which a trace's end is where the cable
            leaves the view, not one of its ends (the exit branch).
        verify: run the verification reveal move before stopping.
        min_length_fraction: a trace shorter than this fraction of the longest trace of its cable
            has skipped cable; its "no knot" is not believed.
        separation_lift, separation_distance: the endpoint separation move.
    """

    max_actions: int = 12
    time_limit: float = 900.0
    dilation_distance: float = 0.12
    partial_distance: float = 0.05
    perturb_half_width: float = 0.05
    exposure_pull: float = 0.10
    workspace_centre: tuple[float, float] = (0.40, 0.0)
    working_end_radius: float = 60.0
    retrace_back: int = 12
    min_grasp_separation: float = 0.06
    into_reach_pull: float = 0.25
    max_refusals: int = 24
    border_margin: float = 12.0
    same_end_radius: float = 40.0
    verify: bool = True
    min_length_fraction: float = 0.8
    separation_lift: float = 0.15
    separation_distance: float = 0.2


@dataclass
class _Seen:
    """One perception pass and its analysis."""

    frame: Frame
    traced: Traced
    topologies: list[CableTopology | None]  # per trace, None when not analysed or refused
    errors: list[str]
    short: str = ""  # why the traces look incomplete against earlier ones ('' when they do not)


@register
class Untangle(Policy):
    """Appendix Figure 8, with grasp fallbacks, a working end and verification."""

    task = "untangle"
    default_actions = UntangleParameters.max_actions

    def __init__(
        self, params: UntangleParameters | None = None, geometry: GraspGeometry | None = None
    ) -> None:
        self.params = params or UntangleParameters()
        self.geometry = geometry or GraspGeometry()

    # --- the loop -----------------------------------------------------------------------------
    def run(self, ports: Ports, spec: EpisodeSpec) -> EpisodeReport:
        self._begin_episode(ports, spec, self.params.max_actions, self.params.time_limit)
        self.rng = np.random.default_rng(spec.seed)
        self.working_end: np.ndarray | None = None
        self.last_endpoint: np.ndarray | None = None
        self.knot_type = ""
        self.verifying = False
        self.lengths: list[tuple[np.ndarray, float]] = []  # (end pixel, trace length)
        try:
            while True:
                self._check_limits()
                self._iterate()
        except EpisodeStop as stop:
            return stop.report

    def _report_details(self) -> dict[str, str]:
        return {"knot_type_seen": self.knot_type}

    def _check_limits(self) -> None:
        if self.actions >= self.max_actions:
            self._finish(
                "failed", "action_limit", f"{self.actions} actions and the cable is not verified untangled"
            )
        if self.ports.clock() - self.t_start > self.time_limit:
            self._finish("failed", "time_limit", f"over {self.time_limit:.0f} s")

    def _iterate(self) -> None:
        self.step += 1
        t0 = self.ports.clock()
        seen = self._perceive()
        self.t_perceived = t0
        traced = seen.traced
        if len(traced.endpoints):
            self.last_endpoint = traced.endpoints[0].copy()
        traces = traced.traces
        if not traces:
            self._no_start(seen)
            return
        for tr in traces:
            if tr.termination == "edge" or self._at_border(seen.frame, tr.end):
                self._exit(seen, tr)
                return
            if self._at_border(seen.frame, tr.start):
                self._exit(seen, CableTrace(tr.path[::-1].copy(), "edge"))
                return
        for tr in traces:
            if tr.termination in ("retrace", "step_limit"):
                self._retrace(seen, tr)
                return
        knotted = [i for i, t in enumerate(seen.topologies) if t is not None and t.knotted]
        if knotted:
            self._knot(seen, knotted[0])
            return
        if any(t is None for t in seen.topologies):
            self._unclear(seen, "; ".join(seen.errors) or "no topology verdict")
            return
        self._no_knot(seen)

    # --- perception ---------------------------------------------------------------------------
    def _perceive(self, starts: np.ndarray | None = None) -> _Seen:
        clock = self.ports.clock
        t0 = clock()
        frame = self.ports.camera.capture()
        self.frame_stamp = frame.stamp
        t1 = clock()
        traced = self.ports.perception.trace(frame, starts)
        if starts is None and self.working_end is not None and traced.traces:
            # Keep tracing from the working end: if the cable's trace starts elsewhere but one of
            # the endpoints is the working end, trace again from it.
            near = self._near_working_end(traced)
            if near is not None and not self._starts_at(traced.traces, near):
                again = self.ports.perception.trace(frame, near.reshape(1, 2))
                if again.traces:
                    rest = [t for t in traced.traces if not self._same_cable(t, again.traces[0])]
                    traced = Traced([again.traces[0], *rest], traced.endpoints)
        t2 = clock()
        topologies: list[CableTopology | None] = []
        errors: list[str] = []
        if traced.traces and all(t.termination == "endpoint" for t in traced.traces):
            for i, tr in enumerate(traced.traces):
                others = [t for j, t in enumerate(traced.traces) if j != i]
                try:
                    topologies.append(self.ports.topology.analyze(frame, [tr, *others]))
                except ValueError as exc:  # the topology port's refusal
                    topologies.append(None)
                    errors.append(f"trace {i}: {exc}")
        else:
            topologies = [None] * len(traced.traces)
        seen = _Seen(frame, traced, topologies, errors, self._shortened(traced))
        self.seen = seen
        kinds = [t.knot_type if t is not None else "?" for t in topologies]
        self._decide(
            "observe",
            f"{len(traced.traces)} trace(s) ({', '.join(t.termination for t in traced.traces)}), "
            f"{len(traced.endpoints)} endpoint(s), knots {kinds}",
            traces=list(traced.traces),
            details={
                "endpoints": str(len(traced.endpoints)),
                # where the compute of a step goes: capture, tracing (with a re-trace from the
                # working end), topology of every complete trace
                "capture_s": f"{t1 - t0:.3f}",
                "trace_s": f"{t2 - t1:.3f}",
                "topology_s": f"{clock() - t2:.3f}",
            },
        )
        return seen

    def _near_working_end(self, traced: Traced) -> np.ndarray | None:
        cands = [t.start for t in traced.traces] + [t.end for t in traced.traces] + list(traced.endpoints)
        if not cands or self.working_end is None:
            return None
        d = [float(np.linalg.norm(c - self.working_end)) for c in cands]
        k = int(np.argmin(d))
        return np.asarray(cands[k]) if d[k] <= self.params.working_end_radius else None

    def _starts_at(self, traces: list[CableTrace], pixel: np.ndarray) -> bool:
        return any(float(np.linalg.norm(t.start - pixel)) <= self.params.working_end_radius for t in traces)

    @staticmethod
    def _same_cable(a: CableTrace, b: CableTrace, tol: float = 30.0) -> bool:
        """Two traces of one cable from opposite ends: each one's start is the other's end."""
        return bool(np.linalg.norm(a.start - b.end) < tol or np.linalg.norm(a.end - b.start) < tol)

    # --- branches -----------------------------------------------------------------------------
    def _no_start(self, seen: _Seen) -> None:
        where = self.last_endpoint
        if where is None:
            # Figure 8 perturbs near the last endpoint; with none ever seen there is no cable in view
            # to perturb, and grasping blindly would move the robot on nothing it perceived.
            self._finish(
                "failed", "no_cable", "no cable endpoint seen in the first frame; nothing to untangle"
            )
        planner = self._planner(seen.frame)
        offset = self._perturb_offset()
        path = np.asarray(where, dtype=float).reshape(1, 2)
        grasp = planner.pose(path, 0)
        self._act(
            "no_start",
            "no endpoint found to start a trace: perturb near the last endpoint seen and look again",
            (Perturbation(g, offset) for g in alternatives(grasp)),
        )

    def _at_border(self, frame: Frame, pixel: np.ndarray) -> bool:
        m = self.params.border_margin
        h, w = frame.rgb.shape[:2]
        x, y = float(pixel[0]), float(pixel[1])
        return x < m or y < m or x > w - 1 - m or y > h - 1 - m

    def _perturb_offset(self) -> tuple[float, float, float]:
        h = self.params.perturb_half_width
        dx, dy = self.rng.uniform(-h, h, 2)
        return (float(dx), float(dy), 0.0)

    def _exit(self, seen: _Seen, trace: CableTrace) -> None:
        planner = self._planner(seen.frame)
        path = trace.path
        # the last trace point is at the image border; grasp a little inside it
        i = max(len(path) - 1 - self.geometry.shift_step, 0)

        def candidates() -> Iterator[Action]:
            for j in planner.indices_near(path, i):
                first = planner.pose(path, j)
                for g in alternatives(first):
                    yield ExposureMove(g, self._towards_centre(g.position, self.params.exposure_pull))

        self._act("exit", "the trace leaves the workspace: exposure move at the exit point", candidates())

    def _towards_centre(self, p, distance: float) -> tuple[float, float, float]:
        c = np.array(self.params.workspace_centre, dtype=float)
        xy = np.array(p[:2], dtype=float)
        d = c - xy
        n = float(np.linalg.norm(d))
        step = d / n * min(distance, n) if n > 1e-9 else np.zeros(2)
        return (float(xy[0] + step[0]), float(xy[1] + step[1]), float(p[2]))

    def _retrace(self, seen: _Seen, trace: CableTrace) -> None:
        planner = self._planner(seen.frame)
        path = trace.path
        cage_i = max(len(path) - 1 - self.geometry.shift_step, 0)
        pinch_i = max(cage_i - self.params.retrace_back, 0)
        why = "retraces its own cable" if trace.termination == "retrace" else "ran out of steps"
        self._act(
            "retrace",
            f"the trace {why} inside a dense region: partial cage-pinch dilation "
            f"({self.params.partial_distance * 100:.0f} cm) there",
            self._dilations(planner, path, cage_i, pinch_i, self.params.partial_distance, partial=True),
        )

    def _knot(self, seen: _Seen, index: int) -> None:
        topo = seen.topologies[index]
        assert topo is not None
        trace = seen.traced.traces[index]
        changed = topo.knot_type != self.knot_type
        if self.working_end is None or changed:
            self.working_end = self._choose_working_end(trace, topo)
            if not np.allclose(self.working_end, trace.start):
                # the grasps are found along the trace from its start: trace from the working end
                self.knot_type = topo.knot_type
                self._decide(
                    "working_end",
                    f"knot {topo.knot_type}: the end nearer the knot becomes the working end; trace from it",
                    knot_type=topo.knot_type,
                )
                seen = self._perceive()
                traced = seen.traced
                if (
                    not traced.traces
                    or traced.traces[0].termination != "endpoint"
                    or seen.topologies[0] is None
                ):
                    return  # the next iteration takes the branch this view calls for
                if not seen.topologies[0].knotted:
                    return
                topo, trace = seen.topologies[0], traced.traces[0]
        self.knot_type = topo.knot_type
        self.verifying = False
        cage, pinch = topo.grasp("cage"), topo.grasp("pinch")
        if cage is None or pinch is None:
            self._unclear(seen, f"knot {topo.knot_type} but no cage and pinch points")
            return
        planner = self._planner(seen.frame)
        self._act(
            "knot",
            f"knot {topo.knot_type or '?'} ({topo.crossings} crossings): full cage-pinch dilation "
            f"({self.params.dilation_distance * 100:.0f} cm)",
            self._dilations(
                planner, trace.path, cage.trace_index, pinch.trace_index, self.params.dilation_distance
            ),
            knot_type=topo.knot_type,
            grasps=list(topo.grasps),
        )

    def _choose_working_end(self, trace: CableTrace, topo: CableTopology) -> np.ndarray:
        """The end nearer the knot along the cable (the knot's grasps mark where it is)."""
        idx = [g.trace_index for g in topo.grasps]
        if not idx:
            return trace.start.copy()
        mid = float(np.mean(idx))
        return trace.start.copy() if mid <= (len(trace.path) - 1) / 2 else trace.end.copy()

    def _unclear(self, seen: _Seen, why: str) -> None:
        traces = seen.traced.traces
        planner = self._planner(seen.frame)
        if traces and traces[0].termination == "endpoint":
            a, b = traces[0].start, traces[0].end
            self._act(
                "unclear",
                f"{why}; both endpoints visible: endpoint separation",
                self._separations(planner, a, b),
            )
            return
        where = self.last_endpoint if self.last_endpoint is not None else traces[0].start
        grasp = planner.pose(np.asarray(where).reshape(1, 2), 0)
        offset = self._perturb_offset()
        self._act(
            "unclear",
            f"{why}; perturb near an endpoint",
            (Perturbation(g, offset) for g in alternatives(grasp)),
        )

    def _no_knot(self, seen: _Seen) -> None:
        kinds = [t.knot_type for t in seen.topologies if t is not None]
        short = seen.short
        if short:
            rest = self._trace_the_rest(seen)
            if rest is None:
                self._unclear(seen, short)
                return
            tr, topo = rest
            others = [t for t in seen.traced.traces if not self._same_cable(t, tr)]
            self._decide(
                "retraced",
                f"{short}; traced again from another endpoint: "
                + (f"knot {topo.knot_type}" if topo.knotted else "complete, no knot"),
                traces=[tr],
                knot_type=topo.knot_type,
            )
            seen = _Seen(seen.frame, Traced([tr, *others], seen.traced.endpoints),
                         [topo, *([None] * len(others))], [])  # fmt: skip
            if topo.knotted:
                self._knot(seen, 0)
                return
            kinds = [topo.knot_type]
        if self.verifying and self.params.verify:
            # The verification pass also reads every cable from its other end: a tracer that
            # skipped a loop from one end rarely skips the same one from the other.
            for tr in seen.traced.traces:
                back = self.ports.perception.trace(seen.frame, tr.end.reshape(1, 2))
                if not back.traces or back.traces[0].termination != "endpoint":
                    continue
                others = [t for t in seen.traced.traces if t is not tr]
                try:
                    topo = self.ports.topology.analyze(seen.frame, [back.traces[0], *others])
                except ValueError:
                    continue
                if topo.knotted:
                    self._decide(
                        "verify",
                        f"traced from its other end the cable has a knot ({topo.knot_type}): not untangled",
                        traces=[back.traces[0]],
                        knot_type=topo.knot_type,
                    )
                    self.verifying = False
                    self._knot(_Seen(seen.frame, Traced([back.traces[0], *others], seen.traced.endpoints),
                                     [topo, *([None] * len(others))], []), 0)  # fmt: skip
                    return
        if not self.params.verify or self.verifying:
            self._finish(
                "succeeded",
                "untangled",
                f"no knot in {len(kinds)} cable(s) ({', '.join(kinds)})"
                + (", and the verification pass agrees" if self.verifying else ""),
                verified=self.verifying,
            )
        self.verifying = True
        planner = self._planner(seen.frame)
        tr = seen.traced.traces[0]
        outcome = self._act(
            "verify",
            "no knot found: verification reveal move (endpoint separation), then a fresh perception pass",
            self._separations(planner, tr.start, tr.end),
        )
        if outcome.status == "executor_lost":
            # the reveal move was cut short: the next look is not a verification pass
            self.verifying = False

    def _shortened(self, traced: Traced) -> str:
        """Why the traces look incomplete ('' when they do not): a cable's trace much shorter than
        the longest trace seen from either of its ends skipped cable (a loop, a knot, or it stopped
        at a false end inside the knot), so "no knot" cannot be trusted from it. A trace that runs
        along a longer one (a fragment traced from a false end) is a duplicate and not judged.
        Records the lengths for the next look."""
        why = ""
        complete = [t for t in traced.traces if t.termination == "endpoint"]
        for tr in complete:
            n = _length(tr.path)
            if _covered(tr, [t for t in complete if t is not tr and _length(t.path) > n]):
                continue
            r = self.params.same_end_radius
            longest = max(
                (
                    m
                    for p, m in self.lengths
                    if min(np.linalg.norm(p - tr.start), np.linalg.norm(p - tr.end)) <= r
                ),
                default=0.0,
            )
            self.lengths += [(tr.start.copy(), n), (tr.end.copy(), n)]
            if not why and longest and n < self.params.min_length_fraction * longest:
                why = f"a trace is {n:.0f} px, the cable's longest was {longest:.0f} px: cable was skipped"
        return why

    def _trace_the_rest(self, seen: _Seen) -> tuple[CableTrace, CableTopology] | None:
        """A trace looks short: trace again from each detected endpoint that no trace starts or
        ends at (the cable's other end, when the short trace stopped at a false one), and return
        the first complete trace as long as the cable was seen, with its topology."""
        r = self.params.same_end_radius
        ends = [p for t in seen.traced.traces for p in (t.start, t.end)]
        longest = max((m for _p, m in self.lengths), default=0.0)
        for e in seen.traced.endpoints:
            if any(float(np.linalg.norm(e - p)) <= r for p in ends):
                continue
            again = self.ports.perception.trace(seen.frame, np.asarray(e, float).reshape(1, 2))
            if not again.traces or again.traces[0].termination != "endpoint":
                continue
            tr = again.traces[0]
            if _length(tr.path) < self.params.min_length_fraction * longest:
                continue
            others = [t for t in seen.traced.traces if not self._same_cable(t, tr)]
            try:
                return tr, self.ports.topology.analyze(seen.frame, [tr, *others])
            except ValueError:
                continue
        return None

    # --- actions ------------------------------------------------------------------------------
    def _planner(self, frame: Frame) -> GraspPlanner:
        return GraspPlanner(frame.camera, frame.depth, self.geometry)

    def _dilations(
        self,
        planner: GraspPlanner,
        path: np.ndarray,
        cage_i: int,
        pinch_i: int,
        distance: float,
        partial: bool = False,
    ) -> Iterator[Action]:
        """Dilation candidates: the points as found (the pinch moved out along the cable until the
        two hands fit side by side), arms by side, hands turned, then the arms swapped; then nearby
        points on the cable, arms by side first (crossed arms rarely clear each other)."""
        pairs = []
        for ci in planner.indices_near(path, cage_i):
            for pi in planner.indices_near(path, pinch_i)[:2]:
                pi = self._apart(planner, path, ci, pi)
                if pi is not None and (ci, pi) not in pairs:
                    pairs.append((ci, pi))
        order = [(pair, swap) for pair in pairs[:1] for swap in (False, True)]
        order += [(pair, swap) for swap in (False, True) for pair in pairs[1:]]
        for (ci, pi), swap in order:
            cage, pinch = planner.pose(path, ci), planner.pose(path, pi)
            arms = ("left", "right") if cage.position[1] >= pinch.position[1] else ("right", "left")
            ca, pa = arms[::-1] if swap else arms
            for cflip in (False, True):
                for pflip in (False, True):
                    c, p = cage.with_arm(ca), pinch.with_arm(pa)
                    yield CagePinchDilation(
                        c.flipped() if cflip else c, p.flipped() if pflip else p, distance, partial
                    )

    def _apart(self, planner: GraspPlanner, path: np.ndarray, ci: int, pi: int) -> int | None:
        """The pinch index ``pi``, or the first one further from ``ci`` along the trace whose point
        is at least ``min_grasp_separation`` from the cage's (two grippers side by side need about
        that much room); None when the trace ends first."""
        step = 1 if pi >= ci else -1
        # positions only: planner.point, not pose (no grasp yaw, no finger clearance to work out)
        cage = planner.point(path[ci])[0][:2]
        j = pi
        while 0 <= j < len(path):
            if (
                float(np.linalg.norm(planner.point(path[j])[0][:2] - cage))
                >= self.params.min_grasp_separation
            ):
                return j
            j += step
        return None

    def _separations(self, planner: GraspPlanner, a: np.ndarray, b: np.ndarray) -> Iterator[Action]:
        path = np.vstack([a, b])
        ga, gb = planner.pose(path, 0), planner.pose(path, 1)
        left, right = (ga, gb) if ga.position[1] >= gb.position[1] else (gb, ga)
        for lf in (False, True):
            for rf in (False, True):
                lg, rg = left.with_arm("left"), right.with_arm("right")
                yield EndpointSeparation(
                    lg.flipped() if lf else lg,
                    rg.flipped() if rf else rg,
                    self.params.separation_lift,
                    self.params.separation_distance,
                )

    def _act(self, branch: str, reason: str, candidates: Iterable[Action], **kw) -> MotionOutcome:
        """Run the first candidate the robot accepts; say each refusal; fall back to dragging the
        cable into reach when none is accepted."""
        first: Action | None = None
        for tried, action in enumerate(candidates, start=1):
            first = first or action
            if tried > self.params.max_refusals:
                break
            outcome = self._run_primitive(
                branch,
                reason if tried == 1 else f"{reason} (alternative {tried})",
                action,
                self.t_perceived,  # compute per action: from this iteration's capture to the plan
                **kw,
            )
            if outcome.status != "refused":
                return outcome
            self._decide(
                "refused",
                f"{action.name} refused ({outcome.code}: {outcome.message}); trying another",
                action=action,
                outcome=outcome,
            )
        return self._into_reach(branch, first)

    def _into_reach(self, branch: str, first: Action | None) -> MotionOutcome:
        """Nothing near the chosen points could be grasped: drag the nearest reachable cable point
        towards the workspace centre, so the next view has the tangle in reach."""
        target = _grasp_of(first)
        frame_traces = self.seen.traced.traces
        if target is None or not frame_traces:
            self._finish("failed", "manipulation_failure", f"{branch}: no grasp could be planned")
        self._decide(
            "into_reach",
            f"{branch}: every grasp near the chosen points was refused; drag the cable into reach",
        )
        # Points along every trace, nearest the intended grasp first (by pixel distance on the image).
        frame = self.seen.frame
        planner = self._planner(frame)
        goal = frame.camera.project(np.array([target.position]))[0]
        cands: list[tuple[float, np.ndarray, int]] = []
        for tr in frame_traces:
            for i in range(0, len(tr.path), max(self.geometry.shift_step, 1) * 2):
                cands.append((float(np.linalg.norm(tr.path[i] - goal)), tr.path, i))
        cands.sort(key=lambda c: c[0])
        tried = 0
        for _dist, path, i in cands:
            if tried >= self.params.max_refusals:
                break
            g = planner.pose(path, i)
            for alt in list(alternatives(g))[::2]:  # each arm once, as planned
                tried += 1
                # drag the point (next to the tangle) to the workspace centre, where both arms reach
                action = ExposureMove(alt, self._towards_centre(alt.position, self.params.into_reach_pull))
                requested = self.ports.clock()
                outcome = self.ports.robot.run(action)
                if outcome.status == "refused":
                    if outcome.code == "STATE_MISMATCH":
                        self._refused_on_state(action, outcome)
                    # said like every other refusal, so a recording holds every robot answer
                    self._decide(
                        "refused",
                        f"{action.name} (into reach) refused ({outcome.code}: {outcome.message})",
                        action=action,
                        outcome=outcome,
                    )
                    continue
                # counted and said like every primitive; a failure ends the episode, a lost
                # executor is waited for and the next iteration looks afresh
                self._count(
                    action, outcome, requested + outcome.planning_seconds, self.t_perceived, " (into reach)"
                )
                return outcome
        self._finish(
            "failed", "unreachable", f"{branch}: no point of the cable near the grasp could be reached"
        )


def _dist(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)))


def _length(path: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def _covered(trace: CableTrace, others: list[CableTrace], tol: float = 6.0, fraction: float = 0.8) -> bool:
    """Whether ``fraction`` of the trace's points lie within ``tol`` px of one of ``others``."""
    from scipy.spatial import cKDTree

    for o in others:
        d, _ = cKDTree(o.path).query(trace.path)
        if float(np.mean(d <= tol)) >= fraction:
            return True
    return False


def _grasp_of(action: Action | None) -> GraspPose | None:
    if action is None:
        return None
    for name in ("cage", "grasp", "left"):
        g = getattr(action, name, None)
        if isinstance(g, GraspPose):
            return g
    return None
