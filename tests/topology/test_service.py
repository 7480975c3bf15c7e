"""The topology service on the in-memory bus: full answers, UNSUPPORTED without a classifier, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ltodo_msgs import camera_pb2, common_pb2, topology_pb2, trace_pb2
from services.runtime.bus import FakeBus
from services.runtime.config import RuntimeConfig
from services.runtime.node import start
from services.runtime.registry import Registry
from services.topology.service import Topology
from tests.topology.state_cases import to_pixels, trefoil, z_classifier

KEY = "ltodo/topology/analyze"


def request(*traces: np.ndarray, image: camera_pb2.Image | None = None) -> topology_pb2.TopologyRequest:
    req = topology_pb2.TopologyRequest()
    for i, tr in enumerate(traces):
        req.traces.append(
            trace_pb2.Trace(
                cable_index=i,
                points=[
                    trace_pb2.TracePoint(pixel=common_pb2.Vector2(x=x, y=y), confidence=1.0) for x, y in tr
                ],
            )
        )
    if image is not None:
        req.image.CopyFrom(image)
    return req


def ask(service: Topology, req: topology_pb2.TopologyRequest) -> topology_pb2.TopologyReply:
    bus = FakeBus()
    start(service, RuntimeConfig(instance="t"), bus, Registry.load())
    (reply,) = bus.query(KEY, req, topology_pb2.TopologyReply)
    return reply


class HeightClassifier:
    """Stands in for the trained model: reads the true heights of the test cable."""

    def __init__(self, z: np.ndarray) -> None:
        self.probs = z_classifier(z)
        self.images: list[object] = []

    def p_over(self, image, trace, visits):
        self.images.append(None if image is None else image.shape)
        return np.asarray(self.probs(visits))


def test_a_cable_without_self_crossings_needs_no_classifier():
    straight = np.array([[10.0, 10.0], [100.0, 20.0], [200.0, 15.0]])
    other = np.array([[50.0, 0.0], [50.0, 100.0]])  # crosses it: another cable's crossing needs no label
    reply = ask(Topology(), request(straight, other))
    assert reply.error.code == common_pb2.ERROR_CODE_OK
    assert not reply.knotted and reply.knot_type == "0_1"
    assert not reply.crossings and not reply.knots and not reply.grasps


def test_self_crossings_without_a_classifier_are_unsupported():
    px, _ = to_pixels(trefoil(200))
    reply = ask(Topology(), request(px))
    assert reply.error.code == common_pb2.ERROR_CODE_UNSUPPORTED
    assert "over/under" in reply.error.message and "3 self-crossings" in reply.error.message


def test_self_crossings_without_the_image_are_refused_by_an_image_classifier():
    """The shipped classifier labels crossings from image crops: no image, no labels (it would
    answer from the trace channels alone)."""
    px, z = to_pixels(trefoil(200))
    clf = HeightClassifier(z)
    clf.needs_image = True
    reply = ask(Topology(clf), request(px))
    assert reply.error.code == common_pb2.ERROR_CODE_BAD_IMAGE
    assert "no image" in reply.error.message and "3 times" in reply.error.message
    assert clf.images == []  # never asked
    straight = np.array([[10.0, 10.0], [100.0, 20.0], [200.0, 15.0]])
    assert ask(Topology(clf), request(straight)).error.code == common_pb2.ERROR_CODE_OK  # nothing to label


def test_no_traces_is_unsupported():
    reply = ask(Topology(), topology_pb2.TopologyRequest())
    assert reply.error.code == common_pb2.ERROR_CODE_UNSUPPORTED and "without traces" in reply.error.message


def test_full_answer_with_a_classifier():
    px, z = to_pixels(trefoil(300))
    clf = HeightClassifier(z)
    img = camera_pb2.Image(width=4, height=2, format=camera_pb2.PIXEL_FORMAT_RGB8, data=bytes(24))
    reply = ask(Topology(clf), request(px, image=img))
    assert reply.error.code == common_pb2.ERROR_CODE_OK, reply.error.message
    assert clf.images == [(2, 4, 3)]
    assert reply.knotted and reply.knot_type == "3_1"
    assert len(reply.crossings) == 6 and len(reply.cancelled) == 6
    ids = [c.id for c in reply.crossings]
    for cid in set(ids):
        a, b = (c for c in reply.crossings if c.id == cid)
        assert a.over != b.over and a.confidence == pytest.approx(b.confidence) and a.confidence > 0.5
    (knot,) = reply.knots
    assert not reply.crossings[knot.first].over and reply.crossings[knot.last].over
    assert reply.crossings[knot.first].id == reply.crossings[knot.last].id
    kinds = sorted(g.kind for g in reply.grasps)
    assert kinds == [topology_pb2.GRASP_KIND_PINCH, topology_pb2.GRASP_KIND_CAGE]
    for g in reply.grasps:
        assert math.hypot(g.pull_direction.x, g.pull_direction.y) == pytest.approx(1.0)
        assert (g.pixel.x, g.pixel.y) == pytest.approx(tuple(px[g.trace_index]))
    c0 = reply.crossings[0]
    assert c0.trace_index == int(np.floor(c0.trace_index)) and 0 <= c0.trace_index < len(px)


@pytest.mark.parametrize(
    ("req", "code", "text"),
    [
        (request(np.array([[1.0, 2.0]])), common_pb2.ERROR_CODE_MALFORMED, "needs 2"),
        (request(np.array([[1.0, 2.0], [math.nan, 3.0]])), common_pb2.ERROR_CODE_NOT_FINITE, "not finite"),
        (
            request(
                np.array([[1.0, 2.0], [3.0, 4.0]]),
                image=camera_pb2.Image(width=4, height=2, format=camera_pb2.PIXEL_FORMAT_RGB8, data=bytes(5)),
            ),
            common_pb2.ERROR_CODE_BAD_IMAGE,
            "5 bytes",
        ),
    ],
)
def test_bad_requests_get_error_replies(req, code, text):
    reply = ask(Topology(), req)
    assert reply.error.code == code and text in reply.error.message


def test_classifier_weights_from_the_config(tmp_path):
    torch = pytest.importorskip("torch")
    from ltodo.topology.classifier import CnnClassifier
    from ltodo.topology.classifier_net import OverUnderNet
    from services.topology.service import TopologyConfig

    torch.manual_seed(0)
    CnnClassifier(OverUnderNet()).save(tmp_path / "ou.pt")
    # Weights of one's own have no exported network until `ltodo export onnx`: the onnx
    # runtime says so; the torch runtime (the default) serves them as they are.
    with pytest.raises(FileNotFoundError, match="ltodo export onnx"):
        start(
            Topology(),
            TopologyConfig(instance="o", classifier=str(tmp_path / "ou.pt"), runtime="onnx"),
            FakeBus(),
            Registry.load(),
        )
    bus = FakeBus()
    cfg = TopologyConfig(instance="t", classifier=str(tmp_path / "ou.pt"))
    start(Topology(), cfg, bus, Registry.load())
    px, _ = to_pixels(trefoil(200))
    w, h = int(px[:, 0].max()) + 20, int(px[:, 1].max()) + 20
    img = camera_pb2.Image(width=w, height=h, format=camera_pb2.PIXEL_FORMAT_RGB8, data=bytes(w * h * 3))
    (reply,) = bus.query(KEY, request(px, image=img), topology_pb2.TopologyReply)
    assert reply.error.code == common_pb2.ERROR_CODE_OK and len(reply.crossings) == 6
    (reply,) = bus.query(KEY, request(px), topology_pb2.TopologyReply)
    assert reply.error.code == common_pb2.ERROR_CODE_BAD_IMAGE
    with pytest.raises(FileNotFoundError, match="not found"):
        start(
            Topology(),
            TopologyConfig(instance="u", classifier=str(tmp_path / "no.pt")),
            FakeBus(),
            Registry.load(),
        )
