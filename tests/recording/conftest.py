"""Shared helpers of the recording tests: a registry with a test queryable and its service."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ltodo_msgs import common_pb2
from services.runtime.node import Service, ServiceContext
from services.runtime.registry import DEFAULT_REGISTRY, Declaration, Registry

ECHO_KEY = "test/echo"


class Echo(Service):
    """Answers ``test/echo`` with the request's key and value swapped; a value of ``boom`` makes
    the handler raise (an error reply)."""

    name = "echo"
    declarations = [Declaration(ECHO_KEY, "queryable")]

    def run(self, ctx: ServiceContext) -> None:
        ctx.queryable(ECHO_KEY, self.answer)

    @staticmethod
    def answer(req: common_pb2.KeyValue) -> common_pb2.KeyValue:
        if req.value == "boom":
            raise RuntimeError("asked to fail")
        return common_pb2.KeyValue(key=req.value, value=req.key)


@pytest.fixture
def echo_registry(tmp_path: Path) -> Registry:
    """The real registry plus ``test/echo`` (KeyValue -> KeyValue), produced by ``echo``."""
    data = json.loads(DEFAULT_REGISTRY.read_text())
    data["entries"].append(
        {
            "key": ECHO_KEY,
            "kind": "queryable",
            "producer": "echo",
            "request": "ltodo_msgs.KeyValue",
            "reply": "ltodo_msgs.KeyValue",
        }
    )
    path = tmp_path / "registry.json"
    path.write_text(json.dumps(data))
    return Registry.load(path)
