"""Zenoh adapter of perception (tracing).

The tracers are issue "Perception"; until they land this service declares its queryable and answers
ERROR_CODE_UNSUPPORTED. Several replicas may run: Zenoh delivers each query to one of them.
"""

from __future__ import annotations

from ltodo_msgs import trace_pb2
from services.runtime.node import Service, ServiceContext
from services.runtime.node import main as run_main
from services.runtime.registry import Declaration
from services.runtime.replies import unsupported


class Perception(Service):
    """Declares ``ltodo/perception/trace``."""

    name = "perception"
    declarations = [Declaration("ltodo/perception/trace", "queryable")]

    def run(self, ctx: ServiceContext) -> None:
        ctx.queryable(
            "ltodo/perception/trace",
            lambda _r: unsupported(trace_pb2.TraceReply, "tracing", "issue 4: perception"),
        )


def main() -> int:
    """Entry point of ``python -m services.perception``."""
    return run_main(Perception)
