"""Write a benchmark's latest figures into its own section of ``BENCHMARKS.md``.

Each benchmark owns the text between ``<!-- bench:NAME -->`` and ``<!-- /bench:NAME -->``; other
sections are left as they are, so benchmarks can be rerun one at a time. The README mirrors some
sections; a benchmark rewrites them there only when asked (``ltodo bench NAME --readme`` sets
:data:`mirror_readme`), so a quick run on a busy machine never changes the README's figures.
"""

from __future__ import annotations

import os
import platform
import re
import subprocess
from datetime import UTC, datetime
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[1] / "BENCHMARKS.md"
HEADER = (
    "# Benchmarks\n\nWritten by the benchmark commands (`ltodo bench NAME`); do not edit by hand.\n"
    "Each section says when, on what machine and at which commit it was measured.\n"
)


def machine() -> str:
    """One line about where the figures come from."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=RESULTS.parent,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    return (
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {platform.machine()}, {os.cpu_count()} cores, "
        f"load average {load} (other work on the machine slows the figures), "
        f"Python {platform.python_version()}, commit {commit}"
    )


README = RESULTS.parent / "README.md"
mirror_readme = False  # ``ltodo bench NAME --readme``: also rewrite the README's copy of the section


def write_section(name: str, body: str, path: Path = RESULTS, mirror: Path | None = None) -> None:
    """Replace (or append) the section ``name`` with ``body`` in ``path``; also replace it in
    ``mirror`` (default: the README when :data:`mirror_readme` is set, else nothing) where that
    file carries the section's markers."""
    if mirror is None and mirror_readme:
        mirror = README
    block = f"<!-- bench:{name} -->\n{body.rstrip()}\n\n_{machine()}_\n<!-- /bench:{name} -->"
    pattern = re.compile(rf"<!-- bench:{re.escape(name)} -->.*?<!-- /bench:{re.escape(name)} -->", re.S)
    text = path.read_text() if path.exists() else HEADER
    text = pattern.sub(lambda _m: block, text) if pattern.search(text) else text.rstrip() + "\n\n" + block
    path.write_text(text.rstrip() + "\n")
    if mirror is not None and mirror.exists():
        doc = mirror.read_text()
        if pattern.search(doc):
            mirror.write_text(pattern.sub(lambda _m: block, doc))
