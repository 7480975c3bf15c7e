"""Multi-cable inspection (appendix 7.1.2): which adapter does the cable of this plug reach?

The request names the cable of interest by the pixel of its free end (its "plug") in the camera's
image, as a user pointing at it in a captured frame would. Each *look* captures a frame, traces
every cable from the detected free ends (perception's port), takes the trace that starts at the
plug and finds the adapters in the frame (:mod:`ltodo.perception.adapters`). The answer is the
adapter at the end of that trace, with the path and a confidence.

Beyond the paper, the policy does not answer from a trace it has measurable reasons to doubt. A
look is *unsure* when any of these holds (each names the trace index where it happened):

- **stopped**: the trace stopped short of any adapter (it retraced, ran out of steps, left the image);
- **no adapter**: it ended at an endpoint away from every adapter (every cable here ends in one, so
  it went astray);
- **low confidence**: a step's confidence is below ``min_confidence``;
- **jump**: a step is much longer than the trace's median step (it leapt across to another strand);
- **shared adapter**: another cable's trace ends at the same adapter (one of the two is wrong);
- **no way back**: traced back from its end, the cable does not lead to the plug again.

Then the robot perturbs the cable there (pinches it a little before the doubtful point, on the
part already traced with confidence, and moves it across its own direction) and looks again, up
to ``max_looks`` looks and the action budget. When the doubt remains, it answers *unsure* (with
its best guess, said as such) rather than an adapter it cannot stand behind.

The answer is published as decisions (``look``, ``unsure``, ``perturb``, ``answer``) and in the
report's details (``answer``, ``adapter_pixel``, ``adapter_colour``, ``confidence``, ``looks``,
``perturbations``, ``doubts``, and the first look's guess ``first_adapter_pixel``, so a scorer can
say what looking again changed). The policy never reads ground truth.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import NoReturn

import numpy as np

from ltodo.perception.adapters import Adapter, AdapterParams, find_adapters
from ltodo.policy.actions import Perturbation
from ltodo.policy.base import EpisodeReport, EpisodeSpec, EpisodeStop, Policy, Ports, register
from ltodo.policy.grasp_planning import GraspGeometry, GraspPlanner, alternatives
from ltodo.policy.ports import CableTrace, Frame, Traced


@dataclass(frozen=True)
class InspectParameters:
    """Tunables. Pixels of the camera image unless said; metres for motions.

    Attributes:
        max_actions: perturbations per episode (the look-again budget in robot moves).
        max_looks: perception passes per episode (so at most ``max_looks - 1`` looks again).
        time_limit: wall-clock seconds per episode.
        plug_radius: a detected free end this close to the requested plug is the plug.
        follow_radius: after a perturbation the plug is the detected free end nearest where it was,
            within this (the move may drag it a little).
        adapter_radius: a trace ending this close to an adapter's centre reaches it (the plugged
            end is about half a box length, 18 mm, from the centre, and a trace may stop a little
            short of it).
        min_confidence: a step below this confidence is a doubt.
        skip_points: first trace points whose confidence is not judged (the start, its snap).
        box_margin: trace points this close to the answered adapter's centre are not judged either
            (the cable enters the box there; a trace that reached it may even retrace into it).
        jump_factor: a step longer than this times the median step is a jump.
        check_back: trace back from the end to the plug (one more trace per look).
        back_offset: arc length (px) before the trace's end where the back trace starts.
        perturb_distance: how far the perturbation moves the grasped point across the cable.
        perturb_back: arc length (px) before the doubtful point where the cable is grasped.
        plug_keep: grasps are at least this arc length (px) from the plug, so the plug stays put.
        merge_px: two traces this close run along the same cable (about a cable width and a half).
        max_refusals: grasp alternatives tried per perturbation.
        grasp_points: trace points tried for the grasp, nearest the chosen one first.
    """

    max_actions: int = 2
    max_looks: int = 3
    time_limit: float = 600.0
    plug_radius: float = 40.0
    follow_radius: float = 90.0
    adapter_radius: float = 60.0
    min_confidence: float = 0.2
    skip_points: int = 2
    box_margin: float = 70.0
    jump_factor: float = 2.5
    check_back: bool = True
    back_offset: float = 40.0
    perturb_distance: float = 0.04
    perturb_back: float = 30.0
    plug_keep: float = 80.0
    merge_px: float = 15.0
    max_refusals: int = 24
    grasp_points: int = 9


@dataclass(frozen=True)
class Doubt:
    """Why a look's trace is not believed, and the trace index where it happened."""

    kind: str  # stopped | no_adapter | low_confidence | jump | shared_adapter | no_way_back
    index: int
    text: str


