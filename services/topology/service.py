"""Zenoh adapter of topology: ``ltodo/topology/analyze`` (crossings, knots, grasp points from traces).

A :class:`~ltodo_msgs.topology_pb2.TopologyRequest` carries the traced cables (pixels) and optionally
the image. The first trace is the cable of interest; the reply (:func:`handle`) has its corrected
self-crossing visits, the sequence after cancellation, the exact verdict for the cable closed above,
the potential knots kept after the exact check (``KnotRange.first``/``last`` index ``crossings``) and
the pinch and cage grasps for the first knot (``position`` is left unset: no depth here).

Over/under comes from an :class:`~ltodo.topology.cable_state.OverUnderClassifier` given to
:class:`Topology`, else from the weights named by the ``classifier`` setting: by default the shipped
``models/classifier/classifier.pt`` (``ltodo train classifier``). With the setting empty there is
none, and a request whose cable crosses itself is answered ``ERROR_CODE_UNSUPPORTED`` (a cable
without self-crossings needs no labels and gets a full answer); with a classifier that reads the
image (the shipped one), such a request without an image is answered ``ERROR_CODE_BAD_IMAGE``.
``Trace`` has no field for labels, so labelled crossings cannot be sent here; callers that have labels use
:func:`ltodo.topology.cable_state.analyze_traces` (or ``ltodo topology``) directly.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import numpy as np

from ltodo.topology.cable_state import CableState, OverUnderClassifier, analyze_traces
from ltodo.topology.trace_crossings import crossings_from_traces
from ltodo_msgs import camera_pb2, common_pb2, topology_pb2
from services.runtime.config import RuntimeConfig, setting
from services.runtime.node import Service, ServiceContext
from services.runtime.node import main as run_main
from services.runtime.registry import Declaration
from services.runtime.replies import error_reply, unsupported

log = logging.getLogger(__name__)

KEY = "ltodo/topology/analyze"
# the shipped weights (ltodo.topology.classifier.DEFAULT_WEIGHTS, spelled out to keep torch unimported)
DEFAULT_CLASSIFIER = str(Path(__file__).resolve().parents[2] / "models" / "classifier" / "classifier.pt")


@dataclasses.dataclass
class TopologyConfig(RuntimeConfig):
    """Topology settings."""

    classifier: str = setting(
        DEFAULT_CLASSIFIER,
        "over/under classifier weights (a CnnClassifier.save file; default: the shipped ones); empty: "
        "none, and requests whose cable crosses itself are answered ERROR_CODE_UNSUPPORTED",
    )
    # torch by default, like perception's tracer (same networks, same measured behaviour)
    runtime: str = setting(
        "torch", "where the classifier runs: torch | onnx (its .onnx beside the weights, `ltodo export onnx`)"
    )


def load_classifier(path: str, runtime: str = "torch") -> OverUnderClassifier:
    """The CNN classifier saved at ``path``, run by ``runtime`` (``onnx``: the network exported
    beside the weights; ``torch``: the weights)."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"over/under classifier weights not found: {path}")
    from ltodo.topology.classifier import CnnClassifier

    return CnnClassifier.load(path, runtime=runtime)


class BadRequest(ValueError):
    """A request this service refuses, with the error code to reply."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


def decode_traces(req: topology_pb2.TopologyRequest) -> list[np.ndarray]:
    """The request's traces as ``(N, 2)`` pixel arrays; raises :class:`BadRequest`."""
    out = []
    for i, tr in enumerate(req.traces):
        pts = np.array([(p.pixel.x, p.pixel.y) for p in tr.points], dtype=float).reshape(-1, 2)
        if len(pts) < 2:
            raise BadRequest(common_pb2.ERROR_CODE_MALFORMED, f"traces[{i}] has {len(pts)} points, needs 2")
        if not np.all(np.isfinite(pts)):
            bad = int(np.argwhere(~np.isfinite(pts))[0][0])
            raise BadRequest(common_pb2.ERROR_CODE_NOT_FINITE, f"traces[{i}] point {bad} is not finite")
        out.append(pts)
    return out


def decode_image(img: camera_pb2.Image) -> np.ndarray | None:
    """RGB8 or MONO8 pixels as ``(H, W, C)`` uint8, ``None`` when the request has no image."""
    if not img.data:
        return None
    channels = {camera_pb2.PIXEL_FORMAT_RGB8: 3, camera_pb2.PIXEL_FORMAT_MONO8: 1}.get(img.format)
    if channels is None:
        raise BadRequest(common_pb2.ERROR_CODE_BAD_IMAGE, "image format must be RGB8 or MONO8")
    w, h = int(img.width), int(img.height)
    step = int(img.step) or channels * w
    if w == 0 or h == 0 or step < channels * w or len(img.data) != step * h:
        raise BadRequest(
            common_pb2.ERROR_CODE_BAD_IMAGE,
            f"image data is {len(img.data)} bytes for {w} x {h} (step {step})",
        )
    rows = np.frombuffer(img.data, dtype=np.uint8).reshape(h, step)
    return np.ascontiguousarray(rows[:, : channels * w].reshape(h, w, channels))


