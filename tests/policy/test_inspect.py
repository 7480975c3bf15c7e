"""The inspection decision (ltodo/policy/inspect.py), played by fakes: a scripted sequence of views
(what perception sees before and after each perturbation) over a frame with adapter boxes drawn in."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from ltodo.policy.actions import Perturbation
from ltodo.policy.base import EpisodeSpec, Ports, make
from ltodo.policy.inspect import Inspect, InspectParameters
from ltodo.policy.ports import CableTrace, Frame, ListLog, MotionOutcome, Traced
from tests.policy.fakes import CAMERA, FakeClock, H, W, line

BACKGROUND = (87, 92, 97)  # the simulator's table
ADAPTERS = [(140.0, 20.0), (140.0, 100.0)]  # box centres, pixels
PLUG = (12.0, 60.0)


def cable_to(adapter_index: int, n: int = 30) -> np.ndarray:
    """A cable from the plug to just before adapter ``adapter_index``'s box."""
    ax, ay = ADAPTERS[adapter_index]
    return line(PLUG, (ax - 14.0, ay), n)


def other_cable(adapter_index: int, n: int = 30) -> np.ndarray:
    ax, ay = ADAPTERS[adapter_index]
    return line((12.0, 110.0 if ay < 60 else 10.0), (ax - 14.0, ay), n)


@dataclass
class View:
    """What perception returns for one look: the plug's trace and the other cables' traces."""

    plug: CableTrace
    others: list[CableTrace] = field(default_factory=list)


def trace(
    path: np.ndarray, termination: str = "endpoint", weak: int | None = None, conf: float = 0.9
) -> CableTrace:
    c = np.full(len(path), conf)
    if weak is not None:
        c[weak] = 0.1
    return CableTrace(path, termination, c)


@dataclass
class Scene:
    views: list[View]
    view: int = 0
    captures: int = 0
    back_to: tuple[float, float] | None = None  # where a back trace ends (None: at the plug)


class Camera:
    def __init__(self, scene: Scene) -> None:
        self.scene = scene

    def capture(self) -> Frame:
        self.scene.captures += 1
        rgb = np.empty((H, W, 3), np.uint8)
        rgb[:] = BACKGROUND
        for x, y in ADAPTERS:
            rgb[int(y) - 8 : int(y) + 8, int(x) - 14 : int(x) + 14] = (25, 25, 25)  # 28 x 16 px boxes
        return Frame(rgb, np.full((H, W), 0.99, np.float32), CAMERA, stamp=self.scene.captures)


class Perception:
    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.calls: list = []

    def trace(self, frame: Frame, starts=None) -> Traced:
        self.calls.append(starts)
        v = self.scene.views[min(self.scene.view, len(self.scene.views) - 1)]
        traces = [v.plug, *v.others]
        if starts is None:
            return Traced(traces, np.array([t.start for t in traces]))
        # a back trace from near the end of the plug's trace
        s = np.asarray(starts, float).reshape(2)
        end = np.asarray(self.scene.back_to if self.scene.back_to else v.plug.start)
        return Traced([CableTrace(line(s, end, 10), "endpoint")], np.array([s, end]))


@dataclass
class Robot:
    scene: Scene
    refuse_all: bool = False
    fail: bool = False
    done: list = field(default_factory=list)
    refused: list = field(default_factory=list)

    def run(self, action) -> MotionOutcome:
        if self.refuse_all:
            self.refused.append(action)
            return MotionOutcome("refused", "UNREACHABLE", "out of reach (fake)")
        self.done.append(action)
        if self.fail:
            return MotionOutcome("failed", "INTERNAL", "the arm stopped")
        self.scene.view += 1
        return MotionOutcome("succeeded", duration=2.0, planning_seconds=0.01)


class NoTopology:
    def analyze(self, frame, traces):  # pragma: no cover - inspection never asks for topology
        raise AssertionError("inspection does not use topology")


def run(scene: Scene, spec: EpisodeSpec | None = None, robot: Robot | None = None, **params):
    robot = robot or Robot(scene)
    log = ListLog()
    ports = Ports(Camera(scene), Perception(scene), NoTopology(), robot, log, FakeClock(0.01))
    policy = Inspect(InspectParameters(**params)) if params else Inspect()
    report = policy.run(ports, spec or EpisodeSpec(plug=PLUG))
    return report, robot, log


def branches(log) -> list[str]:
    return [d.branch for d in log.decisions]


def test_registered_under_its_task_name():
    assert isinstance(make("inspect"), Inspect)


def test_a_confident_trace_answers_at_once_and_nothing_moves():
    scene = Scene([View(trace(cable_to(1)), [trace(other_cable(0))])])
    report, robot, log = run(scene)
    assert report.outcome == "succeeded" and report.reason == "answered"
    assert report.details["answer"] == "adapter"
    x, y = (float(v) for v in report.details["adapter_pixel"].split(","))
    assert abs(x - ADAPTERS[1][0]) < 2 and abs(y - ADAPTERS[1][1]) < 2
    assert float(report.details["confidence"]) == pytest.approx(0.9)
    assert report.details["looks"] == "1" and report.details["perturbations"] == "0"
    assert robot.done == [] and robot.refused == [] and report.actions == 0
    assert branches(log) == ["look", "answer", "done"]
    # the answer carries the path it stands on
    answer = next(d for d in log.decisions if d.branch == "answer")
    assert np.allclose(answer.traces[0].path, cable_to(1))


