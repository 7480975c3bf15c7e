"""Every branch of appendix Figure 8, played by fakes (tests/policy/fakes.py)."""

from __future__ import annotations

import numpy as np
import pytest

from ltodo.policy.actions import CagePinchDilation, EndpointSeparation, ExposureMove, Perturbation
from ltodo.policy.base import EpisodeSpec, UnknownTask, make
from ltodo.policy.untangle import Untangle, UntangleParameters
from tests.policy.fakes import CAMERA, FakeCable, FakeClock, FakeRobot, FakeScene, line, ports_for

SPEC = EpisodeSpec(seed=7)


def branches(log) -> list[str]:
    return [d.branch for d in log.decisions if d.branch not in ("observe", "outcome")]


def test_knot_is_dilated_until_gone_then_verified():
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)), knots=1, dilations_per_knot=3)])
    ports, robot, log = ports_for(scene)
    report = Untangle().run(ports, SPEC)
    assert report.outcome == "succeeded" and report.reason == "untangled" and report.verified
    kinds = [type(a) for a in robot.done]
    assert kinds == [CagePinchDilation] * 3 + [EndpointSeparation]
    for a in robot.done[:3]:
        assert a.distance == pytest.approx(UntangleParameters().dilation_distance) and not a.partial
        assert a.cage.arm != a.pinch.arm
    assert branches(log)[:3] == ["knot", "knot", "knot"] and branches(log)[-2:] == ["verify", "done"]
    assert report.actions == 4 and len(report.compute_seconds) == 4


def test_dilation_grasps_are_lifted_to_the_base_frame_across_the_cable():
    # A cable along image x (world -y) at image row 60, its top 0.99 m from the camera (f = 200 px):
    # world x = 0.42 + (59.5 - 60) * 0.99 / 200.
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)), knots=1, dilations_per_knot=1)])
    ports, robot, _log = ports_for(scene)
    Untangle().run(ports, SPEC)
    d = robot.done[0]
    for g in (d.cage, d.pinch):
        x, y, z = g.position
        assert x == pytest.approx(0.42 - 0.5 * 0.99 / 200, abs=1e-6)
        # the cable's top at 1 cm; 5 mm lower would put the fingertips in the table: 8 mm
        assert z == pytest.approx(0.008)
        # the cable runs along world y, so the fingers close along world x (yaw 0 or pi)
        assert abs(np.sin(g.yaw)) < 1e-6
    # the point further to +y goes to the left arm
    left = d.cage if d.cage.arm == "left" else d.pinch
    right = d.pinch if left is d.cage else d.cage
    assert left.position[1] > right.position[1]


def test_no_start_perturbs_within_a_10cm_square_and_looks_again():
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)))], hidden_ends=True)
    ports, robot, log = ports_for(scene)
    report = Untangle().run(ports, SPEC)
    first = robot.done[0]
    assert isinstance(first, Perturbation)
    assert max(abs(first.offset[0]), abs(first.offset[1])) <= 0.05 and first.offset[2] == 0.0
    assert branches(log)[0] == "no_start"
    assert report.outcome == "succeeded"
    # seeded: the same seed draws the same offset, another seed another one
    scene2 = FakeScene([FakeCable(line((20, 60), (140, 60)))], hidden_ends=True)
    ports2, robot2, _ = ports_for(scene2)
    Untangle().run(ports2, SPEC)
    assert robot2.done[0].offset == first.offset
    scene3 = FakeScene([FakeCable(line((20, 60), (140, 60)))], hidden_ends=True)
    ports3, robot3, _ = ports_for(scene3)
    Untangle().run(ports3, EpisodeSpec(seed=8))
    assert robot3.done[0].offset != first.offset


def test_nothing_in_view_is_refused_without_moving():
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)))], empty=True)
    ports, robot, log = ports_for(scene)
    report = Untangle().run(ports, SPEC)
    assert report.outcome == "failed" and report.reason == "no_cable" and report.actions == 0
    assert robot.done == [] and robot.refused == []


def test_trace_leaving_the_workspace_gets_an_exposure_move_towards_the_centre():
    scene = FakeScene([FakeCable(line((80, 60), (159, 60)), termination="edge")])
    ports, robot, log = ports_for(scene)
    report = Untangle().run(ports, SPEC)
    move = robot.done[0]
    assert isinstance(move, ExposureMove) and branches(log)[0] == "exit"
    centre = np.array(UntangleParameters().workspace_centre)
    before = np.linalg.norm(np.array(move.grasp.position[:2]) - centre)
    after = np.linalg.norm(np.array(move.place[:2]) - centre)
    assert after == pytest.approx(max(before - 0.10, 0.0), abs=1e-9)
    # the grasp is near the exit point (image right edge = world -y)
    assert move.grasp.position[1] < -0.3
    assert report.outcome == "succeeded"