def _v2(xy) -> common_pb2.Vector2:
    return common_pb2.Vector2(x=float(xy[0]), y=float(xy[1]))


def encode(state: CableState) -> topology_pb2.TopologyReply:
    """The reply for an analysed cable."""

    def crossing(c) -> topology_pb2.Crossing:
        return topology_pb2.Crossing(
            id=c.id,
            over=c.over,
            confidence=c.confidence,
            pixel=_v2(c.xy),
            heading=_v2(c.heading),
            trace_index=max(int(np.floor(c.trace_index)), 0),
            cable_index=c.cable,
        )

    a = state.analysis
    reply = topology_pb2.TopologyReply(
        crossings=[crossing(c) for c in state.crossings],
        cancelled=[crossing(c) for c in a.cancellation.crossings],
        knotted=bool(a.verdict.knotted),
        knot_type=a.verdict.knot_type or "",
        knots=[topology_pb2.KnotRange(first=k.first, last=k.last, confidence=k.confidence) for k in a.knots],
    )
    kinds = {"pinch": topology_pb2.GRASP_KIND_PINCH, "cage": topology_pb2.GRASP_KIND_CAGE}
    for g in state.grasps or ():
        reply.grasps.append(
            topology_pb2.GraspPoint(
                kind=kinds[g.kind],
                pixel=_v2(g.pixel),
                trace_index=g.trace_index,
                pull_direction=_v2(g.pull_direction),
                graspability=float(g.cable_pixels),
            )
        )
    return reply


def handle(
    req: topology_pb2.TopologyRequest, classifier: OverUnderClassifier | None = None
) -> topology_pb2.TopologyReply:
    """Answer one request (a pure function of the request and the classifier)."""
    if not req.traces:
        return unsupported(
            topology_pb2.TopologyReply,
            "topology analysis without traces (tracing the image inside this service)",
            "send the traces from ltodo/perception",
        )
    try:
        traces = decode_traces(req)
        image = decode_image(req.image)
        visits = crossings_from_traces(traces)
        own = [v for v in visits[0] if v.other_cable == 0]
        if own and classifier is None:
            return unsupported(
                topology_pb2.TopologyReply,
                f"over/under classification of the {len(own) // 2} self-crossings from the image",
                "no classifier weights configured (setting `classifier` is empty)",
            )
        if own and image is None and getattr(classifier, "needs_image", False):
            raise BadRequest(
                common_pb2.ERROR_CODE_BAD_IMAGE,
                f"the traced cable crosses itself {len(own) // 2} times and the request has no image: "
                "over/under is classified from image crops (send the frame the traces come from)",
            )
        source = classifier if classifier is not None else []
        state = analyze_traces(traces, source, image=image)
    except BadRequest as exc:
        return error_reply(topology_pb2.TopologyReply, exc.code, str(exc))
    except ValueError as exc:
        return error_reply(topology_pb2.TopologyReply, common_pb2.ERROR_CODE_MALFORMED, str(exc))
    if state.analysis.verdict.knotted is None:  # the traces always give a drawable diagram
        log.error("no knot verdict: %s", state.analysis.verdict.reason)
        return error_reply(
            topology_pb2.TopologyReply,
            common_pb2.ERROR_CODE_INTERNAL,
            f"no knot verdict for the traced cable: {state.analysis.verdict.reason}",
        )
    return encode(state)


class Topology(Service):
    """Declares ``ltodo/topology/analyze``; over/under from ``classifier``, else from the weights
    named by the ``classifier`` setting, else none."""

    name = "topology"
    config_class = TopologyConfig
    declarations = [Declaration(KEY, "queryable")]
    capabilities = ["crossings", "cancellation", "knot_verdict", "grasps"]

    def __init__(self, classifier: OverUnderClassifier | None = None) -> None:
        self.classifier = classifier

    def run(self, ctx: ServiceContext) -> None:
        path = getattr(ctx.cfg, "classifier", "")
        if self.classifier is None and path:
            self.classifier = load_classifier(path, getattr(ctx.cfg, "runtime", "torch"))
        ctx.details["classifier"] = type(self.classifier).__name__ if self.classifier else "none"
        if self.classifier is not None:  # over/under of self-crossings needs the classifier
            self.capabilities = [*type(self).capabilities, "over_under"]
        ctx.queryable(KEY, lambda req: handle(req, self.classifier))


def main() -> int:
    """Entry point of ``python -m services.topology``."""
    return run_main(Topology)
