"""What the benchmarks on held-out simulator tiers share: the tiers, the command line, the output.

``ltodo bench tracing``, ``endpoints`` and ``crossings`` all read ``n`` scenes per tier from seed
1000 on (training used seeds below 1000, and never the ``unseen`` tier), cache the rendered frames
in one directory so the three reuse each other's, print a markdown section and the raw figures as
JSON, and write the section into BENCHMARKS.md (and the README, where it mirrors it, with `--readme`).
"""

from __future__ import annotations

import argparse
import json

TIERS = (
    "loops",
    "overhand",
    "figure8",
    "two_knots",
    "knot_distractors",
    "unseen",
    "multi2",
    "multi3",
    "multi4",
)
CACHE = "/tmp/ltodo-bench-tracing"


def parser(name: str, doc: str | None) -> argparse.ArgumentParser:
    """``ltodo bench NAME``'s parser with the shared options: --n, --seed, --cache, --tiers, --no-write."""
    p = argparse.ArgumentParser(
        prog=f"ltodo bench {name}", description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--n", type=int, default=20, help="samples per tier")
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--cache", default=CACHE, help="where rendered held-out frames are kept")
    p.add_argument("--tiers", default=",".join(TIERS))
    p.add_argument("--no-write", action="store_true", help="print only")
    return p


def emit(section: str, text: str, result: dict, no_write: bool) -> int:
    """Print the section and the figures; write the section unless ``no_write``. Exit status 0."""
    from benchmarks.results import write_section

    print(text)
    print(json.dumps(result, default=str))  # numpy scalars and paths print as text
    if not no_write:
        write_section(section, text)
    return 0
