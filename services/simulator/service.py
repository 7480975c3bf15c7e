"""Zenoh adapter of the simulator.

The pybullet world (robot, cables, camera, ground truth) is issue "Simulator service"; until it
lands, this service joins the bus with its interface declared and answers every request with
ERROR_CODE_UNSUPPORTED, so clients get a clear error instead of a timeout.
"""

from __future__ import annotations

from ltodo_msgs import camera_pb2, sim_pb2
from services.runtime.node import Service, ServiceContext
from services.runtime.node import main as run_main
from services.runtime.registry import Declaration
from services.runtime.replies import unsupported

ISSUE = "issue 3: simulator service"


class Simulator(Service):
    """Declares capture, scenario and step; capabilities stay empty until the world exists."""

    name = "simulator"
    declarations = [
        Declaration("ltodo/sim/capture", "queryable"),
        Declaration("ltodo/sim/scenario", "queryable"),
        Declaration("ltodo/sim/step", "queryable"),
    ]
    capabilities: list[str] = []

    def run(self, ctx: ServiceContext) -> None:
        ctx.queryable("ltodo/sim/capture", lambda _r: unsupported(camera_pb2.CaptureReply, "capture", ISSUE))
        ctx.queryable(
            "ltodo/sim/scenario",
            lambda _r: unsupported(sim_pb2.ScenarioReply, "scenarios", ISSUE),
        )
        ctx.queryable("ltodo/sim/step", lambda _r: unsupported(sim_pb2.StepReply, "lockstep", ISSUE))


def main() -> int:
    """Entry point of ``python -m services.simulator``."""
    return run_main(Simulator)
