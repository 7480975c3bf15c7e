"""A service driven on the in-memory bus: its wiring, health and error replies, no network."""

from __future__ import annotations

import pytest

from ltodo_msgs import health_pb2, motion_pb2, topology_pb2
from services.runtime.bus import BusError, FakeBus
from services.runtime.config import RuntimeConfig
from services.runtime.keyexpr import intersects
from services.runtime.node import start
from services.runtime.registry import Registry, RegistryError
from services.topology.service import Topology


def test_keyexpr_matching():
    assert intersects("ltodo/status/**", "ltodo/status/executor/x")
    assert intersects("ltodo/status/*/x", "ltodo/status/executor/x")
    assert not intersects("ltodo/status/*", "ltodo/status/executor/x")
    assert intersects("ltodo/**", "ltodo")
    assert not intersects("ltodo/sim/capture", "ltodo/sim/step")


def test_service_on_fake_bus_answers_status_and_declares_liveliness():
    bus = FakeBus()
    ctx = start(Topology(), RuntimeConfig(instance="topo-1"), bus, Registry.load())
    (status,) = bus.query("ltodo/status/**", None, health_pb2.ServiceStatus)
    assert status.service == "topology" and status.instance == "topo-1"
    assert status.state == health_pb2.SERVICE_STATE_READY
    assert status.registry_digest == ctx.registry.digest
    assert bus.alive("ltodo/alive/**") == ["ltodo/alive/topology/topo-1"]


def test_unbuilt_capability_gives_a_clear_error_reply():
    bus = FakeBus()
    start(Topology(), RuntimeConfig(instance="t"), bus, Registry.load())
    (reply,) = bus.query("ltodo/topology/analyze", topology_pb2.TopologyRequest(), topology_pb2.TopologyReply)
    assert reply.error.code != 0 and "not available" in reply.error.message


def test_malformed_request_is_an_error_reply_not_a_crash():
    bus = FakeBus()
    start(Topology(), RuntimeConfig(instance="t"), bus, Registry.load())
    with pytest.raises(BusError, match="not a valid ltodo_msgs.TopologyRequest"):
        bus.query_raw("ltodo/topology/analyze", b"\xff\xff\xff")


def test_publisher_refuses_the_wrong_type():
    bus = FakeBus()
    pub = bus.publisher("ltodo/executor/setpoint", motion_pb2.JointSetpoint)
    with pytest.raises(TypeError):
        pub.put(motion_pb2.MotionResult())


def test_service_disagreeing_with_registry_declares_nothing():
    class Rogue(Topology):
        name = "rogue"

    bus = FakeBus()
    with pytest.raises(RegistryError, match="produced by 'topology', not 'rogue'"):
        start(Rogue(), RuntimeConfig(instance="r"), bus, Registry.load())
    assert not bus.queryables and not bus.tokens


def test_undeclared_key_is_refused():
    bus = FakeBus()
    ctx = start(Topology(), RuntimeConfig(instance="t"), bus, Registry.load())
    with pytest.raises(RegistryError, match="did not declare"):
        ctx.publisher("ltodo/executor/setpoint")
