"""Learning from one demonstration as a robot task (appendix 7.4, issue 12): task ``demo``.

The episode's :class:`~ltodo.policy.demo.Demonstration` (``EpisodeSpec.demo``) is a list of
pick-and-place steps, each recorded with the demo's trace of the cable of interest just before it
(:attr:`ltodo.policy.demo.PickPlace.trace`). Before every step the policy *looks*: it captures a
frame, traces the cables (perception's port) and takes the cable of interest's trace:

* before the first step, the trace from the endpoint nearest the request's ``plug`` pixel (within
  ``plug_radius``) or, without one, from the endpoint nearest the demo's start pixel;
* before a later step, the trace from the endpoint nearest where that end was expected: where the
  previous step put it down when it picked the cable at its end, else where it was.

It then maps the step from the demo's trace onto the new one (:func:`~ltodo.policy.demo.map_demo`:
arc length, crossing fraction or knot, as the step says; self-crossings from
:func:`~ltodo.topology.trace_crossings.crossings_from_trace`, without over/under, so ``auto`` is
arc length), turns the mapped pick into a pinch grasp (:class:`~ltodo.policy.grasp_planning
.GraspPlanner`, on the trace point nearest the pixel) and the place into a table point at the
grasp's height, and runs a :class:`~ltodo.policy.actions.PickPlace` (the grasp's alternatives when
the executor refuses it). After the last step a final look analyses the cable (topology's port)
and the report says the knot perceived (``details["knot_type"]``); whether the goal was reached is
the caller's to judge (the simulator's ground truth in experiments).

A demonstration that cannot be used (none given, a step without its trace, an image of another
size than the camera's, a mapped point off the image) or a scene where the cable of interest is not
found ends the episode with a clear reason (``bad_demo``, ``no_cable``) before anything is moved
when it is found on the first look. The policy never reads ground truth.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import NoReturn

import numpy as np

from ltodo.policy.actions import PickPlace
from ltodo.policy.base import EpisodeReport, EpisodeSpec, Policy, Ports, register
from ltodo.policy.demo import DemoError, Demonstration, MappedStep, map_demo
from ltodo.policy.demo_params import TraceContext, trace_context
from ltodo.policy.grasp_planning import GraspGeometry, GraspPlanner, alternatives
from ltodo.policy.ports import CableTrace, Frame
from ltodo.topology.trace_crossings import crossings_from_trace


@dataclass(frozen=True)
class DemoParameters:
    """Tunables (pixels of the camera image unless said).

    Attributes:
        time_limit: wall-clock seconds per episode.
        plug_radius: the request's plug pixel names the endpoint within this of it.
        follow_radius: before a later step, the cable of interest's end is the trace start nearest
            where it was expected, within this (a move drags the cable a little).
        end_pick: a pick this close (arc length) to the trace's start picks the cable at its end,
            which is then expected where it was put down.
        grasp_points: trace points tried for a refused grasp, the nearest to the pick first.
        max_refusals: grasp alternatives tried per step.
    """

    time_limit: float = 900.0
    plug_radius: float = 60.0
    follow_radius: float = 120.0
    end_pick: float = 40.0
    grasp_points: int = 5
    max_refusals: int = 12


class _Stop(Exception):
    def __init__(self, report: EpisodeReport) -> None:
        super().__init__(report.reason)
        self.report = report


def _fmt(p) -> str:
    return f"{float(p[0]):.1f},{float(p[1]):.1f}"


def context_of(path: np.ndarray) -> TraceContext:
    """The parameterisation context of a trace: its self-crossings (geometry only)."""
    path = np.asarray(path, dtype=float)
    return trace_context(path, crossings_from_trace(path))


@register
class Demo(Policy):
    """Roll out one demonstration of pick-and-place steps, looking again before every step."""

    task = "demo"
    default_actions = 10

    def __init__(self, params: DemoParameters | None = None, geometry: GraspGeometry | None = None) -> None:
        self.params = params or DemoParameters()
        self.geometry = geometry or GraspGeometry()

    # --- the loop -----------------------------------------------------------------------------
    def run(self, ports: Ports, spec: EpisodeSpec) -> EpisodeReport:
        self._begin_episode(ports, spec, self.default_actions, self.params.time_limit)
        self.mapped: list[MappedStep] = []
        try:
            demo = self.demo = self._check_demo(spec.demo)
            expected = np.asarray(spec.plug if spec.plug is not None else demo.start, dtype=float)
            radius = self.params.plug_radius if spec.plug is not None else None
            for k in range(len(demo.steps)):
                if self.actions >= self.max_actions:
                    self._finish("failed", "action_limit", f"{self.actions} actions before step {k + 1}")
                if self.ports.clock() - self.t_start > self.time_limit:
                    self._finish("failed", "time_limit", f"over {self.time_limit:.0f} s before step {k + 1}")
                frame, trace = self._look(expected, radius, k)
                m = self._map(demo, k, frame, trace)
                self.mapped.append(m)
                start_arc = context_of(trace.path).nearest_arc(np.asarray(m.pick))
                self._pick_place(k, frame, trace, m)
                # a step that picked the end put it down at the place: look for the end there
                picked_end = start_arc <= self.params.end_pick
                expected = np.asarray(m.place) if picked_end else trace.start.copy()
                radius = self.params.follow_radius
            self._final_look(expected)
        except _Stop as stop:
            return stop.report
        raise AssertionError("unreachable")  # pragma: no cover

    def _finish(self, outcome: str, reason: str, message: str, details: dict | None = None) -> NoReturn:
        details = {
            **(details or {}),
            "steps_done": str(self.actions),
            "modes": ",".join(m.mode for m in self.mapped),
        }
        self._decide("done" if outcome == "succeeded" else "stop", f"{reason}: {message}", details=details)
        raise _Stop(
            EpisodeReport(
                outcome=outcome,
                reason=reason,
                actions=self.actions,
                message=message,
                compute_seconds=self.compute,
                decisions=self.decisions,
                details=details,
            )
        )

    def _bad_demo(self, exc: DemoError | str) -> NoReturn:
        moved = "" if self.actions else "; nothing moved"
        self._finish("failed", "bad_demo", f"{exc}{moved}")

    def _check_demo(self, demo: object) -> Demonstration:
        if demo is None:
            self._bad_demo("the demo task needs a demonstration (EpisodeSpec.demo)")
        if not isinstance(demo, Demonstration):
            self._bad_demo(f"the demonstration must be a Demonstration, got {type(demo).__name__}")
        for i, step in enumerate(demo.steps):
            if step.trace is None:
                self._bad_demo(
                    DemoError(f"$.steps[{i}].trace", "missing: each step needs the demo's trace before it")
                )
        return demo

    # --- looking ------------------------------------------------------------------------------
    def _look(self, expected: np.ndarray, radius: float | None, k: int) -> tuple[Frame, CableTrace]:
        """Capture, trace, and the cable of interest's trace from the end nearest ``expected``
        (before step ``k``; ``k`` past the last step: the final look)."""
        when = f"before step {k + 1}" if k < len(self.demo.steps) else "after the last step"
        self.step += 1
        self.t_look = self.ports.clock()
        frame = self.ports.camera.capture()
        self.frame_stamp = frame.stamp
        traced = self.ports.perception.trace(frame, None)
        moved = "" if self.actions else "; nothing moved"
        ends = [t.start for t in traced.traces] + list(traced.endpoints)
        if not ends:
            self._finish("failed", "no_cable", f"no cable end seen {when}{moved}")
        dist = [float(np.linalg.norm(e - expected)) for e in ends]
        best = int(np.argmin(dist))
        if radius is not None and dist[best] > radius:
            self._finish(
                "failed",
                "no_cable",
                f"no cable end within {radius:.0f} px of ({_fmt(expected)}) {when} "
                f"(nearest {dist[best]:.0f} px){moved}",
            )
        at = np.asarray(ends[best], dtype=float)
        trace = next((t for t in traced.traces if np.linalg.norm(t.start - at) <= 1e-6), None)
        if trace is None:
            again = self.ports.perception.trace(frame, at.reshape(1, 2))
            if not again.traces:
                self._finish("failed", "no_cable", f"perception could not trace from ({_fmt(at)}){moved}")
            trace = again.traces[0]
        if len(trace.path) < 2:
            self._finish("failed", "no_cable", f"the trace from ({_fmt(at)}) has no length{moved}")
        self._decide(
            "look",
            f"{when}: the cable of interest traced from ({_fmt(trace.start)}), "
            f"{dist[best]:.0f} px from where its end was expected "
            f"({len(trace.path)} points, {trace.termination})",
            traces=[trace],
            details={"start": _fmt(trace.start), "expected": _fmt(expected)},
        )
        return frame, trace

    def _map(self, demo: Demonstration, k: int, frame: Frame, trace: CableTrace) -> MappedStep:
        """Step ``k`` of ``demo`` on ``trace`` (of ``frame``)."""
        size = (frame.camera.width, frame.camera.height)
        if tuple(demo.image_size) != size:
            self._bad_demo(
                DemoError(
                    "$.image",
                    f"the demo was recorded on a {demo.image_size[0]} x {demo.image_size[1]} image, "
                    f"the camera gives {size[0]} x {size[1]}",
                )
            )
        step = demo.steps[k]
        demo_trace = np.asarray(step.trace, dtype=float)
        one = replace(demo, start=tuple(demo_trace[0]), steps=(step,))
        try:
            demo_ctx = context_of(demo_trace)
            new_ctx = context_of(trace.path)
        except ValueError as exc:
            self._bad_demo(DemoError(f"$.steps[{k}].trace", str(exc)))
        try:
            mapping = map_demo(one, demo_ctx, new_ctx, size)
        except DemoError as exc:
            where = exc.where.replace("$.steps[0]", f"$.steps[{k}]")
            self._bad_demo(DemoError(where, exc.what, exc.source))
        m = mapping.steps[0]
        self._decide(
            "map",
            f"step {k + 1} by {m.mode}: pick ({_fmt(m.pick)}), place ({_fmt(m.place)}); "
            f"{mapping.mirror_reason}",
            details={
                "mode": m.mode,
                "pick": _fmt(m.pick),
                "place": _fmt(m.place),
                "place_scale": f"{m.place_scale:.3f}",
                "auto": f"{mapping.auto_mode} ({mapping.auto_reason})",
            },
        )
        return m

    # --- moving -------------------------------------------------------------------------------
    def _pick_place(self, k: int, frame: Frame, trace: CableTrace, m: MappedStep) -> None:
        p = self.params
        path = trace.path
        gi = int(np.argmin(np.linalg.norm(path - np.asarray(m.pick), axis=1)))
        planner = GraspPlanner(frame.camera, frame.depth, self.geometry)
        place_xy = frame.camera.on_plane(np.asarray(m.place, dtype=float).reshape(1, 2), 0.0)[0]

        def candidates() -> Iterator[PickPlace]:
            order = sorted(range(len(path)), key=lambda j: abs(j - gi))[: p.grasp_points]
            for j in order:
                for g in alternatives(planner.pose(path, j)):
                    yield PickPlace(g, (float(place_xy[0]), float(place_xy[1]), g.position[2]))

        reason = f"step {k + 1}: pick the cable at trace point {gi} and put it down at ({_fmt(m.place)})"
        for tried, action in enumerate(candidates(), start=1):
            if tried > p.max_refusals:
                break
            why = reason if tried == 1 else f"{reason} (alternative {tried})"
            outcome = self._run_primitive("pick_place", why, action, self.t_look)
            if outcome.status == "refused":
                self._decide(
                    "refused", f"pick-and-place refused ({outcome.code}: {outcome.message})", action=action,
                    outcome=outcome,
                )  # fmt: skip
                continue
            return
        self._finish("failed", "unreachable", f"no grasp for step {k + 1} was accepted")

    def _final_look(self, expected: np.ndarray) -> NoReturn:
        frame, trace = self._look(expected, self.params.follow_radius, len(self.mapped))
        try:
            topo = self.ports.topology.analyze(frame, [trace])
        except ValueError as exc:
            self._finish("succeeded", "done", f"all steps done; no knot verdict ({exc})", {"knot_type": ""})
        self._finish(
            "succeeded",
            "done",
            f"all {len(self.mapped)} steps done; the cable looks {topo.knot_type or 'unknotted'}",
            {"knot_type": topo.knot_type, "knotted": str(topo.knotted).lower()},
        )
