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
    image (None: not given)."""

    seed: int = 0
    max_actions: int = 0
    time_limit: float = 0.0
    plug: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.plug is not None and not (
            len(self.plug) == 2 and all(math.isfinite(float(v)) for v in self.plug)
        ):
            raise ValueError(f"plug must be a finite pixel (x, y), got {self.plug!r}")
        if self.max_actions < 0:
            raise ValueError(f"max_actions must be >= 0, got {self.max_actions}")
        if not (self.time_limit >= 0.0):  # also refuses NaN
            raise ValueError(f"time_limit must be >= 0 s, got {self.time_limit}")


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


class Policy(abc.ABC):
    """One task's decision loop over :class:`Ports`.

    A policy that moves the cable runs each primitive through :meth:`_run_primitive`, so every
    task counts actions, times them and says their outcomes alike, and says each decision with
    :meth:`_decide`; it then sets ``ports``, ``actions``, ``compute``, ``step``, ``frame_stamp``
    and ``decisions`` in :meth:`run` and defines :meth:`_finish`."""

    task: ClassVar[str]
    default_actions: ClassVar[int] = 10

    ports: Ports
    actions: int  # primitives the robot accepted so far
    compute: list[float]  # per accepted primitive: seconds from its frame's capture to its plan
    step: int  # the policy's own steps (one per look at the cable), from 1
    frame_stamp: int  # the stamp of the frame the current decisions are made on
    decisions: list[Decision]  # every decision said so far, in order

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

    def _finish(self, outcome: str, reason: str, message: str) -> NoReturn:
        """End the episode (defined by the policies that run primitives)."""
        raise NotImplementedError(f"{type(self).__name__} cannot end an episode early")

    def _run_primitive(self, branch: str, reason: str, action: Action, since: float, **kw) -> MotionOutcome:
        """Decide ``action`` (a ``branch`` decision with ``reason`` and ``kw``), run it and record
        what the robot did with it.

        A refused primitive moved nothing: it is returned as it is, uncounted, and what to try
        next (and how to say the refusal) is the caller's. An accepted one is counted, its compute
        time recorded (from ``since``, the capture of the frame it was chosen on, to its planned
        motion) and its outcome said; a failed one ends the episode (``manipulation_failure``)."""
        decided = self.ports.clock()
        self._decide(branch, reason, action=action, **kw)
        outcome = self.ports.robot.run(action)
        if outcome.status == "refused":
            return outcome
        self.actions += 1
        planned_at = decided + outcome.planning_seconds
        self.compute.append(max(planned_at - since, 0.0))
        self._decide(
            "outcome",
            f"{action.name}: {outcome.status}" + (f" ({outcome.message})" if outcome.message else ""),
            action=action,
            outcome=outcome,
            compute_seconds=self.compute[-1],
        )
        if outcome.status == "failed":
            self._finish(
                "failed", "manipulation_failure", f"{action.name} failed: {outcome.code} {outcome.message}"
            )
        return outcome


POLICIES: dict[str, type[Policy]] = {}


def register(cls: type[Policy]) -> type[Policy]:
    """Class decorator: make ``cls`` available under ``cls.task``."""
    if cls.task in POLICIES:
        raise ValueError(f"task {cls.task!r} is registered twice")
    POLICIES[cls.task] = cls
    return cls


def make(task: str) -> Policy:
    """The policy for ``task``; :class:`UnknownTask` names the ones there are."""
    import ltodo.policy.inspect  # noqa: F401  (registers)
    import ltodo.policy.motion_check  # noqa: F401  (registers)
    import ltodo.policy.untangle  # noqa: F401  (registers)

    if task not in POLICIES:
        raise UnknownTask(f"unknown task {task!r}; available: {', '.join(sorted(POLICIES))}")
    return POLICIES[task]()