def test_an_unsure_trace_is_perturbed_there_and_looked_at_again():
    weak = 20
    scene = Scene([View(trace(cable_to(1), weak=weak)), View(trace(cable_to(0)))])
    # the fake image is small: keep 20 px off the plug, judge points down to 20 px from the box
    report, robot, log = run(scene, plug_keep=20.0, box_margin=20.0)
    assert report.outcome == "succeeded" and report.details["answer"] == "adapter"
    y = float(report.details["adapter_pixel"].split(",")[1])
    assert abs(y - ADAPTERS[0][1]) < 2, "the answer comes from the second look"
    assert report.details["first_sure"] == "false" and report.details["first_adapter_pixel"]
    assert report.details["looks"] == "2" and report.details["perturbations"] == "1"
    assert report.details["doubts"] == "low_confidence;-"
    (move,) = robot.done
    assert isinstance(move, Perturbation)
    # grasped on the cable a little before the doubtful point (towards the plug), moved across it
    path = cable_to(1)
    assert abs(move.offset[2]) == 0.0 and np.hypot(*move.offset[:2]) == pytest.approx(0.04)
    grasp_px = CAMERA.project(np.array([move.grasp.position]))[0]
    d = np.linalg.norm(path - grasp_px, axis=1)
    assert d.min() < 3.0 and int(np.argmin(d)) < weak
    b = branches(log)
    assert b[:4] == ["look", "unsure", "perturb", "outcome"] and b[-3:] == ["look", "answer", "done"]


def test_a_trace_that_retraced_into_the_box_it_reached_is_believed():
    c = np.full(30, 0.9)
    c[-3:] = 0.05  # unsure where the cable goes inside the box
    report, robot, _log = run(Scene([View(CableTrace(cable_to(1), "retrace", c))]))
    assert report.reason == "answered" and robot.done == []


def test_the_limit_stops_with_unsure_rather_than_a_wrong_answer():
    scene = Scene([View(trace(cable_to(1), weak=15))])  # stays unsure whatever the robot does
    report, robot, log = run(scene)
    assert report.outcome == "failed" and report.reason == "unsure"
    assert report.details["answer"] == "unsure"
    assert report.details["looks"] == "3" and len(robot.done) == 2
    assert "adapter" not in [d.details.get("answer") for d in log.decisions]
    # the best guess is said as one, with a confidence that does not pretend
    assert report.details["adapter_pixel"] and float(report.details["confidence"]) <= 0.5


def test_the_action_budget_is_a_limit_too():
    scene = Scene([View(trace(cable_to(1), weak=15))])
    report, robot, _log = run(scene, EpisodeSpec(plug=PLUG, max_actions=1))
    assert report.reason == "unsure" and len(robot.done) == 1 and report.details["looks"] == "2"


def test_an_unreachable_doubt_is_answered_unsure_without_moving():
    scene = Scene([View(trace(cable_to(1), weak=15))])
    robot = Robot(scene, refuse_all=True)
    report, robot, log = run(scene, robot=robot)
    assert report.reason == "unsure" and robot.done == [] and robot.refused
    assert "refused" in branches(log) and report.actions == 0


def test_a_failed_perturbation_ends_the_episode():
    scene = Scene([View(trace(cable_to(1), weak=15))])
    report, _robot, _log = run(scene, robot=Robot(scene, fail=True))
    assert report.outcome == "failed" and report.reason == "manipulation_failure"


@pytest.mark.parametrize(
    ("view", "back_to", "kind"),
    [
        (View(trace(line(PLUG, (90.0, 60.0), 30), termination="retrace")), None, "stopped"),
        (View(trace(line(PLUG, (90.0, 60.0), 30))), None, "no_adapter"),
        (View(trace(np.vstack([line(PLUG, (60, 60), 15), line((100, 60), (126, 100), 10)]))), None, "jump"),
        (View(trace(cable_to(1)), [trace(other_cable(1))]), None, "shared_adapter"),
        (View(trace(cable_to(1))), (12.0, 110.0), "no_way_back"),
    ],
)
def test_each_measurable_doubt_triggers_a_look_again(view, back_to, kind):
    scene = Scene([view, View(trace(cable_to(1)))], back_to=back_to)
    if kind == "no_way_back":
        scene.back_to = back_to
    report, robot, log = run(scene, check_back=True)
    unsure = [d for d in log.decisions if d.branch == "unsure"]
    assert kind in [d.details["kind"] for d in unsure]
    assert len(robot.done) >= 1 and isinstance(robot.done[0], Perturbation)


def test_no_plug_found_moves_nothing():
    scene = Scene([View(trace(cable_to(1)))])
    report, robot, log = run(scene, EpisodeSpec(plug=(80.0, 10.0)))
    assert report.outcome == "failed" and report.reason == "no_plug"
    assert "nothing moved" in report.message
    assert robot.done == [] and robot.refused == [] and branches(log) == ["stop"]


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        (EpisodeSpec(), "needs the plug pixel"),
        (EpisodeSpec(plug=(500.0, 20.0)), "outside the 160 x 120 image"),
    ],
)
def test_bad_requests_are_refused_and_nothing_moves(spec, match):
    scene = Scene([View(trace(cable_to(1)))])
    report, robot, _log = run(scene, spec)
    assert report.outcome == "failed" and report.reason == "bad_request" and match in report.message
    assert robot.done == [] and robot.refused == []


def test_a_plug_that_is_not_a_pixel_is_refused_before_the_episode():
    with pytest.raises(ValueError, match="finite pixel"):
        EpisodeSpec(plug=(float("nan"), 3.0))
    with pytest.raises(ValueError, match="max_actions"):
        EpisodeSpec(plug=PLUG, max_actions=-1)
