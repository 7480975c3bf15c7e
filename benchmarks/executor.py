"""``ltodo bench executor``: planning time per primitive and setpoint-loop jitter of executor-rs.

Runs ``executor-rs bench`` (Ruckig + IK + collision check per primitive on random reachable
inputs, whole primitive and per segment, on a thread set up like the node's planning thread; the
real-time loop, set up like the node's, into a null sink (one thread, then with the helper
thread of ``stream_paired``) and into Zenoh (as the node streams: paired), 60 s each by default,
after a machine check: how often a thread at the loop's priority that only reads the clock is
kept from running) and writes its markdown tables to BENCHMARKS.md. Targets (issue 6): planning
well under one control period per segment; jitter p99 under 10 % of the period.
"""

from __future__ import annotations

import argparse
import subprocess

from benchmarks.results import write_section
from services import launcher


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ltodo bench executor", description=__doc__)
    parser.add_argument("--samples", type=int, default=20, help="random inputs per primitive")
    parser.add_argument("--seconds", type=float, default=60.0, help="length of each jitter run")
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args(argv)
    out = subprocess.run(
        [
            str(launcher.executor_binary()),
            "bench",
            "--samples",
            str(args.samples),
            "--seconds",
            str(args.seconds),
            "--zenoh",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    table = out.stderr.strip()
    print(table)
    if not args.no_write:
        write_section("executor", "### Executor planning and loop jitter\n\n" + table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
