"""Run the untangling policy in one process, for diagnosis on development seeds.

`ltodo experiment untangle` is the measurement: the real stack over Zenoh, the Rust executor and
the arms. This script answers a narrower question quickly: *is a failure the policy's and its
perception's, or the arms'?* It plays the policy's ports with:

* the simulator's :class:`World` camera (the same renderer the simulator service serves);
* the perception and topology libraries the services wrap (learned tracer, shipped classifier);
* virtual grippers for the primitives, with the executor's geometry (executor-rs/src/primitives.rs:
  cage-pinch dilation apart along the line between the grasps while rising 1 cm, exposure move and
  perturbation dragged 1 cm over the table, endpoint separation lifted, pulled apart and put back),
  at 0.1 m/s with a 0.3 s dwell. There are no arms: nothing is unreachable and nothing collides, so
  every grasp the policy plans is made. The world's physics and its tension limit are unchanged.

After every action it prints the ground truth (knot type per cable, worst joint gap), which the
policy never sees, and it draws each decision's frame (trace in green, its start circled, the
topology's cage red and pinch blue circles, the planned grasps as crosses) to ``--frames``.

Usage::

    nice -n 5 .venv/bin/python scripts/untangle_inproc.py figure8 101,102 --set dilation_distance=0.12
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import fields, replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from ltodo.perception.pipeline import trace_image  # noqa: E402
from ltodo.policy import actions as A  # noqa: E402
from ltodo.policy.base import EpisodeSpec, Ports  # noqa: E402
from ltodo.policy.camera_model import PinholeCamera  # noqa: E402
from ltodo.policy.ports import (  # noqa: E402
    CableTopology,
    CableTrace,
    Decision,
    Frame,
    GraspPixel,
    ListLog,
    MotionOutcome,
    Traced,
)
from ltodo.policy.untangle import Untangle, UntangleParameters  # noqa: E402
from ltodo.topology.cable_state import analyze_traces  # noqa: E402
from ltodo.topology.classifier import DEFAULT_WEIGHTS  # noqa: E402
from services.simulator.world import World  # noqa: E402
from services.topology.service import load_classifier  # noqa: E402

SPEED = 0.1  # m/s of the virtual grippers
DWELL = 0.3  # s held at the end of each move
DRAG_LIFT = 0.01  # m over the grasp height while dragging (executor DRAG_LIFT)
Move = tuple[str, np.ndarray]  # a gripper and where it goes
DRAWN = ("knot", "retrace", "exit", "verify", "unclear", "retraced", "no_start")


class WorldCamera:
    """The overhead camera of ``world``; keeps the last RGB for drawing."""

    def __init__(self, world: World) -> None:
        self.world = world
        self.last = np.zeros((1, 1, 3), np.uint8)

    def capture(self) -> Frame:
        r = self.world.capture()
        self.last = r.rgb
        c = self.world.camera
        cam = PinholeCamera(c.width, c.height, c.fx, c.fy, c.cx, c.cy, np.asarray(c.world_from_camera))
        return Frame(r.rgb, r.depth, cam, stamp=self.world.steps)


class LibraryPerception:
    """What the perception service answers, called directly (learned tracer, torch runtime)."""

    def trace(self, frame: Frame, starts: np.ndarray | None = None) -> Traced:
        given = None if starts is None else [tuple(s) for s in np.asarray(starts, float).reshape(-1, 2)]
        out = trace_image(frame.rgb, given, tracer="learned", max_steps=400, runtime="torch")
        traces = [
            CableTrace(np.asarray(t.path, float), t.termination.name.lower(), np.asarray(t.confidence, float))
            for t in out.traces
            if len(t.path) >= 2
        ]
        return Traced(traces, np.asarray(out.endpoints, float).reshape(-1, 2))


class LibraryTopology:
    """What the topology service answers, called directly (the shipped over/under classifier)."""

    def __init__(self) -> None:
        self.classifier = load_classifier(str(DEFAULT_WEIGHTS))

    def analyze(self, frame: Frame, traces: list[CableTrace]) -> CableTopology:
        state = analyze_traces([t.path for t in traces], self.classifier, image=frame.rgb)
        a = state.analysis
        if a.verdict.knotted is None:
            raise ValueError(f"no knot verdict: {a.verdict.reason}")
        grasps = [GraspPixel(g.kind, tuple(g.pixel), int(g.trace_index)) for g in (state.grasps or ())]
        return CableTopology(
            bool(a.verdict.knotted), a.verdict.knot_type or "", len(a.cancellation.crossings), grasps
        )


def _up(p: np.ndarray, h: float) -> np.ndarray:
    return np.asarray(p, float) + np.array([0.0, 0.0, h])


def _unit_xy(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Horizontal unit vector from ``b`` to ``a``."""
    d = np.asarray(a[:2], float) - np.asarray(b[:2], float)
    return np.append(d / (np.linalg.norm(d) or 1.0), 0.0)


