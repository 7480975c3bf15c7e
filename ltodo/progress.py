"""Progress bars for the commands that run for minutes (data generation, training, benchmarks).

Why one helper: every long loop shows the same tqdm bar on a terminal, and stays silent when the
output is not a terminal (a pipe, a CI log, a test), so ``ltodo trace --json | ...`` and logs
never carry bar fragments. The bar goes to stderr; stdout stays for results.

>>> list(progress(range(3), "frames", stream=None))  # no terminal: just the items
[0, 1, 2]
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import IO, TypeVar

T = TypeVar("T")


STDERR = "stderr"  # the process's stderr at call time (not at import: tests and tools swap it)


def interactive(stream: IO[str] | None) -> bool:
    """Whether ``stream`` is a terminal (a bar would be seen there); a closed stream is not."""
    try:
        return stream is not None and hasattr(stream, "isatty") and stream.isatty()
    except ValueError:  # closed
        return False


def progress(
    items: Iterable[T], desc: str, total: int | None = None, stream: IO[str] | None | str = STDERR
) -> Iterator[T]:
    """``items`` with a tqdm bar named ``desc`` on ``stream`` when it is a terminal, else as they are."""
    if stream == STDERR:
        stream = sys.stderr
    if not interactive(stream):
        yield from items
        return
    from tqdm import tqdm

    yield from tqdm(items, desc=desc, total=total, file=stream, leave=False, dynamic_ncols=True)
