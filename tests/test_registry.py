"""The key registry: loads, and refuses services that disagree with it."""

from __future__ import annotations

import json

import pytest

from services.runtime.node import BASE_DECLARATIONS
from services.runtime.registry import DEFAULT_REGISTRY, Declaration, Registry, RegistryError


def test_real_registry_loads_and_every_type_exists():
    reg = Registry.load()
    assert len(reg.digest) == 64
    assert reg.entry("ltodo/executor/command").request == "ltodo_msgs.MotionCommand"


def test_every_python_service_agrees_with_the_registry():
    from services.perception.service import Perception
    from services.policy.service import PolicyService as Policy
    from services.recorder.service import Recorder
    from services.simulator.service import Simulator
    from services.topology.service import Topology

    reg = Registry.load()
    for svc in (Simulator, Perception, Topology, Policy, Recorder):
        reg.check(svc.name, [*BASE_DECLARATIONS, *svc.declarations])


@pytest.mark.parametrize(
    ("decl", "needle"),
    [
        (Declaration("ltodo/nope", "publisher"), "not in the registry"),
        (Declaration("ltodo/executor/setpoint", "publisher"), "produced by 'executor'"),
        (Declaration("ltodo/sim/capture", "publisher"), "declared publisher, registry says queryable"),
        (
            Declaration("ltodo/executor/setpoint", "subscriber", message="ltodo_msgs.RobotState"),
            "message 'ltodo_msgs.RobotState'",
        ),
        (Declaration("ltodo/executor/setpoint", "querier"), "declared querier"),
    ],
)
def test_disagreements_are_refused(decl, needle):
    with pytest.raises(RegistryError, match=needle):
        Registry.load().check("policy", [decl])


def test_malformed_registry_files(tmp_path):
    data = json.loads(DEFAULT_REGISTRY.read_text())
    data["entries"][0]["message"] = "ltodo_msgs.DoesNotExist"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(RegistryError, match="unknown message type"):
        Registry.load(bad)
    bad.write_text("{")
    with pytest.raises(RegistryError, match="registry"):
        Registry.load(bad)
    bad.write_text(json.dumps({"entries": [{"key": "a", "kind": "publisher", "producer": "x", "x": 1}]}))
    with pytest.raises(RegistryError, match="entry 0"):
        Registry.load(bad)
