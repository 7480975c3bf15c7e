"""Zenoh adapter of topology (crossings, knots, grasp points).

The algorithms are issue "Cable state"; until they land this service declares its queryable and
answers ERROR_CODE_UNSUPPORTED.
"""

from __future__ import annotations

from ltodo_msgs import topology_pb2
from services.runtime.node import Service, ServiceContext
from services.runtime.node import main as run_main
from services.runtime.registry import Declaration
from services.runtime.replies import unsupported


class Topology(Service):
    """Declares ``ltodo/topology/analyze``."""

    name = "topology"
    declarations = [Declaration("ltodo/topology/analyze", "queryable")]

    def run(self, ctx: ServiceContext) -> None:
        ctx.queryable(
            "ltodo/topology/analyze",
            lambda _r: unsupported(topology_pb2.TopologyReply, "topology analysis", "issue 5: cable state"),
        )


def main() -> int:
    """Entry point of ``python -m services.topology``."""
    return run_main(Topology)
