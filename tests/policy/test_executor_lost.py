"""A primitive cut short because the executor went away (``executor_lost``): the policy counts it,
says so, waits (bounded) for the executor to be back, then looks afresh and decides again; it never
resends the interrupted primitive as it was. Played by the fakes of tests/policy/fakes.py."""

from __future__ import annotations

from typing import NoReturn

import pytest

from ltodo.policy.actions import CagePinchDilation, EndpointSeparation, Home
from ltodo.policy.base import EpisodeReport, EpisodeSpec, Policy, Ports
from ltodo.policy.ports import Decision, ListLog, MotionOutcome
from ltodo.policy.untangle import Untangle
from tests.policy.fakes import FakeCable, FakeRobot, FakeScene, line, ports_for

LOST = MotionOutcome(
    "executor_lost", "UNAVAILABLE", "no result: the executor's token is gone", planning_seconds=0.5
)


class _Robot:
    def __init__(self, outcome: MotionOutcome, back: bool) -> None:
        self.outcome, self.back = outcome, back
        self.ran: list = []
        self.waits: list[float] = []

    def run(self, action) -> MotionOutcome:
        self.ran.append(action)
        return self.outcome

    def wait_back(self, timeout: float) -> bool:
        self.waits.append(timeout)
        return self.back


class _Ended(Exception):
    pass


class _OnePrimitive(Policy):
    """Just enough of a policy to run one primitive, its decisions kept, the clock at 10 s."""

    task = "one-primitive, executor lost (test)"  # never registered

    def __init__(self, outcome: MotionOutcome, back: bool = True, spec: EpisodeSpec | None = None) -> None:
        self.robot = _Robot(outcome, back)
        self.log = ListLog()
        self.ports = Ports(None, None, None, self.robot, self.log, clock=lambda: 10.0)  # type: ignore[arg-type]
        self.actions, self.step, self.frame_stamp = 0, 1, 0
        self.compute, self.decisions = [], []
        self.ended: tuple[str, str, str] | None = None
        self._begin_recovery(spec or EpisodeSpec())

    def run(self, ports: Ports, spec: EpisodeSpec) -> EpisodeReport:
        raise AssertionError("these tests call _run_primitive directly, never run")

    def _finish(self, outcome: str, reason: str, message: str) -> NoReturn:
        self.ended = (outcome, reason, message)
        raise _Ended


def test_a_primitive_cut_short_is_counted_said_waited_for_and_not_resent():
    p = _OnePrimitive(LOST, spec=EpisodeSpec(executor_wait=45.0))
    outcome = p._run_primitive("knot", "dilate", Home(), since=9.0)
    assert outcome is LOST and p.ended is None
    assert p.robot.ran == [Home()], "sent once: the interrupted primitive is not sent again"
    assert p.robot.waits == [45.0], "waited for the executor, as long as the episode's spec says"
    assert p.actions == 1 and p.interruptions == 1 and p.compute == [1.5]
    assert [d.branch for d in p.log.decisions] == ["knot", "outcome", "executor_lost", "resume"]
    said, lost, resume = p.log.decisions[1:]
    assert said.outcome is LOST and said.reason.startswith("home: executor_lost")
    assert lost.outcome is LOST and "waiting up to 45 s" in lost.reason and "not resent" in lost.reason
    assert lost.details == {"interruptions": "1", "interrupted": "home"}
    assert "look at the scene afresh" in resume.reason and resume.details["waited_s"] == "0.000"


def test_the_policy_default_wait_applies_when_the_spec_gives_none():
    p = _OnePrimitive(LOST)
    p._run_primitive("knot", "dilate", Home(), since=9.0)
    assert p.robot.waits == [Policy.default_executor_wait]


