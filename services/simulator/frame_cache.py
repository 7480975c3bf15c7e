"""Rendered simulator frames kept on disk, keyed by the code and the settings that made them.

Why: data generation, training and the benchmarks render the same held-out frames again and
again, so they keep them (under ``/tmp`` by default). A key of tier, seed and count alone reuses
frames an older simulator rendered, silently. Here a cache directory's name carries the settings
in plain words and a digest of every file that decides what a frame looks like (the simulator's
code and the assets it loads); change any of them and the next run renders afresh. Frames are
rendered into a temporary directory and renamed into place, so an interrupted run leaves nothing
that looks complete.
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
# What decides a frame: the simulator package, the robot and table models and the robot's limits
# it loads, the library code it uses (the robot's constants, the knot verdict of the ground
# truth), and the physics engine's version.
SOURCES = (
    "services/simulator/**/*.py",
    "assets/**/*.urdf",
    "assets/**/*.json",
    "ltodo/yumi.py",
    "ltodo/topology/**/*.py",
)
ENGINE = "pybullet"

Render = Callable[..., Path]


@functools.cache
def code_digest(repo: Path = REPO) -> str:
    """12 hex digits of SHA-256 over the path and bytes of every file in :data:`SOURCES` and the
    installed :data:`ENGINE` version."""
    from importlib.metadata import PackageNotFoundError, version

    h = hashlib.sha256()
    try:
        h.update(f"{ENGINE} {version(ENGINE)}\0".encode())
    except PackageNotFoundError:
        h.update(f"{ENGINE} missing\0".encode())
    files = sorted({p for pattern in SOURCES for p in repo.glob(pattern) if p.is_file()})
    for p in files:
        h.update(p.relative_to(repo).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:12]


def frames_name(tier: str, seed: int, n: int, width: int = 1032, height: int = 772) -> str:
    """The cache directory's name: the settings, then the code digest.

    >>> frames_name("loops", 1000, 20).startswith("loops-s1000-n20-1032x772-")
    True
    """
    return f"{tier}-s{seed}-n{n}-{width}x{height}-{code_digest()}"


def cached_frames(
    root: str | Path,
    tier: str,
    seed: int,
    n: int,
    width: int = 1032,
    height: int = 772,
    render: Render | None = None,
) -> Path:
    """The directory holding ``n`` frames of ``tier`` from seed ``seed`` under ``root``, rendered
    (by ``render``, default :func:`services.simulator.cli.dataset`) unless this code and these
    settings made them before."""
    d = Path(root) / frames_name(tier, seed, n, width, height)
    if (d / "index.json").exists():
        return d
    if render is None:
        from services.simulator.cli import dataset as render
    tmp = d.with_name(f"{d.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    render(tier, n, seed, tmp, width, height)
    try:
        tmp.rename(d)
    except OSError:  # another process finished the same frames first: theirs are as good
        shutil.rmtree(tmp, ignore_errors=True)
    return d
