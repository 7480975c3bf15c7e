"""Foxglove views of what the recorder keeps: camera frames as ``foxglove.CompressedImage`` (PNG,
lossless) and traces as ``foxglove.ImageAnnotations``, so Foxglove opens a recording with no plugin.

The messages come from the ``foxglove-schemas-protobuf`` package (Foxglove's own compiled schemas);
PNG encoding is OpenCV's. A trace is drawn on the frame it was traced on: the annotations take the
timestamp of the camera image whose pixels the trace request carried (matched by digest), so
Foxglove's image panel pairs them; a request image no capture produced gets an image of its own.
"""

from __future__ import annotations

import hashlib

import cv2
import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from google.protobuf.timestamp_pb2 import Timestamp

from ltodo_msgs import camera_pb2, trace_pb2

CAMERA_FRAME = "camera"

#: One colour per cable index (RGBA in [0, 1]), repeated beyond six cables.
PALETTE = [
    (0.90, 0.10, 0.10),
    (0.10, 0.60, 0.95),
    (0.15, 0.80, 0.20),
    (0.95, 0.75, 0.05),
    (0.75, 0.20, 0.85),
    (0.05, 0.85, 0.80),
]


def image_digest(image: camera_pb2.Image) -> bytes:
    """Identity of an image's pixels (and shape), to tell which frame a trace request carried."""
    h = hashlib.blake2b(digest_size=16)
    h.update(f"{image.width}x{image.height}:{image.format}:{image.step}".encode())
    h.update(image.data)
    return h.digest()


def timestamp(ns: int) -> Timestamp:
    """A protobuf Timestamp of a nanosecond count."""
    ts = Timestamp()
    ts.FromNanoseconds(int(ns))
    return ts


def image_array(image: camera_pb2.Image) -> np.ndarray | None:
    """The pixels of an RGB8 or MONO8 image as an OpenCV array (BGR or grey); None for other
    formats (depth, segmentation) or a size that does not match the data."""
    w, h = image.width, image.height
    channels = {camera_pb2.PIXEL_FORMAT_RGB8: 3, camera_pb2.PIXEL_FORMAT_MONO8: 1}.get(image.format)
    if channels is None or w == 0 or h == 0:
        return None
    step = image.step or w * channels
    if step < w * channels or len(image.data) < step * h:
        return None
    rows = np.frombuffer(image.data, np.uint8, count=step * h).reshape(h, step)
    pixels = rows[:, : w * channels]
    if channels == 1:
        return np.ascontiguousarray(pixels)
    return cv2.cvtColor(pixels.reshape(h, w, 3), cv2.COLOR_RGB2BGR)


def compressed_image(image: camera_pb2.Image, stamp_ns: int) -> CompressedImage | None:
    """A lossless PNG ``foxglove.CompressedImage`` of ``image``, or None when it is no picture."""
    pixels = image_array(image)
    if pixels is None:
        return None
    # Level 1: several times faster than the default and still lossless; frames are not archived
    # for their size (the raw frame is in the file anyway).
    ok, png = cv2.imencode(".png", pixels, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        return None
    return CompressedImage(
        timestamp=timestamp(stamp_ns), frame_id=CAMERA_FRAME, data=png.tobytes(), format="png"
    )


def trace_annotations(reply: trace_pb2.TraceReply, stamp_ns: int) -> ImageAnnotations:
    """Each trace as a line strip in its cable's colour (brighter towards its end, so the direction
    shows), its points as dots, and the detected endpoints as white dots."""
    out = ImageAnnotations()
    ts = timestamp(stamp_ns)
    for trace in reply.traces:
        if not trace.points:
            continue
        r, g, b = PALETTE[trace.cable_index % len(PALETTE)]
        n = len(trace.points)
        points = [Point2(x=p.pixel.x, y=p.pixel.y) for p in trace.points]
        shades = [0.45 + 0.55 * (i / max(n - 1, 1)) for i in range(n)]
        out.points.append(
            PointsAnnotation(
                timestamp=ts,
                type=PointsAnnotation.LINE_STRIP,
                points=points,
                outline_color=Color(r=r, g=g, b=b, a=1.0),
                outline_colors=[Color(r=r * s, g=g * s, b=b * s, a=1.0) for s in shades],
                thickness=3.0,
            )
        )
    if reply.endpoints:
        out.points.append(
            PointsAnnotation(
                timestamp=ts,
                type=PointsAnnotation.POINTS,
                points=[Point2(x=e.x, y=e.y) for e in reply.endpoints],
                outline_color=Color(r=1.0, g=1.0, b=1.0, a=1.0),
                thickness=9.0,
            )
        )
    return out
