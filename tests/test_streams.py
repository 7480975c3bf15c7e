"""Batched copies of control-rate publications (services.runtime.streams) and how the recorder
takes them apart again."""

from __future__ import annotations

import threading
import time

import pytest

from ltodo_msgs import common_pb2, motion_pb2, recorder_pb2, sim_pb2
from services.recorder.reader import open_recording
from services.recorder.writer import RecordingWriter
from services.runtime.bus import FakeBus
from services.runtime.config import RuntimeConfig
from services.runtime.node import Service, ServiceContext, start
from services.runtime.registry import Declaration, Registry
from services.runtime.streams import StreamBatcher


class _Sent:
    """A put that keeps the decoded batches; ``block`` holds it (a congested link)."""

    def __init__(self) -> None:
        self.batches: list[recorder_pb2.MessageBatch] = []
        self.block = threading.Event()
        self.block.set()
        self.arrived = threading.Event()

    def __call__(self, data: bytes) -> None:
        self.block.wait(10)
        self.batches.append(recorder_pb2.MessageBatch.FromString(data))
        self.arrived.set()

    def messages(self) -> list[tuple[str, bytes]]:
        return [(m.key, m.payload) for b in self.batches for m in b.messages]


def test_messages_go_out_in_batches_in_order_with_their_times():
    sent = _Sent()
    b = StreamBatcher("simulator", "s-1", sent, period=0.05)
    try:
        assert b.active, "a subscriber is there from the start"
        for i in range(100):
            b.offer("ltodo/sim/clock" if i % 2 else "ltodo/sim/robot_state", bytes([i]), 1000 + i)
    finally:
        b.close()
    assert sent.messages() == [
        ("ltodo/sim/clock" if i % 2 else "ltodo/sim/robot_state", bytes([i])) for i in range(100)
    ]
    assert [m.published_ns for bt in sent.batches for m in bt.messages] == [1000 + i for i in range(100)]
    assert len(sent.batches) < 10, "100 messages within a few periods make a few batches"
    assert [bt.header.seq for bt in sent.batches] == list(range(len(sent.batches)))
    assert {(bt.service, bt.instance) for bt in sent.batches} == {("simulator", "s-1")}
    assert b.batched == 100 and b.dropped == 0


def test_a_full_batch_goes_out_before_its_period():
    sent = _Sent()
    b = StreamBatcher("executor", "e", sent, period=30.0, max_messages=8, capacity=64)
    b.active = True  # as the thread would find a subscriber
    try:
        for i in range(8):
            b.offer("ltodo/executor/setpoint", bytes([i]))
        assert sent.arrived.wait(5), "eight messages fill a batch: sent without waiting 30 s"
        assert len(sent.batches[0].messages) == 8
    finally:
        b.close()


def test_a_congested_link_drops_and_counts_and_never_blocks_the_publisher():
    sent = _Sent()
    sent.block.clear()  # the first put hangs
    b = StreamBatcher("executor", "e", sent, period=0.01, max_messages=4, capacity=8)
    b.active = True
    try:
        b.offer("ltodo/executor/setpoint", b"a")
        time.sleep(0.1)  # the thread is stuck in put with that one
        t0 = time.monotonic()
        for _ in range(20):
            b.offer("ltodo/executor/setpoint", b"b")
        assert time.monotonic() - t0 < 0.5, "offer waited for the link"
        assert b.dropped == 12  # 8 kept while the link hangs, 12 dropped
    finally:
        sent.block.set()
        b.close()
    assert sent.messages() == [("ltodo/executor/setpoint", b"a")] + [("ltodo/executor/setpoint", b"b")] * 8
    assert sum(bt.dropped for bt in sent.batches) == 12, "the next batch says how many were lost"


def test_nothing_is_kept_while_nobody_listens():
    sent = _Sent()
    b = StreamBatcher("simulator", "s", sent, listening=lambda: False, period=0.01)
    try:
        for _ in range(50):
            b.offer("ltodo/sim/clock", b"x")
        time.sleep(0.05)
    finally:
        b.close()
    assert sent.batches == [] and b.dropped == 0


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="capacity"):
        StreamBatcher("s", "i", lambda d: None, threaded=False, max_messages=10, capacity=5)


class _Clocked(Service):
    name = "simulator"
    declarations = [
        Declaration("ltodo/sim/clock", "publisher"),
        Declaration("ltodo/executor/state", "subscriber"),  # not batched: for the contrast below
    ]

    def run(self, ctx: ServiceContext) -> None:
        self.clock = ctx.publisher("ltodo/sim/clock")


def test_a_service_batches_the_keys_the_registry_marks_and_only_while_taps_are_on():
    registry = Registry.load()
    assert registry.entry("ltodo/sim/clock").batched and not registry.entry("ltodo/executor/state").batched
    for tap, expected in ((True, 1), (False, 0)):
        bus = FakeBus()
        got: list[bytes] = []
        bus.subscribe_raw("ltodo/stream/*/*", lambda data, _k, _t, got=got: got.append(data))
        svc = _Clocked()
        start(svc, RuntimeConfig(instance="sim-b", tap=tap), bus, registry)
        svc.clock.put(sim_pb2.SimClock(step=3))
        assert len(got) == expected
        if got:
            (m,) = recorder_pb2.MessageBatch.FromString(got[0]).messages
            assert m.key == "ltodo/sim/clock" and sim_pb2.SimClock.FromString(m.payload).step == 3


def _batch(seq: int, *messages: tuple[str, bytes, int], dropped: int = 0) -> bytes:
    b = recorder_pb2.MessageBatch(header=common_pb2.Header(seq=seq), service="executor", instance="e")
    for key, payload, ns in messages:
        b.messages.add(key=key, payload=payload, published_ns=ns)
    b.dropped = dropped
    return b.SerializeToString()


def test_the_recorder_writes_batched_messages_on_their_keys_at_their_times_and_counts_losses(tmp_path):
    types = {
        "ltodo/executor/setpoint": motion_pb2.JointSetpoint,
        "ltodo/sim/robot_state": motion_pb2.RobotState,
    }
    writer = RecordingWriter(tmp_path, "rec-b", types=types, skip={"ltodo/sim/robot_state"})
    stream = "ltodo/stream/executor/e"
    sp = [motion_pb2.JointSetpoint(command_id=1, index=i).SerializeToString() for i in range(4)]
    state = motion_pb2.RobotState(header=common_pb2.Header(stamp_ns=5)).SerializeToString()
    writer.offer_batch(
        stream, _batch(0, ("ltodo/executor/setpoint", sp[0], 1000), ("ltodo/sim/robot_state", state, 1001))
    )
    writer.offer_batch(stream, _batch(1, ("ltodo/executor/setpoint", sp[1], 2000), dropped=2))
    # batches 2 and 3 never came
    writer.offer_batch(stream, _batch(4, ("ltodo/executor/setpoint", sp[3], 4000)))
    (path,) = writer.close()
    rec = open_recording(path)
    got = [(m.log_time_ns, m.message.index) for m in rec.messages("ltodo/executor/setpoint")]
    assert got == [(1000, 0), (2000, 1), (4000, 3)]
    assert list(rec.messages("ltodo/sim/robot_state")) == [], "skipped keys stay out of batches too"
    assert rec.metadata["ltodo.recording"]["dropped"] == "4"  # 2 not batched + 2 batches lost
    assert rec.metadata["ltodo.recording"][f"dropped:{stream}"] == "4"
