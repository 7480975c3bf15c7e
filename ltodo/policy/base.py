"""Policies as one family: a base class, the ports they run on, what an episode reports, a registry.

A policy is chosen by its task name (``untangle``, ``motion-check``); ``services/policy`` looks it
up here, builds the ports over the bus and calls :meth:`Policy.run`. A new task is a subclass with a
``task`` name, registered with :func:`register`; nothing in the service changes.
"""

from __future__ import annotations

import abc
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar, NoReturn

from ltodo.policy.actions import Action
from ltodo.policy.ports import Camera, Decision, DecisionLog, MotionOutcome, Perception, Robot, Topology


class UnknownTask(ValueError):
    """No policy is registered under the requested task name."""


@dataclass
class Ports:
    """Everything a policy may touch. Ground truth is not among them, by design."""

    camera: Camera
    perception: Perception
    topology: Topology
    robot: Robot
    log: DecisionLog
    clock: Callable[[], float] = time.monotonic


@dataclass(frozen=True)
class EpisodeSpec:
    """What the caller asks of one episode: a seed for the policy's own random draws, an action
    budget (0: the policy's default), a wall-clock limit in seconds (0: the policy's default) and,
    for tasks about one cable (``inspect``), the pixel of its free end ("plug") in the camera's
    image (None: not given), and how long to wait for a lost executor to be back before the
    episode ends (``executor_wait`` seconds; 0: the policy's default); for the ``demo`` task, the
    demonstration to roll out (``demo``; the plug then names the cable of interest's end)."""

    seed: int = 0
    max_actions: int = 0
    time_limit: float = 0.0
    plug: tuple[float, float] | None = None
    executor_wait: float = 0.0
    demo: object | None = None  # task "demo": the ltodo.policy.demo.Demonstration to roll out

    def __post_init__(self) -> None:
        if self.plug is not None and not (
            len(self.plug) == 2 and all(math.isfinite(float(v)) for v in self.plug)
        ):
            raise ValueError(f"plug must be a finite pixel (x, y), got {self.plug!r}")
        if self.max_actions < 0:
            raise ValueError(f"max_actions must be >= 0, got {self.max_actions}")
        if not (self.time_limit >= 0.0):  # also refuses NaN
            raise ValueError(f"time_limit must be >= 0 s, got {self.time_limit}")
        if not (math.isfinite(self.executor_wait) and self.executor_wait >= 0.0):
            raise ValueError(f"executor_wait must be a finite number >= 0 s, got {self.executor_wait}")


@dataclass
class EpisodeReport:
    """How an episode ended. ``outcome``: ``succeeded`` or ``failed``; ``reason`` says why in a word
    (``untangled``, ``action_limit``, ``time_limit``, ``manipulation_failure``, ``done``, ...)."""

    outcome: str
    reason: str
    actions: int
    message: str = ""
    verified: bool = False
    compute_seconds: list[float] = field(default_factory=list)  # capture to planned motion, per action
    decisions: list[Decision] = field(default_factory=list)
    details: dict[str, str] = field(default_factory=dict)


class EpisodeStop(Exception):
    """Raised by :meth:`Policy._finish` to end an episode; carries its report."""

    def __init__(self, report: EpisodeReport) -> None:
        super().__init__(report.reason)
        self.report = report