@pytest.mark.parametrize("reverse", [False, True])
def test_trace_ending_at_the_image_border_is_an_exit_not_an_end(reverse):
    # The cable runs out of view at the left border: the tracer may call the cut an endpoint, and
    # "no knot" from a cable partly out of view would be a false termination.
    path = line((0, 60), (140, 60))
    scene = FakeScene([FakeCable(path[::-1] if reverse else path)])
    ports, robot, log = ports_for(scene)
    report = Untangle().run(ports, SPEC)
    move = robot.done[0]
    assert isinstance(move, ExposureMove) and branches(log)[0] == "exit"
    # the grasp is next to the border end (image left edge = world +y), not at the far end
    assert move.grasp.position[1] > 0.25
    assert branches(log)[1:] == ["verify", "done"] and report.outcome == "succeeded"


@pytest.mark.parametrize("termination", ["retrace", "step_limit"])
def test_retrace_gets_a_partial_dilation(termination):
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)), termination=termination)])
    ports, robot, log = ports_for(scene)
    Untangle().run(ports, SPEC)
    move = robot.done[0]
    assert isinstance(move, CagePinchDilation) and move.partial and move.distance == pytest.approx(0.05)
    assert branches(log)[0] == "retrace"


def test_no_knot_needs_a_verification_pass_before_stopping():
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)))])
    ports, robot, log = ports_for(scene)
    report = Untangle().run(ports, SPEC)
    assert [type(a) for a in robot.done] == [EndpointSeparation]
    assert report.verified and report.outcome == "succeeded" and branches(log) == ["verify", "done"]


def test_verification_that_disagrees_continues_the_loop():
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)))], knot_after_reveal=True)
    ports, robot, log = ports_for(scene)
    report = Untangle().run(ports, SPEC)
    assert [type(a) for a in robot.done] == [
        EndpointSeparation,
        CagePinchDilation,
        CagePinchDilation,
        EndpointSeparation,
    ]
    assert report.outcome == "succeeded" and report.verified


def test_verification_reads_the_cable_from_its_other_end_too():
    # one end's trace misses the knot (a skipped loop); from the other end it is seen
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)), knots=1, dilations_per_knot=1)])
    ports, robot, log = ports_for(scene)
    real = ports.topology.analyze

    def one_sided(frame, traces):
        t = real(frame, traces)
        if t.knotted and np.allclose(traces[0].start, (20, 60)):
            return type(t)(False, "0_1", 0)
        return t

    ports.topology.analyze = one_sided
    report = Untangle().run(ports, SPEC)
    said = [d.reason for d in log.decisions if d.branch == "verify"]
    assert any("other end" in r for r in said)
    assert [type(a) for a in robot.done][:2] == [EndpointSeparation, CagePinchDilation]
    assert report.outcome == "succeeded"


def test_a_trace_that_got_much_shorter_is_not_believed():
    # a U-shaped cable; after the reveal move the tracer jumps across the U (same two ends, half
    # the length), as it does when it skips a loop: its "no knot" is not believed
    u = np.vstack([line((20, 60), (140, 60)), line((140, 62), (140, 80), 5), line((140, 80), (20, 80))])
    scene = FakeScene([FakeCable(u)])
    ports, robot, log = ports_for(scene)
    real = ports.perception.trace

    def skipping(frame, starts=None):
        out = real(frame, starts)
        if len(robot.done) == 1:
            out.traces[0].path = np.vstack([out.traces[0].path[:10], out.traces[0].path[-10:]])
        return out

    ports.perception.trace = skipping
    Untangle().run(ports, SPEC)
    unclear = [d.reason for d in log.decisions if d.branch == "unclear"]
    assert unclear and "skipped" in unclear[0]


def test_a_trace_that_stops_at_a_false_end_is_traced_again_from_the_other_end():
    # After the first pull the tracer stops halfway, at a false end inside the knot (other ends
    # than any trace before), and that half has no knot; the cable's other end is still detected.
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)), knots=1, dilations_per_knot=2)])
    ports, robot, log = ports_for(scene)
    trace, analyze = ports.perception.trace, ports.topology.analyze

    def stopping(frame, starts=None):
        out = trace(frame, starts)
        if len(robot.done) == 1 and starts is None:
            out.traces[0].path = out.traces[0].path[:20]
        return out

    def half_unknotted(frame, traces):
        if len(traces[0].path) < 30:
            return type(analyze(frame, traces))(False, "0_1", 0)
        return analyze(frame, traces)

    ports.perception.trace, ports.topology.analyze = stopping, half_unknotted
    report = Untangle().run(ports, SPEC)
    retraced = [d for d in log.decisions if d.branch == "retraced"]
    assert retraced and "knot 3_1" in retraced[0].reason and "skipped" in retraced[0].reason
    assert [type(a) for a in robot.done] == [CagePinchDilation, CagePinchDilation, EndpointSeparation]
    assert report.outcome == "succeeded" and report.verified


