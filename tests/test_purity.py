"""``ltodo/`` is the pure core: no transport, protobuf or simulator imports anywhere in it."""

from __future__ import annotations

import ast
from pathlib import Path

FORBIDDEN = {"zenoh", "google", "ltodo_msgs", "services", "pybullet", "mcap", "grpc_tools"}


def test_ltodo_imports_no_transport():
    root = Path(__file__).resolve().parents[1] / "ltodo"
    offenders = []
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [f"{path}: {n}" for n in names if n.split(".")[0] in FORBIDDEN]
    assert not offenders, offenders
