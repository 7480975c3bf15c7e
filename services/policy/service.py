"""Zenoh adapter of the policy: runs episodes on request (``ltodo/policy/episode``).

The task names a policy of :mod:`ltodo.policy` (``untangle``, the default, ``inspect``, which
needs the request's ``plug_pixel``, or ``motion-check``, a smoke test of the arms); the request's
``tracer`` overrides the configured one; the service builds its ports over the bus
(:mod:`services.policy.ports`), runs it, publishes every decision on ``ltodo/policy/decision``
and the episode's progress on ``ltodo/policy/status``, and answers with the final
:class:`EpisodeStatus`. It never reads ground truth and never loads scenarios: whoever runs the
episode (``ltodo episode``, ``ltodo experiment``) sets the scene up and scores it.

One episode at a time: a request while one runs is answered ``ERROR_CODE_BUSY``. The first
status of an episode (``RUNNING``, no action yet) is published before the policy looks at
anything and carries the request (task, scenario, seed, max_actions) in its details: a recorder
starts the episode's file on it.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import threading
import time

from ltodo.policy.base import EpisodeSpec, Ports, UnknownTask, make
from ltodo_msgs import common_pb2, policy_pb2, trace_pb2
from services.executor_client import DECLARATIONS as EXECUTOR_DECLARATIONS
from services.policy.ports import (
    BusDecisionLog,
    BusPerception,
    BusTopology,
    ExecutorRobot,
    PortError,
    SimCamera,
)
from services.runtime.config import RuntimeConfig, setting
from services.runtime.node import Service, ServiceContext
from services.runtime.node import main as run_main
from services.runtime.registry import Declaration
from services.simulator.client import DECLARATIONS as STEP_DECLARATIONS

log = logging.getLogger(__name__)

EPISODE_KEY = "ltodo/policy/episode"
STATUS_KEY = "ltodo/policy/status"
DECISION_KEY = "ltodo/policy/decision"
DEFAULT_TASK = "untangle"
TRACERS = {trace_pb2.TRACER_KIND_LEARNED: "learned", trace_pb2.TRACER_KIND_ANALYTIC: "analytic"}


@dataclasses.dataclass
class PolicyConfig(RuntimeConfig):
    """Policy settings."""

    lockstep: bool = setting(
        True, "the simulator runs in lockstep: step it after each motion to let the cable settle"
    )
    settle_steps: int = setting(
        250, "physics steps after each motion before the next capture (lockstep), steps"
    )
    tracer: str = setting("learned", "tracer asked of perception: learned|analytic")
    time_limit: float = setting(900.0, "wall-clock limit of an episode when the request gives none, s")
    executor_wait: float = setting(
        120.0, "how long a primitive cut short by a lost executor waits for it to be back, s"
    )


class PolicyService(Service):
    """Serves ``ltodo/policy/episode``; publishes ``ltodo/policy/status`` and ``ltodo/policy/decision``."""

    name = "policy"
    config_class = PolicyConfig
    declarations = [
        Declaration(EPISODE_KEY, "queryable"),
        Declaration(STATUS_KEY, "publisher"),
        Declaration(DECISION_KEY, "publisher"),
        Declaration(
            "ltodo/sim/capture",
            "querier",
            request="ltodo_msgs.CaptureRequest",
            reply="ltodo_msgs.CaptureReply",
        ),
        Declaration(
            "ltodo/perception/trace",
            "querier",
            request="ltodo_msgs.TraceRequest",
            reply="ltodo_msgs.TraceReply",
        ),
        Declaration(
            "ltodo/topology/analyze",
            "querier",
            request="ltodo_msgs.TopologyRequest",
            reply="ltodo_msgs.TopologyReply",
        ),
        *EXECUTOR_DECLARATIONS,
        *STEP_DECLARATIONS,
    ]
    capabilities = ["untangle", "inspect", "demo", "motion-check"]

    def run(self, ctx: ServiceContext) -> None:
        self.ctx = ctx
        self.cfg: PolicyConfig = ctx.cfg  # type: ignore[assignment]
        if self.cfg.tracer not in ("learned", "analytic"):
            raise ValueError(f"tracer must be learned or analytic, got {self.cfg.tracer!r}")
        self.status_pub = ctx.publisher(STATUS_KEY)
        self.decision_pub = ctx.publisher(DECISION_KEY)
        self.robot = ExecutorRobot(ctx.bus, lockstep=self.cfg.lockstep, settle_steps=self.cfg.settle_steps)
        self.episodes = 0
        self.busy = threading.Lock()
        ctx.details["tasks"] = ",".join(self.capabilities)
        ctx.queryable(EPISODE_KEY, self.episode)

    def episode(self, request: policy_pb2.EpisodeRequest) -> policy_pb2.EpisodeStatus:
        """Run one episode to its end and return its final status."""
        status = policy_pb2.EpisodeStatus(outcome=policy_pb2.EPISODE_OUTCOME_FAILED)
        task = request.task or DEFAULT_TASK
        try:
            policy = make(task)
        except UnknownTask as exc:
            status.error.CopyFrom(common_pb2.Error(code=common_pb2.ERROR_CODE_UNSUPPORTED, message=str(exc)))
            return status
        if not self.busy.acquire(blocking=False):
            status.error.CopyFrom(
                common_pb2.Error(code=common_pb2.ERROR_CODE_BUSY, message="an episode is running")
            )
            return status
        try:
            self.episodes += 1
            status.episode_id = self.episodes
            status.outcome = policy_pb2.EPISODE_OUTCOME_RUNNING
            plug = (request.plug_pixel.x, request.plug_pixel.y) if request.HasField("plug_pixel") else None
            tracer = TRACERS.get(request.tracer, self.cfg.tracer)
            try:
                demo = None
                if request.demo_json:
                    from ltodo.policy.demo import Demonstration

                    try:
                        obj = json.loads(request.demo_json)
                    except json.JSONDecodeError as exc:
                        raise ValueError(f"demo_json is not JSON: {exc}") from None
                    demo = Demonstration.from_dict(obj, "demo_json")  # DemoError is a ValueError
                spec = EpisodeSpec(
                    seed=request.seed,
                    max_actions=request.max_actions,
                    time_limit=self.cfg.time_limit,
                    plug=plug,
                    executor_wait=self.cfg.executor_wait,
                    demo=demo,
                )
            except ValueError as exc:
                status.outcome = policy_pb2.EPISODE_OUTCOME_FAILED
                status.error.CopyFrom(
                    common_pb2.Error(code=common_pb2.ERROR_CODE_MALFORMED, message=str(exc))
                )
                return status
            bus = self.ctx.bus
            ports = Ports(
                camera=SimCamera(bus),
                perception=BusPerception(bus, tracer),
                topology=BusTopology(bus),
                robot=self.robot,
                log=BusDecisionLog(self.decision_pub, self.status_pub, status, clock=time.time_ns),
            )
            log.info("episode %d: task %s, seed %d", status.episode_id, task, request.seed)
            started = policy_pb2.EpisodeStatus()
            started.CopyFrom(status)
            started.header.stamp_ns = time.time_ns()
            started.details.extend(
                common_pb2.KeyValue(key=k, value=str(v))
                for k, v in (
                    ("task", task),
                    ("scenario", request.scenario),
                    ("seed", request.seed),
                    ("max_actions", request.max_actions),
                )
            )
            self.status_pub.put(started)
            try:
                report = policy.run(ports, spec)
            except PortError as exc:
                status.outcome = policy_pb2.EPISODE_OUTCOME_FAILED
                status.error.CopyFrom(common_pb2.Error(code=common_pb2.ERROR_CODE_TIMEOUT, message=str(exc)))
                self.status_pub.put(status)
                return status
            status.outcome = (
                policy_pb2.EPISODE_OUTCOME_SUCCEEDED
                if report.outcome == "succeeded"
                else policy_pb2.EPISODE_OUTCOME_FAILED
            )
            status.actions = report.actions
            details = {
                "task": task,
                "reason": report.reason,
                "verified": str(report.verified).lower(),
                "message": report.message,
                "compute_seconds": ",".join(f"{c:.3f}" for c in report.compute_seconds),
                **report.details,
            }
            status.details.extend(common_pb2.KeyValue(key=k, value=v) for k, v in details.items())
            if report.outcome != "succeeded":
                status.error.CopyFrom(common_pb2.Error(code=common_pb2.ERROR_CODE_OK, message=report.message))
            self.status_pub.put(status)
            log.info(
                "episode %d: %s (%s) after %d actions",
                status.episode_id,
                report.outcome,
                report.reason,
                report.actions,
            )
            return status
        finally:
            self.busy.release()


def main() -> int:
    """Entry point of ``python -m services.policy``."""
    return run_main(PolicyService)
