"""Headless Chromium (Debian's ``chromium`` package) for tests of pages the project writes.

``load(page)`` opens a file in a fresh headless browser, takes a screenshot and returns it with the
console messages the page produced (Chromium prints them to stderr with ``--enable-logging``).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

CONSOLE = re.compile(r":INFO:CONSOLE[^\]]*\] (.*)$")


@dataclass
class Loaded:
    screenshot: np.ndarray  # (H, W, 3) RGB
    console: list[str]


def chromium() -> str:
    """The browser's path; skips the test when there is none, fails instead under CI
    (``LTODO_REQUIRE_BROWSER=1``, set by ``.ci/run``)."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if path := shutil.which(name):
            return path
    message = "no chromium on PATH (Debian: apt-get install chromium; scripts/setup.sh does it as root)"
    if os.environ.get("LTODO_REQUIRE_BROWSER") == "1":
        pytest.fail(message)
    pytest.skip(message)


def load(page: Path, width: int = 1200, height: int = 1600, timeout: float = 90.0) -> Loaded:
    import cv2

    exe = chromium()
    with tempfile.TemporaryDirectory() as tmp:
        shot = Path(tmp) / "shot.png"
        run = subprocess.run(
            [
                exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                "--no-first-run", f"--user-data-dir={tmp}/profile", "--enable-logging=stderr", "--v=0",
                f"--window-size={width},{height}", f"--screenshot={shot}", page.resolve().as_uri(),
            ],
            capture_output=True, text=True, timeout=timeout,
        )  # fmt: skip
        assert shot.exists(), f"chromium wrote no screenshot (rc {run.returncode}): {run.stderr[-2000:]}"
        img = cv2.imread(str(shot), cv2.IMREAD_COLOR)
        assert img is not None, "the screenshot does not decode"
    console = [m.group(1) for line in run.stderr.splitlines() if (m := CONSOLE.search(line))]
    return Loaded(img[:, :, ::-1].copy(), console)
