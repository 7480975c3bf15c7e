"""The motion-check task: the smallest loop through the real stack, kept as a smoke test.

Home both arms, move them through ``max_actions`` (default 3) seeded random joint targets, home
again. A random target the robot refuses as colliding moved nothing, so another is drawn (up to
:data:`REDRAWS` times), as a user exercising the robot would. No cable is touched.
"""

from __future__ import annotations

import numpy as np

from ltodo import yumi
from ltodo.policy.actions import Home, JointMove
from ltodo.policy.base import EpisodeReport, EpisodeSpec, Policy, Ports, register
from ltodo.policy.ports import Decision

REDRAWS = 10


@register
class MotionCheck(Policy):
    task = "motion-check"
    default_actions = 3

    def run(self, ports: Ports, spec: EpisodeSpec) -> EpisodeReport:
        rng = np.random.default_rng(spec.seed)
        moves = spec.max_actions or self.default_actions
        actions = 0
        plan = [Home(), *([None] * moves), Home()]
        for planned in plan:
            for _ in range(1 if planned is not None else REDRAWS):
                if planned is None:
                    (left,) = yumi.random_targets(rng, 1)
                    (right,) = yumi.random_targets(rng, 1)
                    action = JointMove(tuple(left.tolist()), tuple(right.tolist()))
                else:
                    action = planned
                outcome = ports.robot.run(action)
                if not (planned is None and outcome.status == "refused" and outcome.code == "COLLISION"):
                    break
                ports.log.publish(
                    Decision(actions, actions, "redraw", outcome.message[:200], action, outcome=outcome)
                )
            actions += 1
            ports.log.publish(Decision(actions, actions, "move", action.name, action, outcome=outcome))
            if outcome.status != "succeeded":
                # a smoke test has nothing to look at again: a lost executor ends it, said as such
                reason = "executor_lost" if outcome.status == "executor_lost" else "manipulation_failure"
                return EpisodeReport("failed", reason, actions, f"{action.name}: {outcome.message}")
        return EpisodeReport("succeeded", "done", actions, "joint moves only, no cable manipulation")