def test_an_executor_that_does_not_come_back_ends_the_episode_with_a_clear_reason():
    p = _OnePrimitive(LOST, back=False, spec=EpisodeSpec(executor_wait=5.0))
    with pytest.raises(_Ended):
        p._run_primitive("knot", "dilate", Home(), since=9.0)
    assert p.ended == (
        "failed",
        "executor_lost",
        "the executor did not come back within 5 s after home was interrupted",
    )
    assert [d.branch for d in p.log.decisions] == ["knot", "outcome", "executor_lost"]


def test_a_state_mismatch_refusal_ends_the_episode_instead_of_trying_other_grasps():
    refusal = MotionOutcome("refused", "STATE_MISMATCH", "first setpoint 0.4 rad from the measured state")
    p = _OnePrimitive(refusal)
    with pytest.raises(_Ended):
        p._run_primitive("knot", "dilate", Home(), since=9.0)
    assert p.ended is not None and p.ended[:2] == ("failed", "robot_state_mismatch")
    assert p.actions == 0 and p.robot.waits == []


@pytest.mark.parametrize("wait", [-1.0, float("nan"), float("inf")])
def test_a_bad_executor_wait_is_refused(wait):
    with pytest.raises(ValueError, match="executor_wait"):
        EpisodeSpec(executor_wait=wait)


def _after(log, branch: str) -> list[Decision]:
    i = next(k for k, d in enumerate(log.decisions) if d.branch == branch)
    return log.decisions[i + 1 :]


def test_untangle_looks_afresh_after_an_interrupted_dilation_and_goes_on_to_the_end():
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)), knots=1, dilations_per_knot=2)])
    robot = FakeRobot(scene, lose_at={0})
    ports, robot, log = ports_for(scene, robot)
    report = Untangle().run(ports, EpisodeSpec(seed=7, executor_wait=30.0))
    assert report.outcome == "succeeded" and report.reason == "untangled", report.message
    assert len(robot.interrupted) == 1 and isinstance(robot.interrupted[0], CagePinchDilation)
    assert robot.waits == [30.0]
    # the interrupted dilation is counted, and the knot still needed its two full dilations
    assert [type(a) for a in robot.done] == [CagePinchDilation, CagePinchDilation, EndpointSeparation]
    assert report.actions == 4 and len(report.compute_seconds) == 4
    # after the resume the next decision is a fresh look at a new frame, not the same command
    nxt = _after(log, "resume")[0]
    assert nxt.branch == "observe"
    lost = next(d for d in log.decisions if d.branch == "executor_lost")
    assert nxt.frame_stamp > lost.frame_stamp and nxt.step == lost.step + 1


def test_an_interrupted_verification_move_is_not_taken_for_a_verification():
    # no knot: the first look asks for the verification reveal move, which is cut short; the
    # next "no knot" must verify again, not stop as "verified"
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)))])
    robot = FakeRobot(scene, lose_at={0})
    ports, robot, log = ports_for(scene, robot)
    report = Untangle().run(ports, EpisodeSpec(seed=7))
    assert report.outcome == "succeeded" and report.verified
    assert [type(a) for a in robot.interrupted] == [EndpointSeparation]
    assert [type(a) for a in robot.done] == [EndpointSeparation], "verification ran to its end once"
    steps = [d.branch for d in log.decisions if d.branch not in ("observe", "outcome")]
    assert steps == ["verify", "executor_lost", "resume", "verify", "done"]


def test_untangle_ends_as_executor_lost_when_the_executor_stays_away():
    scene = FakeScene([FakeCable(line((20, 60), (140, 60)), knots=1)])
    robot = FakeRobot(scene, lose_at={0}, back=False)
    ports, robot, log = ports_for(scene, robot)
    report = Untangle().run(ports, EpisodeSpec(seed=7, executor_wait=3.0))
    assert (report.outcome, report.reason, report.actions) == ("failed", "executor_lost", 1)
    assert "did not come back within 3 s" in report.message
    assert robot.done == [] and len(robot.asked) == 1, "nothing was sent after the loss"
    assert log.decisions[-1].branch == "stop"
