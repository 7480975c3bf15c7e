"""Query taps: every answered query is published once, after its reply, and never blocks."""

from __future__ import annotations

import contextlib
import threading
import time

import pytest

from ltodo_msgs import common_pb2, health_pb2, recorder_pb2
from services.runtime.bus import BusError, FakeBus, Tap, ZenohBus
from services.runtime.config import RuntimeConfig, load_config
from services.runtime.node import start
from tests.recording.conftest import ECHO_KEY, Echo


def _taps(bus: FakeBus) -> list[recorder_pb2.QueryExchange]:
    return [recorder_pb2.QueryExchange.FromString(p) for k, p in bus.published if k.startswith("ltodo/tap/")]


def test_each_answered_query_is_tapped_with_request_reply_and_times(echo_registry):
    bus = FakeBus()
    start(Echo(), RuntimeConfig(instance="echo-1"), bus, echo_registry)
    before = time.time_ns()
    for i in range(3):
        (reply,) = bus.query(ECHO_KEY, common_pb2.KeyValue(key=f"k{i}", value="v"), common_pb2.KeyValue)
        assert reply.key == "v"
    taps = _taps(bus)
    assert len(taps) == 3
    assert [bus.published[i][0] for i in range(len(bus.published))] == ["ltodo/tap/echo/echo-1"] * 3
    for i, ex in enumerate(taps):
        assert ex.key == ECHO_KEY and ex.service == "echo" and ex.instance == "echo-1"
        assert ex.header.seq == i, "a per-process sequence number"
        assert ex.request_type == "ltodo_msgs.KeyValue" and ex.reply_type == "ltodo_msgs.KeyValue"
        assert common_pb2.KeyValue.FromString(ex.request) == common_pb2.KeyValue(key=f"k{i}", value="v")
        assert common_pb2.KeyValue.FromString(ex.reply) == common_pb2.KeyValue(key="v", value=f"k{i}")
        assert ex.error == ""
        assert before <= ex.received_ns <= ex.replied_ns <= time.time_ns()


def test_error_replies_are_tapped_with_their_text(echo_registry):
    bus = FakeBus()
    start(Echo(), RuntimeConfig(instance="e"), bus, echo_registry)
    with pytest.raises(BusError, match="asked to fail"):
        bus.query(ECHO_KEY, common_pb2.KeyValue(value="boom"), common_pb2.KeyValue)
    with pytest.raises(BusError, match="not a valid ltodo_msgs.KeyValue"):
        bus.query_raw(ECHO_KEY, b"\xff\xff\xff")
    failed, malformed = _taps(bus)
    assert failed.error == "RuntimeError: asked to fail" and failed.reply == b""
    assert common_pb2.KeyValue.FromString(failed.request).value == "boom"
    assert "not a valid ltodo_msgs.KeyValue" in malformed.error and malformed.request == b"\xff\xff\xff"
    assert [failed.header.seq, malformed.header.seq] == [0, 1]


def test_tap_off_by_config_and_status_queries_never_tapped(echo_registry):
    cfg = load_config(RuntimeConfig, [], env={"LTODO_TAP": "0", "LTODO_INSTANCE": "quiet"})
    assert cfg.tap is False and RuntimeConfig().tap is True, "on by default, off by LTODO_TAP=0"
    bus = FakeBus()
    start(Echo(), cfg, bus, echo_registry)
    bus.query(ECHO_KEY, common_pb2.KeyValue(key="a"), common_pb2.KeyValue)
    assert _taps(bus) == []
    bus = FakeBus()
    start(Echo(), RuntimeConfig(instance="loud"), bus, echo_registry)
    bus.query("ltodo/status/**", None, health_pb2.ServiceStatus)
    assert _taps(bus) == [], "health queries are no part of an episode"


def test_the_recorder_taps_nothing_of_its_own(tmp_path):
    from services.recorder.service import Recorder, RecorderConfig
    from services.runtime.registry import Registry

    bus = FakeBus()
    ctx = start(Recorder(), RecorderConfig(instance="rec", out_dir=str(tmp_path)), bus, Registry.load())
    try:
        assert ctx.tap is None
        bus.query("ltodo/status/recorder/rec", None, health_pb2.ServiceStatus)
        assert _taps(bus) == []
    finally:
        ctx.service.writer.close()


def test_a_threaded_tap_drops_and_counts_instead_of_blocking():
    release = threading.Event()
    sent: list[bytes] = []

    def slow_put(data: bytes) -> None:  # a network that does not take anything
        release.wait(10)
        sent.append(data)

    tap = Tap("svc", "svc-1", slow_put, threaded=True, capacity=4)
    t0 = time.monotonic()
    for i in range(50):
        tap.record("k", "ltodo_msgs.KeyValue", b"", "ltodo_msgs.KeyValue", b"x" * 1000, "", i, i)
    assert time.monotonic() - t0 < 1.0, "record() waited for the network"
    assert tap.dropped >= 50 - 4 - 1  # the queue holds 4, the thread holds one
    release.set()
    tap.close()
    seqs = [recorder_pb2.QueryExchange.FromString(d).header.seq for d in sent]
    assert len(seqs) == 50 - tap.dropped and seqs == sorted(seqs) and seqs[0] == 0


def test_taps_travel_over_a_real_router(router, echo_registry):
    """The tap is published by the answering process after the reply, to any subscriber."""
    served = ZenohBus.open("client", [router], [])
    client = ZenohBus.open("client", [router], [])
    got: list[recorder_pb2.QueryExchange] = []

    def tapped(value: str) -> list[recorder_pb2.QueryExchange]:
        return [m for m in list(got) if common_pb2.KeyValue.FromString(m.request).value == value]

    def wait_for(value: str) -> recorder_pb2.QueryExchange:
        deadline = time.monotonic() + 10
        while not tapped(value):
            assert time.monotonic() < deadline, f"no tap of {value!r}: {got}"
            time.sleep(0.05)
        (m,) = tapped(value)
        return m

    try:
        client.subscribe("ltodo/tap/**", recorder_pb2.QueryExchange, lambda m, _k: got.append(m))
        start(Echo(), RuntimeConfig(instance="echo-z"), served, echo_registry)
        deadline = time.monotonic() + 30
        while not got:  # the subscriber's interest reaches the publisher a moment later
            with contextlib.suppress(BusError):
                client.query(ECHO_KEY, common_pb2.KeyValue(key="a", value="warm-up"), common_pb2.KeyValue)
            assert time.monotonic() < deadline, "no tap arrived"
            time.sleep(0.2)
        (reply,) = client.query(ECHO_KEY, common_pb2.KeyValue(key="x", value="y"), common_pb2.KeyValue)
        with pytest.raises(BusError, match="asked to fail"):
            client.query(ECHO_KEY, common_pb2.KeyValue(value="boom"), common_pb2.KeyValue)
        ok, failed = wait_for("y"), wait_for("boom")
        assert ok.service == "echo" and ok.instance == "echo-z" and ok.key == ECHO_KEY
        assert common_pb2.KeyValue.FromString(ok.reply) == reply
        assert failed.error == "RuntimeError: asked to fail" and not failed.reply
        assert failed.header.seq == ok.header.seq + 1
        assert ok.received_ns <= ok.replied_ns <= failed.received_ns
    finally:
        client.close()
        served.close()
