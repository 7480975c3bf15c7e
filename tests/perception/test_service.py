"""Perception service on the FakeBus: traces, endpoints, and clear errors for bad requests."""

from __future__ import annotations

import numpy as np
import pytest

from ltodo_msgs import camera_pb2, common_pb2, trace_pb2
from services.perception.service import Perception, PerceptionConfig
from services.runtime.bus import FakeBus
from services.runtime.config import load_config
from services.runtime.node import start
from services.runtime.registry import Registry

KEY = "ltodo/perception/trace"


@pytest.fixture(scope="module")
def bus():
    cfg = load_config(PerceptionConfig, [], env={})
    b = FakeBus()
    start(Perception(), cfg, b, Registry.load())
    yield b
    b.close()


def image_msg(rgb, **over):
    h, w = rgb.shape[:2]
    fields = {
        "width": w,
        "height": h,
        "format": camera_pb2.PIXEL_FORMAT_RGB8,
        "step": 3 * w,
        "data": rgb.tobytes(),
    }
    fields.update(over)
    return camera_pb2.Image(**fields)


def ask(bus, req):
    (reply,) = bus.query(KEY, req, trace_pb2.TraceReply)
    return reply


def test_registry_agrees():
    Registry.load().check(Perception.name, Perception.declarations)


def test_trace_from_a_start_pixel(bus, scene):
    c = scene.cables[0]
    req = trace_pb2.TraceRequest(
        image=image_msg(scene.rgb),
        tracer=trace_pb2.TRACER_KIND_ANALYTIC,
        start_pixels=[common_pb2.Vector2(x=c.pixels[0][0], y=c.pixels[0][1])],
    )
    reply = ask(bus, req)
    assert reply.error.code == common_pb2.ERROR_CODE_OK, reply.error.message
    (t,) = reply.traces
    assert t.tracer == trace_pb2.TRACER_KIND_ANALYTIC
    assert t.termination in (trace_pb2.TRACE_TERMINATION_ENDPOINT, trace_pb2.TRACE_TERMINATION_EDGE)
    end = np.array([t.points[-1].pixel.x, t.points[-1].pixel.y])
    assert np.linalg.norm(end - c.pixels[-1]) < 25
    assert all(0 <= p.confidence <= 1 for p in t.points)


def test_trace_from_detected_endpoints(bus, scene):
    reply = ask(bus, trace_pb2.TraceRequest(image=image_msg(scene.rgb)))
    assert reply.error.code == common_pb2.ERROR_CODE_OK
    assert len(reply.endpoints) >= 1 and len(reply.traces) >= 1


@pytest.mark.parametrize(
    "over, code, text",
    [
        ({"data": b"\x00" * 10}, common_pb2.ERROR_CODE_BAD_IMAGE, "expected"),
        ({"format": camera_pb2.PIXEL_FORMAT_MONO8}, common_pb2.ERROR_CODE_BAD_IMAGE, "RGB8"),
        ({"width": 0, "height": 0, "data": b""}, common_pb2.ERROR_CODE_BAD_IMAGE, "empty"),
        ({"step": 5}, common_pb2.ERROR_CODE_BAD_IMAGE, "step"),
    ],
)
def test_bad_images(bus, scene, over, code, text):
    reply = ask(bus, trace_pb2.TraceRequest(image=image_msg(scene.rgb, **over)))
    assert reply.error.code == code and text in reply.error.message, reply.error.message
    assert not reply.traces


def test_start_off_cable_and_outside(bus, scene):
    off = ask(
        bus, trace_pb2.TraceRequest(image=image_msg(scene.rgb), start_pixels=[common_pb2.Vector2(x=2, y=2)])
    )
    assert off.error.code == common_pb2.ERROR_CODE_MALFORMED and "not on a cable" in off.error.message
    out = ask(
        bus, trace_pb2.TraceRequest(image=image_msg(scene.rgb), start_pixels=[common_pb2.Vector2(x=-5, y=2)])
    )
    assert out.error.code == common_pb2.ERROR_CODE_MALFORMED and "outside" in out.error.message
    nan = ask(
        bus,
        trace_pb2.TraceRequest(
            image=image_msg(scene.rgb), start_pixels=[common_pb2.Vector2(x=float("nan"), y=2)]
        ),
    )
    assert nan.error.code == common_pb2.ERROR_CODE_NOT_FINITE


def test_two_replicas_serve_the_same_key(scene):
    cfg = load_config(PerceptionConfig, ["--instance", "a"], env={})
    b = FakeBus()
    start(Perception(), cfg, b, Registry.load())
    start(Perception(), load_config(PerceptionConfig, ["--instance", "b"], env={}), b, Registry.load())
    replies = b.query(
        KEY, trace_pb2.TraceRequest(image=image_msg(scene.rgb)), trace_pb2.TraceReply, all_replies=True
    )
    assert len(replies) == 2 and all(r.error.code == 0 for r in replies)
    b.close()


def test_learned_is_the_default_and_missing_weights_are_unsupported(bus, scene, tmp_path):
    reply = ask(bus, trace_pb2.TraceRequest(image=image_msg(scene.rgb)))
    assert reply.traces and all(t.tracer == trace_pb2.TRACER_KIND_LEARNED for t in reply.traces)
    cfg = load_config(PerceptionConfig, ["--weights", str(tmp_path / "none.pt")], env={})
    b = FakeBus()
    start(Perception(), cfg, b, Registry.load())
    (r,) = b.query(KEY, trace_pb2.TraceRequest(image=image_msg(scene.rgb)), trace_pb2.TraceReply)
    assert r.error.code == common_pb2.ERROR_CODE_UNSUPPORTED and "weights" in r.error.message
    b.close()


def test_undecodable_request_is_an_error(bus):
    from services.runtime.bus import BusError

    with pytest.raises(BusError):
        bus.query_raw(KEY, b"\xff\xff\xff")
