"""Zenoh adapter of perception: ``ltodo/perception/trace`` (TraceRequest -> TraceReply).

Decodes the RGB8 image, traces from the requested start pixels (or from detected endpoints) with
the requested tracer (``ltodo.perception.pipeline``), and encodes the traces. Bad images and
requests become ``TraceReply.error`` (BAD_IMAGE / MALFORMED / UNSUPPORTED), never an exception.
Several replicas may run: Zenoh delivers each query to one of them.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from ltodo.onnx_runtime import require_runtime
from ltodo.perception.pipeline import StartOffCable, trace_image
from ltodo.perception.trace import Termination
from ltodo_msgs import camera_pb2, common_pb2, trace_pb2
from services.runtime.config import RuntimeConfig, setting
from services.runtime.node import Service, ServiceContext
from services.runtime.node import main as run_main
from services.runtime.registry import Declaration
from services.runtime.replies import error_reply

log = logging.getLogger(__name__)

TERMINATION = {
    Termination.ENDPOINT: trace_pb2.TRACE_TERMINATION_ENDPOINT,
    Termination.EDGE: trace_pb2.TRACE_TERMINATION_EDGE,
    Termination.RETRACE: trace_pb2.TRACE_TERMINATION_RETRACE,
    Termination.STEP_LIMIT: trace_pb2.TRACE_TERMINATION_STEP_LIMIT,
}
KINDS = {"analytic": trace_pb2.TRACER_KIND_ANALYTIC, "learned": trace_pb2.TRACER_KIND_LEARNED}
MAX_SIDE = 8192


@dataclasses.dataclass
class PerceptionConfig(RuntimeConfig):
    """Perception settings."""

    tracer: str = setting("learned", "default tracer when a request leaves it unspecified: learned|analytic")
    weights: str = setting("", "learned tracer weights (default: models/tracer/tracer.pt)")
    max_steps: int = setting(400, "default step cap of a trace, steps")
    # torch by default: onnxruntime's outputs differ by ~3e-7, and the tracer's argmax on a
    # saturated heatmap turns that into traces that drift (see tests/test_onnx_runtime.py); onnx
    # becomes the default once `ltodo bench tracing` has measured it no worse. A serving image
    # without torch (the package without its `train` extra) must set runtime onnx.
    runtime: str = setting(
        "torch", "where the networks run: torch (the weights) | onnx (models/*/*.onnx, `ltodo export onnx`)"
    )


class BadRequest(ValueError):
    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


def decode_image(img: camera_pb2.Image) -> np.ndarray:
    """(H, W, 3) uint8 of an RGB8 ``Image``, or :class:`BadRequest` saying what is wrong."""
    w, h = int(img.width), int(img.height)
    if img.format != camera_pb2.PIXEL_FORMAT_RGB8:
        name = (
            camera_pb2.PixelFormat.Name(img.format)
            if img.format in camera_pb2.PixelFormat.values()
            else str(img.format)
        )
        raise BadRequest(
            common_pb2.ERROR_CODE_BAD_IMAGE, f"image format must be PIXEL_FORMAT_RGB8, got {name}"
        )
    if w == 0 or h == 0 or not img.data:
        raise BadRequest(common_pb2.ERROR_CODE_BAD_IMAGE, f"empty image ({w} x {h}, {len(img.data)} bytes)")
    if w < 16 or h < 16 or w > MAX_SIDE or h > MAX_SIDE:
        raise BadRequest(common_pb2.ERROR_CODE_BAD_IMAGE, f"image size {w} x {h} outside 16..{MAX_SIDE}")
    step = int(img.step) or 3 * w
    if step < 3 * w:
        raise BadRequest(common_pb2.ERROR_CODE_BAD_IMAGE, f"step {step} is less than 3 x width = {3 * w}")
    if len(img.data) != step * h:
        raise BadRequest(
            common_pb2.ERROR_CODE_BAD_IMAGE,
            f"image data is {len(img.data)} bytes, expected {step * h} for {w} x {h} RGB8 (step {step})",
        )
    rows = np.frombuffer(img.data, dtype=np.uint8).reshape(h, step)
    return np.ascontiguousarray(rows[:, : 3 * w].reshape(h, w, 3))


def handle(cfg: PerceptionConfig, req: trace_pb2.TraceRequest) -> trace_pb2.TraceReply:
    """Answer one request (pure function of the config and the request)."""
    try:
        rgb = decode_image(req.image)
        kind = {trace_pb2.TRACER_KIND_ANALYTIC: "analytic", trace_pb2.TRACER_KIND_LEARNED: "learned"}.get(
            req.tracer, cfg.tracer
        )
        starts = [(p.x, p.y) for p in req.start_pixels]
        for x, y in starts:
            if not (np.isfinite(x) and np.isfinite(y)):
                raise BadRequest(common_pb2.ERROR_CODE_NOT_FINITE, f"start pixel ({x}, {y}) is not finite")
            if not (0 <= x < rgb.shape[1] and 0 <= y < rgb.shape[0]):
                raise BadRequest(
                    common_pb2.ERROR_CODE_MALFORMED,
                    f"start pixel ({x:.1f}, {y:.1f}) is outside the {rgb.shape[1]} x {rgb.shape[0]} image",
                )
        try:
            out = trace_image(
                rgb,
                starts or None,
                tracer=kind,
                max_steps=req.max_steps or cfg.max_steps,
                weights=cfg.weights or None,
                runtime=cfg.runtime,
            )
        except StartOffCable as exc:
            raise BadRequest(common_pb2.ERROR_CODE_MALFORMED, str(exc)) from None
        except FileNotFoundError as exc:
            raise BadRequest(
                common_pb2.ERROR_CODE_UNSUPPORTED, f"learned tracer weights missing: {exc}"
            ) from None
    except BadRequest as exc:
        return error_reply(trace_pb2.TraceReply, exc.code, str(exc))
    reply = trace_pb2.TraceReply()
    for i, t in enumerate(out.traces):
        reply.traces.append(
            trace_pb2.Trace(
                header=req.header,
                cable_index=i,
                points=[
                    trace_pb2.TracePoint(
                        pixel=common_pb2.Vector2(x=float(p[0]), y=float(p[1])), confidence=float(c)
                    )
                    for p, c in zip(t.path, t.confidence, strict=True)
                ],
                termination=TERMINATION[t.termination],
                tracer=KINDS[kind],
            )
        )
    reply.endpoints.extend(common_pb2.Vector2(x=float(e[0]), y=float(e[1])) for e in out.endpoints)
    return reply


class Perception(Service):
    """Declares ``ltodo/perception/trace``."""

    name = "perception"
    config_class = PerceptionConfig
    declarations = [Declaration("ltodo/perception/trace", "queryable")]
    capabilities = ["trace/analytic", "trace/learned"]

    def run(self, ctx: ServiceContext) -> None:
        cfg = ctx.cfg
        if cfg.tracer not in KINDS:
            raise ValueError(f"tracer must be analytic or learned, got {cfg.tracer!r}")
        require_runtime(cfg.runtime)  # runtime torch without torch installed: refused here, saying why
        ctx.details["tracer"] = cfg.tracer
        ctx.queryable("ltodo/perception/trace", lambda req: handle(cfg, req))


def main() -> int:
    """Entry point of ``python -m services.perception``."""
    return run_main(Perception)
