"""The recorder on the in-memory bus: everything goes in, one file per episode, typed read-back,
Foxglove views, and a full queue that drops and counts instead of blocking."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from ltodo_msgs import camera_pb2, common_pb2, motion_pb2, policy_pb2, recorder_pb2, sim_pb2, trace_pb2
from services.recorder.mcap_file import model_hashes
from services.recorder.reader import open_recording
from services.recorder.service import Recorder, RecorderConfig
from services.recorder.writer import RecordingWriter
from services.runtime.bus import FakeBus
from services.runtime.config import RuntimeConfig
from services.runtime.node import Service, ServiceContext, start
from services.runtime.registry import Declaration, Registry

W, H = 64, 48


def rgb_image(seed: int) -> camera_pb2.Image:
    pixels = np.random.default_rng(seed).integers(0, 256, (H, W, 3), dtype=np.uint8)
    return camera_pb2.Image(
        header=common_pb2.Header(stamp_ns=seed),
        width=W,
        height=H,
        format=camera_pb2.PIXEL_FORMAT_RGB8,
        step=3 * W,
        data=pixels.tobytes(),
    )


class FakeSimulator(Service):
    """A camera whose n-th capture is a seeded random picture, and a scenario loader."""

    name = "simulator"
    declarations = [
        Declaration("ltodo/sim/capture", "queryable"),
        Declaration("ltodo/sim/scenario", "queryable"),
    ]

    def run(self, ctx: ServiceContext) -> None:
        self.n = 0
        ctx.queryable("ltodo/sim/capture", self.capture)
        ctx.queryable("ltodo/sim/scenario", lambda r: sim_pb2.ScenarioReply())

    def capture(self, _req: camera_pb2.CaptureRequest) -> camera_pb2.CaptureReply:
        self.n += 1
        return camera_pb2.CaptureReply(frame=camera_pb2.Frame(rgb=rgb_image(self.n)))


class FakePerception(Service):
    """One diagonal trace per request."""

    name = "perception"
    declarations = [Declaration("ltodo/perception/trace", "queryable")]

    def run(self, ctx: ServiceContext) -> None:
        ctx.queryable("ltodo/perception/trace", self.trace)

    @staticmethod
    def trace(_req: trace_pb2.TraceRequest) -> trace_pb2.TraceReply:
        points = [trace_pb2.TracePoint(pixel=common_pb2.Vector2(x=i, y=i), confidence=0.9) for i in range(10)]
        return trace_pb2.TraceReply(
            traces=[trace_pb2.Trace(cable_index=0, points=points)], endpoints=[common_pb2.Vector2(x=0, y=0)]
        )


@pytest.fixture
def system(tmp_path):
    """Recorder, fake simulator and perception on one FakeBus; yields (bus, recorder)."""
    bus = FakeBus()
    registry = Registry.load()
    rec = Recorder()
    start(rec, RecorderConfig(instance="rec-1", out_dir=str(tmp_path)), bus, registry)
    start(FakeSimulator(), RuntimeConfig(instance="sim-1"), bus, registry)
    start(FakePerception(), RuntimeConfig(instance="per-1"), bus, registry)
    yield bus, rec
    rec.writer.close()


def episode_status(episode_id: int, outcome: int, **details: str) -> policy_pb2.EpisodeStatus:
    return policy_pb2.EpisodeStatus(
        episode_id=episode_id,
        outcome=outcome,
        details=[common_pb2.KeyValue(key=k, value=v) for k, v in details.items()],
    )


def run_episode(bus: FakeBus, episode_id: int, seed: int) -> None:
    """What a policy episode looks like on the bus, in miniature."""
    status = bus.publisher("ltodo/policy/status", policy_pb2.EpisodeStatus)
    bus.query(
        "ltodo/sim/scenario", sim_pb2.ScenarioRequest(name="overhand", seed=seed), sim_pb2.ScenarioReply
    )
    status.put(
        episode_status(
            episode_id,
            policy_pb2.EPISODE_OUTCOME_RUNNING,
            task="untangle",
            scenario="overhand",
            seed=str(seed),
            max_actions="1",
        )
    )
    (cap,) = bus.query("ltodo/sim/capture", camera_pb2.CaptureRequest(), camera_pb2.CaptureReply)
    bus.query("ltodo/perception/trace", trace_pb2.TraceRequest(image=cap.frame.rgb), trace_pb2.TraceReply)
    # a batched key (registry): recorded from its producer's batches on ltodo/stream/...
    setpoints = bus.publisher(
        "ltodo/executor/setpoint", motion_pb2.JointSetpoint, batch=bus.stream_batcher("executor", "ex-1")
    )
    setpoints.put(motion_pb2.JointSetpoint(command_id=episode_id, index=3))
    bus.publisher("ltodo/policy/decision", policy_pb2.PolicyDecision).put(
        policy_pb2.PolicyDecision(episode_id=episode_id, branch="done")
    )
    status.put(episode_status(episode_id, policy_pb2.EPISODE_OUTCOME_SUCCEEDED, reason="untangled"))


def test_one_file_per_episode_with_metadata_and_everything_exchanged(system, tmp_path):
    bus, rec = system
    rec.writer.linger = 600.0  # the episode's file stays open after its end until the next starts
    clock = bus.publisher("ltodo/sim/clock", sim_pb2.SimClock, batch=bus.stream_batcher("simulator", "s"))
    clock.put(sim_pb2.SimClock(setpoints_taken=5))  # before any episode
    run_episode(bus, 1, seed=7)
    run_episode(bus, 2, seed=8)
    files = rec.writer.close()
    assert len(files) == 3 and "-ep1-" in files[1].name and "-ep2-" in files[2].name
    idle, ep1, ep2 = (open_recording(p) for p in files)
    assert [m.topic for m in idle.messages()] == ["ltodo/sim/clock"]
    assert idle.metadata["ltodo.episode"] == {"episode_id": "0"}
    for rec_file, ep, seed in ((ep1, 1, 7), (ep2, 2, 8)):
        md = rec_file.metadata
        assert md["ltodo.episode"] == {
            "episode_id": str(ep),
            "task": "untangle",
            "scenario": "overhand",
            "seed": str(seed),
            "max_actions": "1",
        }
        assert md["ltodo.models"] == model_hashes() and len(md["ltodo.models"]) >= 3
        assert len(md["ltodo.code"]["commit"].removesuffix("+dirty")) == 40
        assert md["ltodo.outcome"]["outcome"] == "SUCCEEDED" and md["ltodo.outcome"]["reason"] == "untangled"
        assert md["ltodo.recording"]["dropped"] == "0"
        # publications, typed, in log-time order; key expressions select
        topics = [m.topic for m in rec_file.messages()]
        assert topics == [
            "ltodo/policy/status",
            "ltodo/executor/setpoint",
            "ltodo/policy/decision",
            "ltodo/policy/status",
        ]
        (setpoint,) = (m.message for m in rec_file.messages("ltodo/executor/*"))
        assert isinstance(setpoint, motion_pb2.JointSetpoint) and setpoint.command_id == ep
        # exchanges: the scenario load before the episode is carried into its file; within the
        # linger a file goes on until the next episode starts (the first one ends with the
        # second's scenario load)
        exchanges = rec_file.exchanges()
        keys = ["ltodo/sim/scenario", "ltodo/sim/capture", "ltodo/perception/trace"]
        assert [x.key for x in exchanges] == keys + (["ltodo/sim/scenario"] if ep == 1 else [])
        scenario, capture, trace = exchanges[:3]
        assert scenario.request == sim_pb2.ScenarioRequest(name="overhand", seed=seed)
        assert isinstance(capture.reply, camera_pb2.CaptureReply) and capture.service == "simulator"
        assert capture.instance == "sim-1" and capture.received_ns <= capture.replied_ns
        assert len(trace.reply.traces[0].points) == 10 and trace.error == ""
        assert rec_file.exchanges("ltodo/perception/**") == [trace]
    # the two files hold different frames: the second capture
    assert ep2.exchanges("ltodo/sim/capture")[0].reply.frame.rgb == rgb_image(2)


def test_a_restarted_policy_counting_from_one_again_still_starts_a_new_file(system):
    bus, rec = system
    rec.writer.linger = 600.0
    run_episode(bus, 1, seed=7)
    run_episode(bus, 1, seed=9)  # episode ids are per policy process
    *_, first, second = rec.writer.close()
    assert open_recording(first).metadata["ltodo.episode"]["seed"] == "7"
    assert open_recording(second).metadata["ltodo.episode"]["seed"] == "9"


def _closed_episode_files(rec, timeout: float = 10.0) -> list:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        files = [p for p in rec.writer.files if "-ep" in p.name]
        if files:
            return files
        time.sleep(0.05)
    return []


def test_an_episode_file_closes_soon_after_the_final_status_with_no_next_episode(system):
    """A long-running deployment (compose) has each episode's whole file, and its report, on disk
    when the episode ends; what comes after goes to a file of no episode."""
    bus, rec = system
    rec.writer.linger = 0.2
    run_episode(bus, 1, seed=7)
    (ep1,) = _closed_episode_files(rec)
    assert open_recording(ep1).metadata["ltodo.outcome"]["reason"] == "untangled"
    assert rec.writer.episode_id == 0 and "-ep" not in rec.writer.path.name
    run_episode(bus, 2, seed=8)
    files = rec.writer.close()
    assert [p.name.split("-")[2] for p in files if "-ep" in p.name] == ["ep1", "ep2"]
    (between,) = [p for p in files if "-ep" not in p.name][1:]
    assert [x.key for x in open_recording(between).exchanges()] == ["ltodo/sim/scenario"]


def test_the_answer_to_the_episode_query_closes_the_file_at_once(system):
    bus, rec = system
    rec.writer.linger = 600.0
    run_episode(bus, 1, seed=7)
    assert not [p for p in rec.writer.files if "-ep" in p.name], "open within the linger"
    exchange = recorder_pb2.QueryExchange(
        key="ltodo/policy/episode",
        service="policy",
        instance="p-1",
        request_type="ltodo_msgs.EpisodeRequest",
        request=policy_pb2.EpisodeRequest().SerializeToString(),
        reply_type="ltodo_msgs.EpisodeStatus",
        reply=episode_status(1, policy_pb2.EPISODE_OUTCOME_SUCCEEDED).SerializeToString(),
    )
    rec.writer.offer_exchange(exchange)
    (ep1,) = _closed_episode_files(rec)
    assert "ltodo/policy/episode" in [x.key for x in open_recording(ep1).exchanges()]


def test_frames_and_traces_in_foxglove_schemas_open_with_plain_mcap(system):
    bus, rec = system
    run_episode(bus, 1, seed=1)
    path = rec.writer.close()[-1]
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        by_topic = {}
        for schema, channel, _message, decoded in reader.iter_decoded_messages():
            by_topic.setdefault(channel.topic, []).append((schema.name, decoded))
    ((schema, image),) = by_topic["ltodo/sim/capture/image"]
    assert schema == "foxglove.CompressedImage" and image.format == "png"
    decoded = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_UNCHANGED)
    expected = np.frombuffer(rgb_image(1).data, np.uint8).reshape(H, W, 3)
    assert np.array_equal(cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB), expected), "PNG is lossless"
    ((schema, ann),) = by_topic["ltodo/perception/trace/annotations"]
    assert schema == "foxglove.ImageAnnotations"  # decoded from the file's own schema
    line = ann.points[0]
    assert [(p.x, p.y) for p in line.points] == [(i, i) for i in range(10)]
    assert line.timestamp.ToNanoseconds() == image.timestamp.ToNanoseconds(), (
        "annotations pair with the frame they were traced on"
    )
    assert "ltodo/perception/trace/image" not in by_topic, "that frame is already in the file"
    ((schema, reply),) = by_topic["ltodo/sim/capture/reply"]
    assert schema == "ltodo_msgs.CaptureReply" and reply.frame.rgb.width == W


def test_a_full_queue_drops_and_counts_by_key_without_blocking(tmp_path):
    writer = RecordingWriter(tmp_path, "rec-q", max_items=3)
    entered, release = threading.Event(), threading.Event()
    real = writer._write_publication

    def stuck(item):  # a disk that takes nothing until released
        entered.set()
        release.wait(10)
        real(item)

    writer._write_publication = stuck  # type: ignore[method-assign]
    setpoint = motion_pb2.JointSetpoint(index=1)
    assert writer.offer_publication("ltodo/executor/setpoint", setpoint)
    assert entered.wait(5)
    t0 = time.monotonic()
    kept = [writer.offer_publication("ltodo/executor/setpoint", setpoint) for _ in range(20)]
    kept += [writer.offer_publication("ltodo/sim/clock", sim_pb2.SimClock()) for _ in range(5)]
    # exchanges from one process whose numbers jump from 0 to 4: three were lost on the way
    for seq in (0, 4):
        ex = recorder_pb2.QueryExchange(
            header=common_pb2.Header(seq=seq), key="ltodo/sim/step", service="simulator", instance="sim-1"
        )
        kept.append(writer.offer_exchange(ex))
    assert time.monotonic() - t0 < 1.0, "offering waited for the writer"
    assert kept.count(True) == 3
    status = writer.status()
    expected = {
        "ltodo/executor/setpoint": 17,
        "ltodo/sim/clock": 5,
        "ltodo/sim/step": 2,
        "ltodo/tap/simulator/sim-1": 3,
    }
    assert {kv.key: int(kv.value) for kv in status.dropped_by_key} == expected
    assert status.dropped == sum(expected.values())
    release.set()
    (path,) = writer.close()
    rec = open_recording(path)
    assert len(list(rec.messages())) == 4
    summary = rec.summary()
    assert summary["dropped"] == 27 and summary["dropped_by_key"] == expected
    assert summary["topics"]["ltodo/executor/setpoint"]["count"] == 4


def test_publications_are_kept_byte_for_byte_with_their_header_stamps(system):
    """The recorder subscribes raw: what went over the bus is what the file holds, undecoded and
    not re-encoded (a field this build does not know survives), and a header's stamp is the
    message's publish time."""
    bus, rec = system
    run_episode(bus, 1, seed=3)  # a file of its own for what follows
    state = motion_pb2.RobotState(header=common_pb2.Header(stamp_ns=123_456_789), active_command_id=7)
    unknown_field = b"\xf8\x3e\x05"  # field 999, varint 5: no message of ours has it
    bus.deliver("ltodo/executor/state", state.SerializeToString() + unknown_field)
    rec.writer.close()
    with open(rec.writer.files[-1], "rb") as f:
        (message,) = [m for _s, c, m in make_reader(f).iter_messages(topics=["ltodo/executor/state"]) if c]
    assert message.data == state.SerializeToString() + unknown_field
    assert message.publish_time == 123_456_789 and message.log_time != message.publish_time


def test_fake_bus_raw_subscribers_get_the_bytes_even_undecodable_ones():
    bus = FakeBus()
    raw, typed = [], []
    bus.subscribe_raw("ltodo/sim/**", lambda data, key, t: raw.append((data, key, t)))
    bus.subscribe("ltodo/sim/clock", sim_pb2.SimClock, lambda msg, key: typed.append(msg))
    bus.deliver("ltodo/sim/clock", sim_pb2.SimClock(step=4).SerializeToString())
    bus.deliver("ltodo/sim/clock", b"\xff\xff")  # not a SimClock
    assert [(d, k) for d, k, _ in raw] == [
        (sim_pb2.SimClock(step=4).SerializeToString(), "ltodo/sim/clock"),
        (b"\xff\xff", "ltodo/sim/clock"),
    ]
    assert all(t > 0 for _, _, t in raw)
    assert [m.step for m in typed] == [4], "the typed subscriber drops what does not decode"
