"""The compose tests build on images and run whole deployments (minutes each): they run under
`bash scripts/test-compose.sh` (LTODO_COMPOSE=1), which CI calls when a Docker engine is present,
and are skipped, saying so, by the default test command."""

from __future__ import annotations

import os

import pytest


def pytest_collection_modifyitems(config, items):
    if os.environ.get("LTODO_COMPOSE") == "1":
        return
    skip = pytest.mark.skip(reason="compose tests: run `bash scripts/test-compose.sh` (LTODO_COMPOSE=1)")
    for item in items:
        if "compose" in item.keywords:
            item.add_marker(skip)