def test_a_fragment_along_a_longer_trace_is_not_a_skipped_cable():
    # a false endpoint mid-cable gives a second trace that runs along the first one to its end
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)))])
    ports, robot, log = ports_for(scene)
    trace = ports.perception.trace

    def with_fragment(frame, starts=None):
        out = trace(frame, starts)
        full = out.traces[0]
        out.traces.append(type(full)(full.path[25:].copy(), "endpoint"))
        return out

    ports.perception.trace = with_fragment
    report = Untangle().run(ports, SPEC)
    assert [type(a) for a in robot.done] == [EndpointSeparation]
    assert branches(log) == ["verify", "done"] and report.verified


def test_distractor_cables_are_left_alone():
    knotted = FakeCable(line((20, 30), (140, 30)), knots=1, dilations_per_knot=1)
    distractor = FakeCable(line((20, 90), (140, 90)))
    scene = FakeScene([distractor, knotted])
    ports, robot, _log = ports_for(scene)
    report = Untangle().run(ports, SPEC)
    dilation = robot.done[0]
    # the dilation is on the knotted cable (image row 30: world x = 0.42 + 29.5 * 0.005)
    assert dilation.cage.position[0] == pytest.approx(0.42 + 29.5 * 0.99 / 200, abs=1e-6)
    assert report.outcome == "succeeded"


def test_unclear_topology_with_both_ends_visible_gets_endpoint_separation():
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)))], topology_error=1)
    ports, robot, log = ports_for(scene)
    Untangle().run(ports, SPEC)
    assert isinstance(robot.done[0], EndpointSeparation) and branches(log)[0] == "unclear"
    assert "no knot verdict" in next(d.reason for d in log.decisions if d.branch == "unclear")


def test_refused_grasp_tries_the_other_arm_and_says_so():
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)), knots=1, dilations_per_knot=1)])
    # the left arm cannot cage here: only dilations with the right arm caging are accepted
    refuse = lambda a: "UNREACHABLE" if isinstance(a, CagePinchDilation) and a.cage.arm == "left" else None  # noqa: E731
    robot = FakeRobot(scene, refuse=refuse)
    ports, robot, log = ports_for(scene, robot)
    report = Untangle().run(ports, SPEC)
    assert robot.refused and all(a.cage.arm == "left" for a in robot.refused)
    assert robot.done[0].cage.arm == "right"
    said = [d for d in log.decisions if d.branch == "refused"]
    assert said and "UNREACHABLE" in said[0].reason
    assert report.outcome == "succeeded"


def test_nothing_reachable_near_the_knot_drags_the_cable_into_reach():
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)), knots=1, dilations_per_knot=1)])
    state = {"dragged": False}

    def refuse(a):
        if isinstance(a, ExposureMove):
            state["dragged"] = True
            return None
        return None if state["dragged"] else "COLLISION"

    robot = FakeRobot(scene, refuse=refuse)
    ports, robot, log = ports_for(scene, robot)
    report = Untangle().run(ports, SPEC)
    assert isinstance(robot.done[0], ExposureMove)
    assert "into_reach" in branches(log)
    assert isinstance(robot.done[1], CagePinchDilation)
    assert report.outcome == "succeeded"
    assert len(report.compute_seconds) == report.actions  # the drag is an action like any other


def test_every_robot_answer_is_a_decision_in_order():
    """A recording of the decisions holds every answer the robot gave (refusals while dragging into
    reach included), in order: what a replay of the episode plays back."""
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)), knots=1, dilations_per_knot=1)])
    state = {"exposures": 0}

    def refuse(a):
        if isinstance(a, ExposureMove):
            state["exposures"] += 1
            return "COLLISION" if state["exposures"] == 1 else None  # the first drag is refused too
        return None if state["exposures"] > 1 else "COLLISION"

    robot = FakeRobot(scene, refuse=refuse)
    calls = []
    run = robot.run
    robot.run = lambda a: calls.append((a, (o := run(a)).status)) or o
    ports, robot, log = ports_for(scene, robot)
    Untangle().run(ports, SPEC)
    said = [(d.action, d.outcome.status) for d in log.decisions if d.outcome is not None]
    assert said == calls and len(calls) >= 4
    assert any("(into reach) refused" in d.reason for d in log.decisions)


