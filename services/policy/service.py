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


def motion_check_commands(seed: int, moves: int) -> list[motion_pb2.MotionCommand]:
    """Home, ``moves`` random two-arm joint moves, home: the motion-check episode's commands."""
    rng = np.random.default_rng(seed)
    both = motion_pb2.ARM_BOTH
    commands = [motion_pb2.MotionCommand(home=motion_pb2.Home(arm=both))]
    for left, right in zip(yumi.random_targets(rng, moves), yumi.random_targets(rng, moves), strict=True):
        commands.append(
            motion_pb2.MotionCommand(
                joint_move=motion_pb2.JointMove(
                    arm=both,
                    left=motion_pb2.JointVector(values=left.tolist()),
                    right=motion_pb2.JointVector(values=right.tolist()),
                    speed_scale=0.5,
                )
            )
        )
    commands.append(motion_pb2.MotionCommand(home=motion_pb2.Home(arm=both)))
    return commands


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
        total_setpoints = 0
        for command in motion_check_commands(request.seed, moves):
            motion = self.executor.run(command)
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
