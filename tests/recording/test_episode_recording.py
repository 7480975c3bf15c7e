"""Issue 13, done when: a recorded episode decodes with the ``mcap`` reader and protobuf, and holds
its frames. The whole local stack (router, executor-rs, every service, the recorder among them)
runs one short seeded episode; the episode's file is then read twice: with the plain ``mcap`` +
``mcap-protobuf-support`` readers (schemas from the file itself), and with our reader."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from ltodo_msgs import camera_pb2, motion_pb2, policy_pb2, trace_pb2
from services import launcher
from services.experiment import EpisodeRunner
from services.recorder.reader import open_recording
from services.runtime.bus import ZenohBus

pytestmark = pytest.mark.slow

SCENE = ("overhand", 1)


@pytest.fixture(scope="module")
def episode(tmp_path_factory, executor_bin):
    mp = pytest.MonkeyPatch()
    mp.setenv("LTODO_TIME_LIMIT", "7200")  # a busy machine must not turn the episode into a timeout
    run_dir = tmp_path_factory.mktemp("stack")
    stack = launcher.Stack(run_dir=run_dir, port=launcher.free_port())
    try:
        stack.start(timeout=180)
        bus = ZenohBus.open("client", [stack.endpoint], [])
        try:
            result, status, decisions = EpisodeRunner(bus).run("D1", *SCENE, max_actions=1, timeout=3600)
        finally:
            bus.close()
    finally:
        stack.stop()  # the recorder closes its files on SIGTERM
        mp.undo()
    (path,) = sorted((run_dir / "recordings").glob("*-ep1-*.mcap"))
    return path, result, status, decisions


def test_the_episode_decodes_with_the_plain_mcap_reader_and_holds_its_frames(episode):
    path, result, status, decisions = episode
    by_topic: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "protobuf"
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
            by_topic.setdefault(channel.topic, []).append((schema.name, message, decoded))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    captures = by_topic["ltodo/sim/capture/reply"]
    assert len(captures) >= 1, "the episode's file holds no frame"
    for schema, _message, reply in captures:
        assert schema == "ltodo_msgs.CaptureReply"
        rgb = reply.frame.rgb
        assert rgb.width > 0 and rgb.height > 0 and len(rgb.data) == rgb.step * rgb.height
        assert rgb.format == camera_pb2.PIXEL_FORMAT_RGB8
    images = by_topic["ltodo/sim/capture/image"]
    assert len(images) == len(captures) and all(s == "foxglove.CompressedImage" for s, _m, _d in images)
    assert all(d.format == "png" and d.data[:8] == b"\x89PNG\r\n\x1a\n" for _s, _m, d in images)
    assert by_topic["ltodo/perception/trace/reply"] and by_topic["ltodo/topology/analyze/reply"]
    assert [s for s, _m, _d in by_topic["ltodo/perception/trace/annotations"]][
        0
    ] == "foxglove.ImageAnnotations"
    decided = [d.branch for _s, _m, d in by_topic["ltodo/policy/decision"]]
    assert decided == [d.branch for d in decisions]
    assert metadata["ltodo.episode"]["scenario"] == SCENE[0] and metadata["ltodo.episode"]["seed"] == str(
        SCENE[1]
    )
    assert metadata["ltodo.recording"]["dropped"] == "0", metadata["ltodo.recording"]


def test_our_reader_gives_the_episode_back_typed(episode):
    path, result, status, decisions = episode
    rec = open_recording(path)
    (cap, *_more) = rec.exchanges("ltodo/sim/capture")
    frame = cap.reply.frame
    rgb = np.frombuffer(frame.rgb.data, np.uint8).reshape(frame.rgb.height, frame.rgb.step)
    assert rgb.std() > 5, "a picture, not a blank buffer"
    traces = rec.exchanges("ltodo/perception/trace")
    assert traces and isinstance(traces[0].reply, trace_pb2.TraceReply) and traces[0].reply.traces
    assert traces[0].request.image.data == frame.rgb.data, "the policy traced the captured frame"
    # the executor's command queryable is tapped too: every command with its ack
    commands = rec.exchanges("ltodo/executor/command")
    assert commands and all(x.service == "executor" for x in commands)
    assert all(isinstance(x.request, motion_pb2.MotionCommand) and x.reply.command_id for x in commands)
    results = [m.message for m in rec.messages("ltodo/executor/result")]
    assert {r.command_id for r in results} <= {x.reply.command_id for x in commands}
    (episode_x,) = rec.exchanges("ltodo/policy/episode")
    assert episode_x.reply == status
    assert rec.metadata["ltodo.outcome"]["outcome"] == policy_pb2.EpisodeOutcome.Name(
        status.outcome
    ).removeprefix("EPISODE_OUTCOME_")
    summary = rec.summary()
    assert summary["topics"]["ltodo/sim/capture"]["count"] == len(rec.exchanges("ltodo/sim/capture"))
    assert summary["dropped"] == 0