def test_action_limit_stops_a_knot_that_never_comes_undone():
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)), knots=1, dilations_per_knot=100)])
    ports, robot, log = ports_for(scene)
    report = Untangle().run(ports, EpisodeSpec(seed=0, max_actions=5))
    assert report.outcome == "failed" and report.reason == "action_limit" and report.actions == 5
    assert len(robot.done) == 5 and branches(log)[-1] == "stop"


def test_time_limit_stops_the_episode():
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)), knots=1, dilations_per_knot=100)])
    ports, robot, _log = ports_for(scene, clock=FakeClock(10.0))
    report = Untangle().run(ports, EpisodeSpec(seed=0, time_limit=100.0))
    assert report.reason == "time_limit" and 0 < report.actions < 12


def test_a_failed_motion_ends_the_episode_as_a_manipulation_failure():
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)), knots=1)])
    ports, robot, _log = ports_for(scene, FakeRobot(scene, fail=True))
    report = Untangle().run(ports, SPEC)
    assert report.outcome == "failed" and report.reason == "manipulation_failure" and report.actions == 1


def test_working_end_is_kept_across_actions():
    # the knot sits near the path's end, so the policy makes that end the working end and traces
    # from it (a perception call with a start) for the rest of the episode
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)), knots=1, dilations_per_knot=3)])
    ports, robot, log = ports_for(scene)
    # the fake's grasps sit at a quarter and a half of the trace from its start: the start is nearer
    Untangle().run(ports, SPEC)
    # never needed a re-trace: the one start is the verification's look from the other end
    starts = [c for c in ports.perception.calls if c is not None]
    assert len(starts) == 1 and np.allclose(starts[0], [[140.0, 60.0]])
    scene2 = FakeScene([FakeCable(line((140, 60), (20, 60)), knots=1, dilations_per_knot=3)])
    ports2, robot2, log2 = ports_for(scene2)
    # flip the fake topology's grasps to the far half by tracing from the other end
    ports2.topology.analyze = _grasps_far_half(ports2.topology.analyze)
    Untangle().run(ports2, SPEC)
    starts = [c for c in ports2.perception.calls if c is not None]
    # every trace from the working end, but the verification's look from the other end at the end
    assert len(starts) > 1 and all(np.allclose(s[0], (20, 60)) for s in starts[:-1])
    assert np.allclose(starts[-1][0], (140, 60))
    assert "working_end" in branches(log2)


def _grasps_far_half(analyze):
    from ltodo.policy.ports import CableTopology, GraspPixel

    def wrapped(frame, traces):
        t = analyze(frame, traces)
        if not t.knotted:
            return t
        path = traces[0].path
        n = len(path)
        # a knot at the (20, 60) end of the cable, wherever the trace starts
        far = np.linalg.norm(path[0] - (20, 60)) > 1
        i, j = (n - 1 - n // 4, n - 1 - n // 2) if far else (n // 4, n // 2)
        return CableTopology(
            True,
            t.knot_type,
            3,
            [GraspPixel("cage", tuple(path[i]), i), GraspPixel("pinch", tuple(path[j]), j)],
        )

    return wrapped


def test_bad_requests_are_refused():
    with pytest.raises(UnknownTask, match="untangle"):
        make("untie-everything")
    with pytest.raises(ValueError, match="max_actions"):
        EpisodeSpec(max_actions=-1)
    with pytest.raises(ValueError, match="time_limit"):
        EpisodeSpec(time_limit=float("nan"))
    assert isinstance(make("untangle"), Untangle)


def test_camera_lift_inverts_projection():
    pts = np.array([[0.40, 0.10, 0.0], [0.55, -0.2, 0.02]])
    px = CAMERA.project(pts)
    depth = np.full((CAMERA.height, CAMERA.width), np.nan, np.float32)
    for (u, v), p in zip(px, pts, strict=True):
        depth[int(round(v)), int(round(u))] = 1.0 - p[2]
    lifted, valid = CAMERA.lift(px, depth, window=1)
    assert valid.all()
    # rounding the pixel for the depth lookup costs nothing here: depth is along the axis
    assert np.allclose(lifted, pts, atol=1e-9)
    # no depth: on the table plane, and said
    lifted, valid = CAMERA.lift(px, np.full_like(depth, np.nan))
    assert not valid.any() and np.allclose(lifted[:, 2], 0.0)