@dataclass
class Look:
    """One perception pass: the frame, every trace, the plug's trace, the adapters, the verdict."""

    frame: Frame
    traced: Traced
    plug: np.ndarray
    trace: CableTrace
    adapters: list[Adapter]
    adapter: Adapter | None  # the adapter the trace ends at (None: none)
    doubts: list[Doubt] = field(default_factory=list)

    @property
    def confidence(self) -> float:
        """The trace's weakest step; at most 0.5 while there is a doubt (a coin would do as well)."""
        c = self.trace.confidence
        base = float(c[min(2, len(c) - 1) :].min()) if len(c) else 0.0
        return min(base, 0.5) if self.doubts else base


def arc_length(path: np.ndarray) -> np.ndarray:
    """Cumulative arc length (px) at each point of ``path`` (N, 2)."""
    if len(path) < 2:
        return np.zeros(len(path))
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])


def _fmt(p) -> str:
    return f"{float(p[0]):.1f},{float(p[1]):.1f}"


@register
class Inspect(Policy):
    """Multi-cable inspection with an active look-again."""

    task = "inspect"
    default_actions = InspectParameters.max_actions

    def __init__(
        self,
        params: InspectParameters | None = None,
        geometry: GraspGeometry | None = None,
        adapters: AdapterParams | None = None,
    ) -> None:
        self.params = params or InspectParameters()
        self.geometry = geometry or GraspGeometry()
        self.adapter_params = adapters or AdapterParams()

    # --- the loop -----------------------------------------------------------------------------
    def run(self, ports: Ports, spec: EpisodeSpec) -> EpisodeReport:
        self._begin_episode(ports, spec, self.params.max_actions, self.params.time_limit)
        self.looks: list[Look] = []
        try:
            if spec.plug is None:
                self._finish("failed", "bad_request", "inspect needs the plug pixel of the cable of interest")
            plug = np.asarray(spec.plug, dtype=float)
            while True:
                look = self._look(plug)
                self.looks.append(look)
                plug = look.plug
                if not look.doubts:
                    self._answer(look, sure=True)
                why = self._no_more_looks()
                if why:
                    self._answer(look, sure=False, why=why)
                if not self._perturb(look):
                    self._answer(look, sure=False, why="no perturbation near the doubt could be reached")
        except EpisodeStop as stop:
            return stop.report

    def _no_more_looks(self) -> str:
        p = self.params
        if len(self.looks) >= p.max_looks:
            return f"{len(self.looks)} looks (the limit)"
        if self.actions >= self.max_actions:
            return f"{self.actions} perturbations (the action budget)"
        if self.ports.clock() - self.t_start > self.time_limit:
            return f"over {self.time_limit:.0f} s"
        return ""

    # --- looking ------------------------------------------------------------------------------
    def _look(self, plug: np.ndarray) -> Look:
        p = self.params
        clock = self.ports.clock
        self.step += 1
        t0 = self.t_look = clock()
        frame = self.ports.camera.capture()
        self.frame_stamp = frame.stamp
        h, w = frame.camera.height, frame.camera.width
        if not (0 <= plug[0] < w and 0 <= plug[1] < h):
            self._finish("failed", "bad_request", f"plug pixel ({_fmt(plug)}) is outside the {w} x {h} image")
        traced = self.ports.perception.trace(frame, None)
        radius = p.plug_radius if not self.looks else p.follow_radius
        ends = [t.start for t in traced.traces] + list(traced.endpoints)
        dist = [float(np.linalg.norm(e - plug)) for e in ends]
        if not dist or min(dist) > radius:
            what = "no free cable end" if not self.looks else "the plug is no longer seen"
            self._finish(
                "failed",
                "no_plug",
                f"{what} within {radius:.0f} px of ({_fmt(plug)})"
                + ("; nothing moved" if not self.looks else ""),
            )
        at = np.asarray(ends[int(np.argmin(dist))], dtype=float)
        trace = next((t for t in traced.traces if np.linalg.norm(t.start - at) <= 1e-6), None)
        if trace is None:
            # the end was detected but not traced (another trace ended there): trace from it
            again = self.ports.perception.trace(frame, at.reshape(1, 2))
            if not again.traces:
                self._finish("failed", "no_plug", f"perception could not trace from the plug at ({_fmt(at)})")
            trace = again.traces[0]
        t1 = clock()
        adapters = find_adapters(frame.rgb, self.adapter_params)
        look = Look(frame, traced, trace.start.copy(), trace, adapters, self._adapter_at(trace.end, adapters))
        look.doubts = self._doubts(look)
        details = {
            "plug": _fmt(look.plug),
            "adapters": ";".join(_fmt(a.pixel) for a in adapters),
            "adapter_pixel": _fmt(look.adapter.pixel) if look.adapter else "",
            "confidence": f"{look.confidence:.3f}",
            "doubts": ",".join(d.kind for d in look.doubts),
            "trace_s": f"{t1 - t0:.3f}",
            "check_s": f"{clock() - t1:.3f}",
        }
        self._decide(
            "look",
            f"look {len(self.looks) + 1}: trace from the plug "
            f"({len(trace.path)} points, {trace.termination}) "
            + (
                f"ends at the adapter at ({_fmt(look.adapter.pixel)})"
                if look.adapter
                else "reaches no adapter"
            )
            + f"; {len(adapters)} adapter(s) seen",
            traces=[trace],
            details=details,
        )
        for d in look.doubts:
            self._decide("unsure", d.text, details={"kind": d.kind, "index": str(d.index)})
        return look

    def _adapter_at(self, point: np.ndarray, adapters: list[Adapter]) -> Adapter | None:
        near = [a for a in adapters if a.distance(point) <= self.params.adapter_radius]
        return min(near, key=lambda a: a.distance(point)) if near else None

    def _doubts(self, look: Look) -> list[Doubt]:
        """The measurable reasons not to believe ``look.trace`` (see the module docs), in the order
        a perturbation should address them."""
        p = self.params
        tr = look.trace
        path, conf = tr.path, tr.confidence
        n = len(path)
        out: list[Doubt] = []
        judged = np.arange(min(p.skip_points, n), n)
        if look.adapter is not None:
            # where the cable runs into the box the tracer is rightly unsure where it goes next
            near_box = np.linalg.norm(path - np.asarray(look.adapter.pixel), axis=1) <= p.box_margin
            judged = judged[~near_box[judged]]
        weakest = int(judged[np.argmin(conf[judged])]) if len(judged) else n - 1
        steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
        if len(steps) >= 3:
            median = float(np.median(steps))
            big = np.nonzero(steps > p.jump_factor * max(median, 1e-6))[0]
            big = big[big + 1 >= p.skip_points]
            if len(big):
                i = int(big[0])
                out.append(
                    Doubt(
                        "jump",
                        i + 1,
                        f"the trace jumps {steps[i]:.0f} px at point {i + 1} (median step {median:.0f} px)",
                    )
                )
        if len(judged) and conf[weakest] < p.min_confidence:
            out.append(
                Doubt(
                    "low_confidence",
                    weakest,
                    f"step confidence {conf[weakest]:.2f} < {p.min_confidence:.2f} at point {weakest}",
                )
            )
        if look.adapter is None:
            if tr.termination != "endpoint":
                out.append(Doubt("stopped", max(n - 1, 0), f"the trace stopped short: {tr.termination}"))
            else:
                out.append(Doubt("no_adapter", weakest, "the trace ends away from every adapter"))
        if look.adapter is not None:
            for other in look.traced.traces:
                if np.linalg.norm(other.start - tr.start) <= 1e-6 or other.termination != "endpoint":
                    continue
                if self._adapter_at(other.end, look.adapters) == look.adapter:
                    out.append(
                        Doubt(
                            "shared_adapter",
                            self._merge_point(path, other.path, weakest),
                            f"the cable from ({_fmt(other.start)}) also ends at the adapter at "
                            f"({_fmt(look.adapter.pixel)})",
                        )
                    )
                    break
        if p.check_back and look.adapter is not None and not out:
            # From the plugged end itself a trace runs into the box; start a little before it. A
            # back trace that still heads into the adapter says nothing (the tracer chose the
            # direction); one that ends anywhere but the plug is a doubt.
            s = arc_length(path)
            k = int(np.clip(np.searchsorted(s, s[-1] - p.back_offset), 0, n - 1))
            back = self.ports.perception.trace(look.frame, path[k].reshape(1, 2))
            end = back.traces[0].end if back.traces else None
            ok = end is not None and (
                float(np.linalg.norm(end - tr.start)) <= p.plug_radius
                or self._adapter_at(end, look.adapters) == look.adapter
            )
            if not ok:
                where = _fmt(back.traces[0].end) if back.traces else "nowhere"
                out.append(
                    Doubt(
                        "no_way_back",
                        weakest,
                        f"traced back from the adapter the cable leads to ({where}), not the plug",
                    )
                )
        # a perturbation addresses the first doubt; the earliest on the trace comes first
        return sorted(out, key=lambda d: d.index)

    def _merge_point(self, path: np.ndarray, other: np.ndarray, default: int) -> int:
        """Where ``path`` joins ``other`` for good (the first point from which every later point is
        within ``merge_px`` of it): where one of two traces ending at one adapter left its cable.
        ``default`` when they never merge before the box."""
        from scipy.spatial import cKDTree

        near = cKDTree(other).query(path)[0] <= self.params.merge_px
        apart = np.nonzero(~near)[0]
        i = int(apart[-1]) + 1 if len(apart) else 0
        return i if i < len(path) - 1 else default

    # --- acting -------------------------------------------------------------------------------
    def _perturb(self, look: Look) -> bool:
        """Move the cable at the first doubt; False when no grasp near it was accepted."""
        p = self.params
        doubt = look.doubts[0]
        path = look.trace.path
        s = arc_length(path)
        target = max(s[doubt.index] - p.perturb_back, min(p.plug_keep, s[-1]))
        gi = int(np.clip(np.searchsorted(s, target), 0, len(path) - 1))
        planner = GraspPlanner(look.frame.camera, look.frame.depth, self.geometry)
        # across the cable, on alternate sides in successive looks
        a, b = max(gi - 2, 0), min(gi + 2, len(path) - 1)
        ends = look.frame.camera.on_plane(path[[a, b]], 0.0)
        d = ends[1, :2] - ends[0, :2]
        d = d / (np.linalg.norm(d) or 1.0)
        side = 1.0 if len(self.looks) % 2 == 1 else -1.0
        off = side * p.perturb_distance * np.array([-d[1], d[0]])
        offset = (float(off[0]), float(off[1]), 0.0)

        def candidates() -> Iterator[Perturbation]:
            # points on either side of the chosen one, nearest first; each by the arm on its side
            # (as planned and hand turned) before the other arm
            order = sorted(range(len(path)), key=lambda j: abs(j - gi))
            points = [j for j in order if s[j] >= min(p.plug_keep, s[-1]) * 0.5][: p.grasp_points]
            for first_arm in (True, False):
                for j in points:
                    for g in list(alternatives(planner.pose(path, j)))[(0 if first_arm else 2) :][:2]:
                        yield Perturbation(g, offset)

        reason = (
            f"unsure ({doubt.kind} at point {doubt.index}): "
            f"perturb the cable {p.perturb_distance * 100:.0f} cm "
            f"across itself at point {gi}, then look again"
        )
        for tried, action in enumerate(candidates(), start=1):
            if tried > p.max_refusals:
                break
            outcome = self._run_primitive(
                "perturb", reason if tried == 1 else f"{reason} (alternative {tried})", action, self.t_look
            )
            if outcome.status == "refused":
                self._decide(
                    "refused",
                    f"perturbation refused ({outcome.code}: {outcome.message})",
                    action=action,
                    outcome=outcome,
                )
                continue
            return True
        return False

    # --- answering ----------------------------------------------------------------------------
    def _answer(self, look: Look, sure: bool, why: str = "") -> NoReturn:
        first = self.looks[0]
        details = {
            "answer": "adapter" if sure else "unsure",
            "adapter_pixel": _fmt(look.adapter.pixel) if look.adapter else "",
            "adapter_colour": ",".join(str(v) for v in look.adapter.colour) if look.adapter else "",
            "confidence": f"{look.confidence:.3f}",
            "looks": str(len(self.looks)),
            "perturbations": str(self.actions),
            "doubts": ";".join(",".join(d.kind for d in lk.doubts) or "-" for lk in self.looks),
            "first_adapter_pixel": _fmt(first.adapter.pixel) if first.adapter else "",
            "first_sure": str(not first.doubts).lower(),
            "plug": _fmt(look.plug),
            "path": ";".join(_fmt(q) for q in look.trace.path),
        }
        self._decide(
            "answer",
            (
                f"the cable reaches the adapter at ({details['adapter_pixel']}), "
                f"confidence {look.confidence:.2f}"
                if sure
                else f"unsure after {why}: "
                + "; ".join(d.text for d in look.doubts)
                + (f" (best guess: the adapter at ({details['adapter_pixel']}))" if look.adapter else "")
            ),
            traces=[look.trace],
            details=details,
        )
        if sure:
            self._finish("succeeded", "answered", f"adapter at ({details['adapter_pixel']})", details=details)
        self._finish("failed", "unsure", f"no answer it can stand behind after {why}", details=details)
