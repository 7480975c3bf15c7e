"""The demo task (ltodo/policy/demo_policy.py), played by the fakes of tests/policy/fakes.py: a demo
recorded on one cable is rolled out on a moved one (and among a distractor), and every way it can be
refused (no demo, a step without its trace, another image size, a point mapped off the image, no
cable, the plug away from every end) ends the episode with a reason and nothing moved."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest

from ltodo.policy.actions import PickPlace
from ltodo.policy.base import EpisodeSpec, make
from ltodo.policy.demo import DemoError, Demonstration, load_demo
from ltodo.policy.demo import PickPlace as DemoStep
from ltodo.policy.demo_policy import Demo
from tests.policy.fakes import CAMERA, FakeCable, FakeRobot, FakeScene, H, W, line, ports_for

DEMO_CABLE = line((20.0, 60.0), (140.0, 60.0), 61)  # 2 px steps along +x


def demo(steps=None, size=(W, H), start=(20.0, 60.0)) -> Demonstration:
    """Two steps on a straight cable: its end 20 px up at 40 px along it (arc length from the
    start), then a point 60 px along it 15 px down (the same)."""
    trace = tuple(map(tuple, DEMO_CABLE))
    steps = steps or (
        DemoStep((21.0, 60.0), (60.0, 40.0), "arc_length", trace),
        DemoStep((80.0, 60.0), (80.0, 75.0), "arc_length", trace),
    )
    return Demonstration(size, start, tuple(steps), mode="arc_length", endpoint="start")


def table_pixel(xyz) -> np.ndarray:
    """The pixel of a table point (the fake camera looks straight down)."""
    return CAMERA.project(np.asarray([xyz], float))[0]


def run(scene: FakeScene, spec: EpisodeSpec, robot: FakeRobot | None = None):
    ports, robot, log = ports_for(scene, robot)
    report = Demo().run(ports, spec)
    return report, robot, log


def test_the_demo_task_is_registered():
    assert isinstance(make("demo"), Demo)


def test_a_demo_maps_onto_a_moved_cable_and_runs_its_pick_and_place_steps():
    moved = line((20.0, 70.0), (140.0, 70.0), 61)  # the same cable 10 px lower
    scene = FakeScene([FakeCable(moved)])
    report, robot, log = run(scene, EpisodeSpec(demo=demo()))
    assert report.outcome == "succeeded" and report.reason == "done", report.message
    assert report.actions == 2 and all(isinstance(a, PickPlace) for a in robot.done)
    first, second = robot.done
    # step 1: the end (1 px along), put down 20 px above the point 40 px along
    assert np.allclose(table_pixel(first.pick.position)[:2], (21.0, 70.0), atol=1.5)
    assert np.allclose(table_pixel(first.place)[:2], (60.0, 50.0), atol=1.0)
    assert first.place[2] == pytest.approx(first.pick.position[2])  # put down at the grasp's height
    assert np.allclose(table_pixel(second.pick.position)[:2], (80.0, 70.0), atol=1.5)
    assert np.allclose(table_pixel(second.place)[:2], (80.0, 85.0), atol=1.0)
    branches = [d.branch for d in log.decisions]
    assert branches.count("look") == 3 and branches.count("map") == 2  # a look before every step, and after
    assert report.details["knot_type"] == "0_1" and report.details["modes"] == "arc_length,arc_length"


def test_the_plug_names_the_cable_of_interest_among_distractors():
    cable = line((20.0, 90.0), (140.0, 90.0), 61)
    distractor = line((20.0, 30.0), (140.0, 30.0), 61)
    scene = FakeScene([FakeCable(distractor), FakeCable(cable)])
    report, robot, _ = run(scene, EpisodeSpec(demo=demo(), plug=(22.0, 88.0)))
    assert report.outcome == "succeeded", report.message
    assert np.allclose(table_pixel(robot.done[0].pick.position)[:2], (21.0, 90.0), atol=1.5)
    # without a plug: the end nearest the demo's start, which is the distractor's here
    report, robot, _ = run(FakeScene([FakeCable(distractor), FakeCable(cable)]), EpisodeSpec(demo=demo()))
    assert np.allclose(table_pixel(robot.done[0].pick.position)[:2], (21.0, 30.0), atol=1.5)


def test_a_refused_grasp_is_tried_again_differently():
    scene = FakeScene([FakeCable(DEMO_CABLE)])
    robot = FakeRobot(scene, refuse=lambda a: "UNREACHABLE" if a.pick.arm == "right" else None)
    report, robot, log = run(scene, EpisodeSpec(demo=demo()), robot)
    assert report.outcome == "succeeded" and report.actions == 2
    assert robot.refused and all(a.pick.arm == "left" for a in robot.done)
    assert any(d.branch == "refused" for d in log.decisions)


@pytest.mark.parametrize(
    "spec, match",
    [
        (EpisodeSpec(), "needs a demonstration"),
        (
            EpisodeSpec(demo=demo(steps=[DemoStep((21.0, 60.0), (60.0, 40.0))])),
            r"\$\.steps\[0\]\.trace: missing",
        ),
        (EpisodeSpec(demo=demo(size=(W * 2, H * 2))), "recorded on a 320 x 240 image"),
        # 100 px beyond the start of the new cable's end: off the 160 x 120 image
        (
            EpisodeSpec(
                demo=demo(
                    steps=[DemoStep((21.0, 60.0), (21.0, 0.0), "arc_length", tuple(map(tuple, DEMO_CABLE)))]
                )
            ),
            r"\$\.steps\[0\]\.place: maps by arc_length to .* off the 160 x 120 image",
        ),
    ],
)
def test_an_unusable_demo_moves_nothing(spec, match):
    moved = line((20.0, 40.0), (140.0, 40.0), 61)  # the second demo's place maps 20 px higher: y < 0
    scene = FakeScene([FakeCable(moved)])
    report, robot, _ = run(scene, spec)
    assert report.outcome == "failed" and report.reason == "bad_demo"
    assert re.search(match, report.message), report.message
    assert "nothing moved" in report.message and robot.asked == []


def test_no_cable_or_a_plug_away_from_every_end_moves_nothing():
    report, robot, _ = run(FakeScene([FakeCable(DEMO_CABLE)], empty=True), EpisodeSpec(demo=demo()))
    assert (report.outcome, report.reason) == ("failed", "no_cable") and robot.asked == []
    assert "no cable end seen before step 1; nothing moved" in report.message
    report, robot, _ = run(FakeScene([FakeCable(DEMO_CABLE)]), EpisodeSpec(demo=demo(), plug=(80.0, 110.0)))
    assert report.reason == "no_cable" and "within 60 px of (80.0,110.0)" in report.message
    assert robot.asked == []


def test_a_step_trace_is_part_of_the_demo_file(tmp_path):
    d = demo()
    path = tmp_path / "d.json"
    path.write_text(d.to_json())
    back = load_demo(path)
    assert back.steps[1].trace is not None and np.allclose(back.steps[1].trace, DEMO_CABLE)
    assert replace(back, steps=tuple(replace(s, trace=None) for s in back.steps)) == replace(
        d, steps=tuple(replace(s, trace=None) for s in d.steps)
    )
    bad = d.to_dict()
    bad["steps"][0]["trace"] = [[1.0, 2.0], [W + 5.0, 2.0]]
    with pytest.raises(DemoError, match=r"\$\.steps\[0\]\.trace\[1\]: pixel .* off the 160 x 120 image"):
        Demonstration.from_dict(bad)
    bad["steps"][0]["trace"] = "no"
    with pytest.raises(DemoError, match=r"\$\.steps\[0\]\.trace: must be a list of pixels"):
        Demonstration.from_dict(bad)


def test_the_shipped_overhand_demo_parses_and_maps_onto_itself():
    from pathlib import Path

    from ltodo.policy.demo import map_demo
    from ltodo.policy.demo_policy import context_of

    d = load_demo(Path(__file__).resolve().parents[2] / "assets/demos/overhand.json")
    assert [s.mode for s in d.steps] == ["arc_length", "arc_length", "crossing_fraction", "crossing_fraction"]
    assert d.endpoint == "start" and all(s.trace is not None for s in d.steps)
    for step in d.steps:
        ctx = context_of(np.asarray(step.trace))
        one = replace(d, start=step.trace[0], steps=(step,))
        m = map_demo(one, ctx, ctx, d.image_size).steps[0]
        assert np.allclose(m.pick, step.pick, atol=0.5) and np.allclose(m.place, step.place, atol=0.5)