class VirtualRobot:
    """Plays each primitive with virtual grippers (no arms, so nothing is refused)."""

    def __init__(self, world: World) -> None:
        self.world = world
        self.missed = 0

    def _play(
        self, grips: list[tuple[str, str, np.ndarray]], phases: list[list[tuple[str, np.ndarray]]]
    ) -> None:
        """Grasp, run each phase (its grippers move together), release, settle."""
        w = self.world
        held = []
        try:
            for name, kind, pos in grips:
                try:
                    w.grasp(name, kind, np.asarray(pos, float), speed=SPEED)
                    held.append(name)
                except Exception as exc:  # noqa: BLE001 - a missed grasp is reported and counted
                    self.missed += 1
                    print(f"      missed grasp {name}: {exc}")
            for phase in phases:
                longest = 0.0
                for name, target in phase:
                    if name in held and name in w.virtual:  # a slip (tension limit) lets go
                        longest = max(longest, float(np.linalg.norm(target - w.gripper_position(name))))
                        w.move_grasp(name, target)
                w.step(int((longest / SPEED + DWELL) * w.physics.rate) + 1)
        finally:
            for name in held:
                w.release(name)
            w._settle()

    def run(self, action: A.Action) -> MotionOutcome:
        t0 = self.world.sim_time
        if isinstance(action, A.CagePinchDilation):
            c, p = np.asarray(action.cage.position), np.asarray(action.pinch.position)
            u, h = _unit_xy(p, c), action.distance / 2
            self._play(
                [("cage", "cage", c), ("pinch", "pinch", p)],
                [[("cage", _up(c - u * h, DRAG_LIFT)), ("pinch", _up(p + u * h, DRAG_LIFT))]],
            )
        elif isinstance(action, A.ExposureMove | A.Perturbation):
            g = np.asarray(action.grasp.position)
            if isinstance(action, A.ExposureMove):
                at = np.asarray(action.place, float)
                at[2] = at[2] if at[2] > 0 else g[2]
            else:
                at = g + np.asarray(action.offset)
            self._play(
                [("g", "pinch", g)], [[("g", _up(g, DRAG_LIFT))], [("g", _up(at, DRAG_LIFT))], [("g", at)]]
            )
        elif isinstance(action, A.EndpointSeparation):
            left, right = np.asarray(action.left.position), np.asarray(action.right.position)
            u, h = _unit_xy(left, right), action.separation / 2
            self._play(
                [("l", "pinch", left), ("r", "pinch", right)],
                [
                    [("l", _up(left + u * h, action.lift)), ("r", _up(right - u * h, action.lift))],
                    [("l", left), ("r", right)],
                ],
            )
        else:
            return MotionOutcome("refused", "UNSUPPORTED", f"{type(action).__name__} is not played here")
        return MotionOutcome("succeeded", duration=self.world.sim_time - t0)

    def wait_back(self, timeout: float) -> bool:
        return True


