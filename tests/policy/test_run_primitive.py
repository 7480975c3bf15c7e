"""``Policy._run_primitive`` (ltodo/policy/base.py), the one way every task runs a primitive:
refusals come back uncounted, accepted primitives are counted and timed from the caller's capture,
a failed one ends the episode."""

from __future__ import annotations

from typing import NoReturn

import pytest

from ltodo.policy.actions import Home
from ltodo.policy.base import EpisodeReport, EpisodeSpec, Policy, Ports
from ltodo.policy.ports import Decision, ListLog, MotionOutcome


class _Robot:
    def __init__(self, outcome: MotionOutcome) -> None:
        self.outcome = outcome
        self.ran: list = []

    def run(self, action) -> MotionOutcome:
        self.ran.append(action)
        return self.outcome


class _Ended(Exception):
    pass


class _OnePrimitive(Policy):
    """Just enough of a policy to run primitives: decisions to a list, the clock at 10 s."""

    task = "one-primitive (test)"  # never registered

    def __init__(self, outcome: MotionOutcome) -> None:
        self.robot = _Robot(outcome)
        self.log = ListLog()
        self.ports = Ports(None, None, None, self.robot, self.log, clock=lambda: 10.0)  # type: ignore[arg-type]
        self.actions = 0
        self.compute = []
        self.ended: tuple[str, str, str] | None = None

    def run(self, ports: Ports, spec: EpisodeSpec) -> EpisodeReport:
        raise AssertionError("these tests call _run_primitive directly, never run")

    def _decide(self, branch: str, reason: str, **kw) -> Decision:
        d = Decision(0, self.actions, branch, reason, **kw)
        self.log.publish(d)
        return d

    def _finish(self, outcome: str, reason: str, message: str) -> NoReturn:
        self.ended = (outcome, reason, message)
        raise _Ended


def test_a_refused_primitive_is_said_once_and_not_counted():
    p = _OnePrimitive(MotionOutcome("refused", "COLLISION", "would hit"))
    outcome = p._run_primitive("knot", "dilate", Home(), since=9.0, knot_type="3_1")
    assert outcome.status == "refused" and p.robot.ran == [Home()]
    assert [(d.branch, d.reason, d.knot_type) for d in p.log.decisions] == [("knot", "dilate", "3_1")]
    assert p.actions == 0 and p.compute == [] and p.ended is None


def test_an_accepted_primitive_is_counted_timed_from_the_capture_and_its_outcome_said():
    p = _OnePrimitive(MotionOutcome("stopped", message="tension", planning_seconds=0.25))
    outcome = p._run_primitive("perturb", "look again", Home(), since=9.5)
    assert outcome.status == "stopped" and p.actions == 1 and p.compute == [0.75]
    first, said = p.log.decisions
    assert (first.branch, first.actions, first.action) == ("perturb", 0, Home())
    assert (said.branch, said.reason, said.actions, said.compute_seconds) == (
        "outcome",
        "home: stopped (tension)",
        1,
        0.75,
    )
    assert said.outcome is outcome


def test_compute_time_is_never_negative():
    p = _OnePrimitive(MotionOutcome("succeeded"))
    p._run_primitive("knot", "dilate", Home(), since=11.0)
    assert p.compute == [0.0] and p.log.decisions[-1].reason == "home: succeeded"


def test_a_failed_primitive_ends_the_episode_as_a_manipulation_failure():
    p = _OnePrimitive(MotionOutcome("failed", "INTERNAL", "the arm stopped"))
    with pytest.raises(_Ended):
        p._run_primitive("knot", "dilate", Home(), since=9.0)
    assert p.actions == 1 and p.ended == (
        "failed",
        "manipulation_failure",
        "home failed: INTERNAL the arm stopped",
    )
    assert [d.branch for d in p.log.decisions] == ["knot", "outcome"]


class _SaysDecisions(_OnePrimitive):
    """The base class's ``_decide``: on the policy's step and frame, kept and published."""

    _decide = Policy._decide

    def __init__(self, outcome: MotionOutcome) -> None:
        super().__init__(outcome)
        self.step, self.frame_stamp, self.decisions = 3, 1234, []


def test_the_base_decide_says_each_decision_on_the_current_step_and_frame():
    p = _SaysDecisions(MotionOutcome("succeeded"))
    p._run_primitive("knot", "dilate", Home(), since=9.0, knot_type="3_1")
    assert p.decisions == p.log.decisions
    assert [(d.step, d.actions, d.branch, d.frame_stamp) for d in p.decisions] == [
        (3, 0, "knot", 1234),
        (3, 1, "outcome", 1234),
    ]
    assert p.decisions[0].knot_type == "3_1" and p.decisions[1].outcome.status == "succeeded"