class Policy(abc.ABC):
    """One task's decision loop over :class:`Ports`.

    A policy that moves the cable runs each primitive through :meth:`_run_primitive`, so every
    task counts actions, times them and says their outcomes alike, and says each decision with
    :meth:`_decide`; it then sets ``ports``, ``actions``, ``compute``, ``step``, ``frame_stamp``
    and ``decisions`` in :meth:`run`, ends the episode with :meth:`_finish` wherever it is, and
    returns the report of the :class:`EpisodeStop` that raises."""

    task: ClassVar[str]
    default_actions: ClassVar[int] = 10
    #: seconds to wait for a lost executor to be back when the episode's spec gives none: a
    #: restarted executor is ready in seconds; a robot cell restarted by hand takes minutes
    default_executor_wait: ClassVar[float] = 120.0

    ports: Ports
    actions: int  # primitives the robot accepted so far
    compute: list[float]  # per accepted primitive: seconds from its frame's capture to its plan
    step: int  # the policy's own steps (one per look at the cable), from 1
    frame_stamp: int  # the stamp of the frame the current decisions are made on
    decisions: list[Decision]  # every decision said so far, in order
    executor_wait: float = default_executor_wait  # set per episode by :meth:`_begin_recovery`
    interruptions: int = 0  # primitives cut short by a lost executor this episode

    @abc.abstractmethod
    def run(self, ports: Ports, spec: EpisodeSpec) -> EpisodeReport:
        """Run one episode to its end."""

    def _decide(self, branch: str, reason: str, **kw) -> Decision:
        """Record one decision (a ``branch`` with its ``reason`` and :class:`Decision` fields
        ``kw``) on the current step and frame, and publish it."""
        d = Decision(self.step, self.actions, branch, reason, frame_stamp=self.frame_stamp, **kw)
        self.decisions.append(d)
        self.ports.log.publish(d)
        return d

    def _begin_episode(self, ports: Ports, spec: EpisodeSpec, max_actions: int, time_limit: float) -> None:
        """The state every primitive-running policy starts an episode with: its ports, the action
        budget and time limit (the spec's, else the policy's ``max_actions`` / ``time_limit``),
        counters, decisions and compute times, and the executor recovery of
        :meth:`_begin_recovery`."""
        self.ports = ports
        self.max_actions = spec.max_actions or max_actions
        self.time_limit = spec.time_limit or time_limit
        self.t_start = ports.clock()
        self.actions = 0
        self.step = 0
        self.frame_stamp = 0
        self.decisions: list[Decision] = []
        self.compute: list[float] = []
        self._begin_recovery(spec)

    def _begin_recovery(self, spec: EpisodeSpec) -> None:
        """Set the episode's bound on waiting for a lost executor and reset the interruptions
        (called by :meth:`run` of the policies that run primitives)."""
        self.executor_wait = spec.executor_wait or self.default_executor_wait
        self.interruptions = 0

    def _finish(
        self,
        outcome: str,
        reason: str,
        message: str,
        *,
        verified: bool = False,
        details: dict[str, str] | None = None,
    ) -> NoReturn:
        """End the episode from anywhere in the loop: say it (``done`` when it succeeded, else
        ``stop``) and raise :class:`EpisodeStop` with the report, which :meth:`run` returns.
        :meth:`_report_details` adds what the task keeps beside ``details``."""
        self._decide(
            "done" if outcome == "succeeded" else "stop", f"{reason}: {message}", details=details or {}
        )
        raise EpisodeStop(
            EpisodeReport(
                outcome=outcome,
                reason=reason,
                actions=self.actions,
                message=message,
                verified=verified,
                compute_seconds=self.compute,
                decisions=self.decisions,
                details={**self._report_details(), **(details or {})},
            )
        )

    def _report_details(self) -> dict[str, str]:
        """Task-specific details every report of the episode carries (none by default)."""
        return {}

    def _run_primitive(self, branch: str, reason: str, action: Action, since: float, **kw) -> MotionOutcome:
        """Decide ``action`` (a ``branch`` decision with ``reason`` and ``kw``), run it and record
        what the robot did with it.

        A refused primitive moved nothing: it is returned as it is, uncounted, and what to try
        next (and how to say the refusal) is the caller's; except a refusal because the robot is
        not where the executor would start the motion (``STATE_MISMATCH``), which no other grasp
        can mend: it ends the episode (``robot_state_mismatch``). An accepted one is counted, its
        compute time recorded (from ``since``, the capture of the frame it was chosen on, to its
        planned motion) and its outcome said; a failed one ends the episode
        (``manipulation_failure``). One cut short by a lost executor (``executor_lost``) is
        counted too (it may have moved the robot), then :meth:`_recover` waits for the executor
        and the outcome is returned: the caller must look again before it decides anything, and
        never resend the primitive as it was."""
        decided = self.ports.clock()
        self._decide(branch, reason, action=action, **kw)
        outcome = self.ports.robot.run(action)
        if outcome.status == "refused":
            if outcome.code == "STATE_MISMATCH":
                self._refused_on_state(action, outcome)
            return outcome
        self._count(action, outcome, decided + outcome.planning_seconds, since)
        return outcome

    def _count(
        self, action: Action, outcome: MotionOutcome, planned_at: float, since: float, note: str = ""
    ) -> None:
        """Count an accepted (or possibly started) primitive, say its outcome and act on it: a
        failure ends the episode, a lost executor is waited for (:meth:`_recover`)."""
        self.actions += 1
        self.compute.append(max(planned_at - since, 0.0))
        self._decide(
            "outcome",
            f"{action.name}{note}: {outcome.status}" + (f" ({outcome.message})" if outcome.message else ""),
            action=action,
            outcome=outcome,
            compute_seconds=self.compute[-1],
        )
        if outcome.status == "failed":
            self._finish(
                "failed", "manipulation_failure", f"{action.name} failed: {outcome.code} {outcome.message}"
            )
        if outcome.status == "executor_lost":
            self._recover(action, outcome)

    def _refused_on_state(self, action: Action, outcome: MotionOutcome) -> NoReturn:
        """The executor refused because the measured robot state is not its start: end the episode."""
        self._decide(
            "refused",
            f"{action.name} refused: the robot is not where the executor would start it ({outcome.message})",
            action=action,
            outcome=outcome,
        )
        self._finish(
            "failed",
            "robot_state_mismatch",
            f"{action.name} refused: measured robot state differs from the executor's ({outcome.message})",
        )

    def _recover(self, action: Action, outcome: MotionOutcome) -> None:
        """The executor went away during ``action``: wait (at most :attr:`executor_wait` s) for it
        to be back, saying so in a decision, or end the episode (``executor_lost``). Whatever of
        the primitive was done is left as it is: the scene is looked at afresh and decided on
        again, since resending it as it was would repeat a half-done grasp or pull blindly."""
        self.interruptions += 1
        wait = self.executor_wait
        t0 = self.ports.clock()
        details = {"interruptions": str(self.interruptions), "interrupted": action.name}
        self._decide(
            "executor_lost",
            f"the executor went away during {action.name} ({outcome.message}); waiting up to "
            f"{wait:.0f} s for it to be back, then a fresh look (the primitive is not resent)",
            action=action,
            outcome=outcome,
            details=details,
        )
        back = self.ports.robot.wait_back(wait)
        waited = max(self.ports.clock() - t0, 0.0)
        if not back:
            self._finish(
                "failed",
                "executor_lost",
                f"the executor did not come back within {wait:.0f} s after {action.name} was interrupted",
            )
        self._decide(
            "resume",
            f"the executor is back after {waited:.1f} s: look at the scene afresh and decide again "
            f"({action.name} was interrupted and is not resent)",
            details={**details, "waited_s": f"{waited:.3f}"},
        )


POLICIES: dict[str, type[Policy]] = {}


def register(cls: type[Policy]) -> type[Policy]:
    """Class decorator: make ``cls`` available under ``cls.task``."""
    if cls.task in POLICIES:
        raise ValueError(f"task {cls.task!r} is registered twice")
    POLICIES[cls.task] = cls
    return cls


def make(task: str) -> Policy:
    """The policy for ``task``; :class:`UnknownTask` names the ones there are."""
    import ltodo.policy.demo_policy  # noqa: F401  (registers)
    import ltodo.policy.inspect  # noqa: F401  (registers)
    import ltodo.policy.motion_check  # noqa: F401  (registers)
    import ltodo.policy.untangle  # noqa: F401  (registers)

    if task not in POLICIES:
        raise UnknownTask(f"unknown task {task!r}; available: {', '.join(sorted(POLICIES))}")
    return POLICIES[task]()