class PrintLog(ListLog):
    """Prints each decision, the ground truth after each action, and draws decision frames."""

    def __init__(self, world: World, camera: WorldCamera, frames: Path | None, tag: str) -> None:
        super().__init__()
        self.world, self.camera, self.frames, self.tag = world, camera, frames, tag
        self.observed: list[CableTrace] = []

    def publish(self, d: Decision) -> None:
        super().publish(d)
        if d.branch == "observe":
            self.observed = d.traces
        what = f" -> {type(d.action).__name__}" if d.action is not None and d.branch != "outcome" else ""
        print(f"    [{d.step:>2}|{d.actions:>2}] {d.branch:<11} {d.reason[:200]}{what}", flush=True)
        if d.branch in DRAWN and self.frames is not None:
            self._draw(d)
        if d.branch == "outcome":
            truth, checks = self.world.ground_truth(), self.world.checks()
            kinds = [c.knot_type for c in truth.cables]
            print(f"        truth {kinds}, worst joint gap {checks.max_joint_gap * 1000:.1f} mm", flush=True)

    def _draw(self, d: Decision) -> None:
        import cv2

        img = cv2.cvtColor(self.camera.last, cv2.COLOR_RGB2BGR)
        for t in d.traces or self.observed:
            cv2.polylines(img, [np.round(t.path).astype(np.int32)], False, (0, 255, 0), 1)
            cv2.circle(img, tuple(int(v) for v in t.path[0]), 6, (0, 255, 255), 2)
        for g in d.grasps:
            colour = (0, 0, 255) if g.kind == "cage" else (255, 0, 0)
            cv2.circle(img, tuple(int(v) for v in g.pixel), 8, colour, 2)
        a = d.action
        names = ("cage", "pinch", "grasp", "left", "right")
        pts = [getattr(a, n).position for n in names if a is not None and hasattr(a, n)]
        if pts:
            uv, _z = self.world.camera.project(np.array(pts))
            for k, p in enumerate(uv):
                colour = (0, 0, 255) if k == 0 else (255, 0, 255)
                cv2.drawMarker(img, tuple(int(v) for v in p), colour, cv2.MARKER_CROSS, 14, 2)
        cv2.putText(
            img, f"{d.step} {d.branch} {d.knot_type}", (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 0), 2
        )
        self.frames.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(self.frames / f"{self.tag}_{d.step:02d}_{d.branch}.png"), img)


def parameters(settings: list[str]) -> UntangleParameters:
    """``UntangleParameters`` with ``name=value`` overrides (numbers and booleans)."""
    kinds = {f.name: f.type for f in fields(UntangleParameters)}
    values: dict[str, object] = {}
    for item in settings:
        name, _, text = item.partition("=")
        if name not in kinds:
            raise SystemExit(f"unknown parameter {name!r}; one of {', '.join(kinds)}")
        kind = kinds[name]
        values[name] = (
            text in ("1", "true") if kind == "bool" else int(text) if kind == "int" else float(text)
        )
    return replace(UntangleParameters(), **values)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("seeds", help="comma-separated development seeds (keep 2000 and up held out)")
    ap.add_argument("--max-actions", type=int, default=0, help="0: the policy's default")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="a policy parameter")
    ap.add_argument("--frames", type=Path, default=None, help="draw each decision's frame here")
    args = ap.parse_args(argv)
    params = parameters(args.set)
    topology = LibraryTopology()
    world = World(robot=False)
    lines = []
    try:
        for seed in (int(s) for s in args.seeds.split(",")):
            world.load(args.scenario, seed)
            start = [c.knot_type for c in world.ground_truth().cables]
            print(f"{args.scenario} seed {seed}: {start}", flush=True)
            t0 = time.time()
            camera, robot = WorldCamera(world), VirtualRobot(world)
            log = PrintLog(world, camera, args.frames, f"{args.scenario}{seed}")
            ports = Ports(camera, LibraryPerception(), topology, robot, log)
            report = Untangle(params).run(ports, EpisodeSpec(seed=seed, max_actions=args.max_actions))
            end = [c.knot_type for c in world.ground_truth().cables]
            lines.append(
                f"{args.scenario} seed {seed}: {start} -> {end}, {report.actions} actions, {report.reason}"
                f"{' (verified)' if report.verified else ''}, missed grasps {robot.missed}, "
                f"slips {world.slips}, {time.time() - t0:.0f} s"
            )
            print(lines[-1], flush=True)
    finally:
        world.close()
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
