"""Zenoh adapter of the policy: runs episodes on request.

Until perception, topology and the primitives land, the only task is ``motion-check``: home both
arms, move them through a few seeded random joint targets, home again, and report what the executor
streamed. It is the smallest honest loop through the real stack (policy -> executor -> setpoints),
not an untangling episode; ``untangle`` answers ERROR_CODE_UNSUPPORTED until issues 3-6 land.
"""

from __future__ import annotations

import logging

import numpy as np

from ltodo import yumi
from ltodo_msgs import common_pb2, motion_pb2, policy_pb2
from services.executor_client import DECLARATIONS as EXECUTOR_DECLARATIONS
from services.executor_client import ExecutorClient
from services.runtime.node import Service, ServiceContext
from services.runtime.node import main as run_main
from services.runtime.registry import Declaration

log = logging.getLogger(__name__)

EPISODE_KEY = "ltodo/policy/episode"
STATUS_KEY = "ltodo/policy/status"


REDRAWS = 10  # random targets drawn per move before a move the executor keeps refusing fails the episode


def _home() -> motion_pb2.MotionCommand:
    return motion_pb2.MotionCommand(home=motion_pb2.Home(arm=motion_pb2.ARM_BOTH))


def _joint_move(left: np.ndarray, right: np.ndarray) -> motion_pb2.MotionCommand:
    return motion_pb2.MotionCommand(
        joint_move=motion_pb2.JointMove(
            arm=motion_pb2.ARM_BOTH,
            left=motion_pb2.JointVector(values=left.tolist()),
            right=motion_pb2.JointVector(values=right.tolist()),
            speed_scale=0.5,
        )
    )


def motion_check_moves(rng: np.random.Generator):
    """An endless stream of random two-arm joint moves (the motion-check episode's exercise)."""
    while True:
        (left,) = yumi.random_targets(rng, 1)
        (right,) = yumi.random_targets(rng, 1)
        yield _joint_move(left, right)


class Policy(Service):
    """Serves ``ltodo/policy/episode`` and publishes progress on ``ltodo/policy/status``."""

    name = "policy"
    declarations = [
        Declaration(EPISODE_KEY, "queryable"),
        Declaration(STATUS_KEY, "publisher"),
        *EXECUTOR_DECLARATIONS,
    ]
    capabilities = ["motion-check"]

    def run(self, ctx: ServiceContext) -> None:
        self.ctx = ctx
        self.executor = ExecutorClient(ctx.bus)
        self.status = ctx.publisher(STATUS_KEY)
        self.episodes = 0
        ctx.queryable(EPISODE_KEY, self.episode)

    def episode(self, request: policy_pb2.EpisodeRequest) -> policy_pb2.EpisodeStatus:
        """Run one episode to its end and return its final status."""
        self.episodes += 1
        status = policy_pb2.EpisodeStatus(
            episode_id=self.episodes, outcome=policy_pb2.EPISODE_OUTCOME_RUNNING
        )
        if request.task != "motion-check":
            status.outcome = policy_pb2.EPISODE_OUTCOME_FAILED
            status.error.code = common_pb2.ERROR_CODE_UNSUPPORTED
            status.error.message = (
                f"task {request.task!r} is not available yet; this build runs 'motion-check' "
                "(untangling needs the simulator, perception and topology issues)"
            )
            return status
        moves = request.max_actions or 3
        draws = motion_check_moves(np.random.default_rng(request.seed))
        total_setpoints = 0
        plan: list[motion_pb2.MotionCommand | None] = [_home(), *([None] * moves), _home()]
        for planned in plan:
            # A random target the executor refuses as colliding (an arm through the other, the
            # table or the body) moved nothing: draw another, as a user exercising the robot would.
            for _ in range(REDRAWS if planned is None else 1):
                command = next(draws) if planned is None else planned
                motion = self.executor.run(command)
                refused = not motion.ack.accepted and motion.ack.error.code == common_pb2.ERROR_CODE_COLLISION
                if not (planned is None and refused):
                    break
                status.details.add(key="redrawn", value=motion.ack.error.message[:200])
            status.actions += 1
            status.last_action = command.WhichOneof("primitive")
            if (
                not motion.ack.accepted
                or motion.result is None
                or (motion.result.status != motion_pb2.MOTION_STATUS_SUCCEEDED)
            ):
                status.outcome = policy_pb2.EPISODE_OUTCOME_FAILED
                status.error.CopyFrom(motion.ack.error if not motion.ack.accepted else motion.result.error)
                return status
            if len(motion.setpoints) != motion.result.setpoints_sent:
                status.outcome = policy_pb2.EPISODE_OUTCOME_FAILED
                status.error.code = common_pb2.ERROR_CODE_INTERNAL
                status.error.message = (
                    f"received {len(motion.setpoints)} of {motion.result.setpoints_sent} setpoints"
                )
                return status
            total_setpoints += len(motion.setpoints)
            self.status.put(status)
        status.outcome = policy_pb2.EPISODE_OUTCOME_SUCCEEDED
        status.details.add(key="setpoints", value=str(total_setpoints))
        status.details.add(key="task", value="motion-check (joint moves only, no cable manipulation yet)")
        self.status.put(status)
        return status


def main() -> int:
    """Entry point of ``python -m services.policy``."""
    return run_main(Policy)
