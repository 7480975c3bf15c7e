"""Overlays: traces, endpoints, crossings, knots, grasp points and planned grasps drawn on a frame.

Pure: every function takes an ``(H, W, 3)`` uint8 image and returns a new one; the input is never
modified. Drawing is OpenCV's (anti-aliased lines, circles, markers, arrows, text), not pixel stamping.

Conventions (the same as :class:`ltodo.perception.trace.TraceResult` and ``ltodo_msgs.TracePoint``):

- a point is ``(x, y)`` in pixels, **x right, y down**, floats allowed (drawn with sub-pixel
  precision); an image is indexed ``image[y, x]`` (row, column);
- the image is RGB and every colour here is an ``(r, g, b)`` triple in that order (OpenCV draws
  channel values as given, so no BGR swap is needed for drawing; only its colour maps are BGR and
  are converted here);
- an angle in the image (:attr:`PlannedMark.yaw`) is in radians from +x towards +y: on screen that
  turns clockwise, because y points down. :func:`grasp_in_image` gets it from a base-frame yaw.

Inputs are plain numpy arrays and the small dataclasses below (not protobuf): the caller converts a
``ltodo_msgs.Crossing`` to a :class:`CrossingMark`, and so on; :func:`crossing_marks` and
:func:`knot_marks` do it for ``ltodo.topology`` results, :func:`grasp_in_image` for a base-frame
grasp. Points are checked first: a wrong shape or a NaN raises ValueError naming the input, and the
input image is never changed.

>>> import numpy as np
>>> img = np.zeros((60, 100, 3), np.uint8)
>>> out = draw(img, Scene(traces=[np.array([[10.0, 30.0], [90.0, 30.0]])]))
>>> bool(out[30, 50].any()), bool(img.any())  # drawn on a copy; the input is untouched
(True, False)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

RGB = tuple[int, int, int]

_SHIFT = 4  # fractional bits for OpenCV's sub-pixel drawing (coordinates * 16)
_PIECE = 4.0  # px: longest piece of a trace drawn in one colour
_LIMIT = 1 << 20  # coordinates are clipped to +-1M px before the int32 conversion OpenCV needs


@dataclass(frozen=True)
class Style:
    """Sizes (pixels) and colours (RGB). The defaults suit 516 x 386 to 1032 x 772 frames."""

    trace_thickness: int = 3
    colormap: int = cv2.COLORMAP_TURBO  # start of a trace blue, end red
    endpoint_colour: RGB = (255, 0, 0)
    endpoint_size: int = 14
    over_colour: RGB = (0, 200, 0)  # crossing where the trace passes over
    under_colour: RGB = (255, 140, 0)  # crossing where it passes under
    unknown_colour: RGB = (200, 200, 200)
    crossing_radius: int = 9
    knot_colour: RGB = (255, 0, 255)
    cage_colour: RGB = (0, 255, 255)
    pinch_colour: RGB = (255, 255, 0)
    grasp_colour: RGB = (255, 255, 255)
    marker_size: int = 16
    arrow_length: int = 40
    font_scale: float = 0.45
    text_colour: RGB = (255, 255, 255)
    outline_colour: RGB = (0, 0, 0)  # behind text and marks, so they read on any background


@dataclass(frozen=True)
class CrossingMark:
    """One crossing as the trace meets it: ``over`` True when the trace passes over the other strand
    (label ``O``), False under (``U``), None unknown (``?``); ``confidence`` in [0, 1] is shown as
    text. Pass one visit per physical crossing (``ltodo_msgs.Crossing`` lists two, one over, one
    under, at the same pixel); ``id`` is shown when given."""

    pixel: tuple[float, float]
    over: bool | None
    confidence: float
    id: int | None = None


@dataclass(frozen=True)
class KnotMark:
    """A knot: the pixels of its crossings ((K, 2), K >= 1) and a label such as ``"3_1"``."""

    crossings: np.ndarray
    label: str = "knot"
    confidence: float | None = None


@dataclass(frozen=True)
class GraspMark:
    """A cage or pinch point found by topology: ``kind`` is ``"cage"`` or ``"pinch"``; an optional
    ``pull`` direction (image-plane vector, any length) draws an arrow."""

    kind: str
    pixel: tuple[float, float]
    pull: tuple[float, float] | None = None


@dataclass(frozen=True)
class PlannedMark:
    """A planned gripper target in the image: the arm (``"left"``/``"right"``), its role in the
    primitive (``cage``, ``pinch``, ``grasp``, ...: shown as text), the tool point's pixel and
    ``yaw``, the image-plane angle of the fingers' closing axis (radians from +x towards +y)."""

    arm: str
    role: str
    pixel: tuple[float, float]
    yaw: float


@dataclass
class Scene:
    """Everything :func:`draw` can put on one frame; every field may be left empty."""

    traces: Sequence[np.ndarray] = ()
    endpoints: np.ndarray | None = None
    crossings: Sequence[CrossingMark] = ()
    knots: Sequence[KnotMark] = ()
    grasps: Sequence[GraspMark] = ()
    planned: Sequence[PlannedMark] = ()
    style: Style = field(default_factory=Style)


# ---------------------------------------------------------------- checks


def check_image(image: np.ndarray) -> np.ndarray:
    """``image`` as an (H, W, 3) uint8 array, or ValueError saying what is wrong."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.shape[0] == 0 or img.shape[1] == 0:
        raise ValueError(f"overlay: expected an (H, W, 3) RGB image, got shape {img.shape}")
    if img.dtype != np.uint8:
        raise ValueError(f"overlay: expected a uint8 image, got {img.dtype}")
    return img


def check_points(points, name: str, min_points: int = 1) -> np.ndarray:
    """``points`` as a finite (N, 2) float64 array of (x, y) pixels, or ValueError naming ``name``."""
    try:
        pts = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"overlay: {name} must be numbers, got {type(points).__name__}") from None
    if pts.size == 0 and min_points == 0:
        return pts.reshape(0, 2)
    if pts.ndim == 1 and pts.shape == (2,):
        pts = pts.reshape(1, 2)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"overlay: {name} must be (N, 2) (x, y) pixels, got shape {pts.shape}")
    if len(pts) < min_points:
        raise ValueError(f"overlay: {name} needs at least {min_points} point(s), got {len(pts)}")
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(f"overlay: {name} point {k} is not finite: {pts[k].tolist()}")
    return pts


def _check_number(value, name: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"overlay: {name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or not lo <= v <= hi:
        raise ValueError(f"overlay: {name} must be a finite number in [{lo}, {hi}], got {value!r}")
    return v


# ---------------------------------------------------------------- primitives (draw into ``img``)


def _fix(pts: np.ndarray) -> np.ndarray:
    """Sub-pixel fixed-point int32 coordinates for OpenCV (``shift=_SHIFT``)."""
    return np.rint(np.clip(pts, -_LIMIT, _LIMIT) * (1 << _SHIFT)).astype(np.int32)


def _ipt(p) -> tuple[int, int]:
    x, y = np.clip(np.rint(np.asarray(p, dtype=np.float64)), -_LIMIT, _LIMIT).astype(int)
    return int(x), int(y)


def _text(img: np.ndarray, text: str, org, style: Style, colour: RGB | None = None) -> None:
    """Outlined text with its bottom-left corner at ``org`` (kept inside the image when it fits)."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    (tw, th), base = cv2.getTextSize(text, font, style.font_scale, 1)
    h, w = img.shape[:2]
    x, y = _ipt(org)
    x = min(max(x, 1), max(w - tw - 1, 1))
    y = min(max(y, th + 1), max(h - base - 1, th + 1))
    cv2.putText(img, text, (x, y), font, style.font_scale, style.outline_colour, 3, cv2.LINE_AA)
    cv2.putText(img, text, (x, y), font, style.font_scale, colour or style.text_colour, 1, cv2.LINE_AA)


def trace_colours(n: int, colormap: int = cv2.COLORMAP_TURBO) -> np.ndarray:
    """(n, 3) uint8 RGB colours running along ``colormap`` from the first to the last point."""
    if n <= 0:
        return np.zeros((0, 3), np.uint8)
    ramp = np.linspace(0, 255, n).round().astype(np.uint8).reshape(-1, 1)
    return cv2.applyColorMap(ramp, colormap).reshape(-1, 3)[:, ::-1].copy()


def _trace_into(img: np.ndarray, pts: np.ndarray, style: Style) -> None:
    lut = trace_colours(256, style.colormap)
    if len(pts) == 0:  # a trace message with no points: nothing to draw
        return
    if len(pts) == 1:
        cv2.circle(img, _ipt(pts[0]), style.trace_thickness, tuple(int(c) for c in lut[0]), -1, cv2.LINE_AA)
        return
    # Colour by arc length, so a densely sampled stretch does not take more of the colour map, and
    # cut long segments into pieces of at most _PIECE px so the colour changes smoothly along them.
    # (A segment far longer than the image, only from points far outside it, gets fewer pieces.)
    pts = np.clip(pts, -_LIMIT, _LIMIT)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    steps = np.clip(np.ceil(seg / _PIECE), 1, 2 * sum(img.shape[:2]) / _PIECE).astype(int)
    fine = [pts[:1]] + [
        a + (b - a) * (np.arange(1, n + 1) / n)[:, None]
        for a, b, n in zip(pts[:-1], pts[1:], steps, strict=True)
    ]
    fine = np.concatenate(fine)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(fine, axis=0), axis=1))])
    frac = s / s[-1] if s[-1] > 0 else np.linspace(0.0, 1.0, len(fine))
    fixed = _fix(fine)
    outline = style.trace_thickness + 2
    cv2.polylines(img, [fixed.reshape(-1, 1, 2)], False, style.outline_colour, outline, cv2.LINE_AA, _SHIFT)
    index = np.rint(255 * 0.5 * (frac[:-1] + frac[1:])).astype(int)
    for k in range(len(fine) - 1):
        colour = tuple(int(c) for c in lut[index[k]])
        a, b = (int(v) for v in fixed[k]), (int(v) for v in fixed[k + 1])
        cv2.line(img, tuple(a), tuple(b), colour, style.trace_thickness, cv2.LINE_AA, _SHIFT)


def _endpoints_into(img: np.ndarray, pts: np.ndarray, style: Style) -> None:
    for p in pts:
        x, y = _ipt(p)
        r = style.endpoint_size // 2
        cv2.rectangle(img, (x - r, y - r), (x + r, y + r), style.outline_colour, 4, cv2.LINE_AA)
        cv2.rectangle(img, (x - r, y - r), (x + r, y + r), style.endpoint_colour, 2, cv2.LINE_AA)


def _crossing_colour(over: bool | None, style: Style) -> RGB:
    return style.unknown_colour if over is None else (style.over_colour if over else style.under_colour)


def _crossing_into(img: np.ndarray, c: CrossingMark, k: int, style: Style, line: int = 0) -> None:
    """One crossing; ``line`` > 0 writes the label that many lines lower (the second visit of a
    crossing given at the same pixel gets its own line instead of overwriting the first)."""
    (p,) = check_points(c.pixel, f"crossings[{k}].pixel")
    conf = _check_number(c.confidence, f"crossings[{k}].confidence", 0.0, 1.0)
    if c.over not in (True, False, None):
        raise ValueError(f"overlay: crossings[{k}].over must be True, False or None, got {c.over!r}")
    colour = _crossing_colour(c.over, style)
    centre, r = _ipt(p), style.crossing_radius
    cv2.circle(img, centre, r, style.outline_colour, 4, cv2.LINE_AA)
    cv2.circle(img, centre, r, colour, 2, cv2.LINE_AA)
    letter = "?" if c.over is None else ("O" if c.over else "U")
    tag = f"{letter} {conf:.2f}" if c.id is None else f"#{c.id} {letter} {conf:.2f}"
    step = cv2.getTextSize(tag, cv2.FONT_HERSHEY_SIMPLEX, style.font_scale, 1)[0][1] + 5
    _text(img, tag, (centre[0] + r + 2, centre[1] - r // 2 + line * step), style, colour)


def _crossings_into(img: np.ndarray, crossings: Sequence[CrossingMark], style: Style) -> None:
    lines: dict[tuple[int, int], int] = {}
    for k, c in enumerate(crossings):
        (p,) = check_points(c.pixel, f"crossings[{k}].pixel")
        key = _ipt(p)
        _crossing_into(img, c, k, style, lines.get(key, 0))
        lines[key] = lines.get(key, 0) + 1


def _knot_into(img: np.ndarray, knot: KnotMark, k: int, style: Style) -> None:
    pts = check_points(knot.crossings, f"knots[{k}].crossings")
    conf = None if knot.confidence is None else _check_number(knot.confidence, f"knots[{k}].confidence", 0, 1)
    pad = style.crossing_radius + 6
    for p in pts:
        cv2.circle(img, _ipt(p), pad, style.knot_colour, 3, cv2.LINE_AA)
    lo, hi = pts.min(axis=0) - pad - 4, pts.max(axis=0) + pad + 4
    cv2.rectangle(img, _ipt(lo), _ipt(hi), style.knot_colour, 2, cv2.LINE_AA)
    label = str(knot.label) if conf is None else f"{knot.label} {conf:.2f}"
    (_, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, style.font_scale, 1)
    above = lo[1] - 4 - th >= 0  # above the box, else below it (not over the crossings' labels)
    _text(img, label, (lo[0], lo[1] - 4 if above else hi[1] + th + 4), style, style.knot_colour)


def _grasp_into(img: np.ndarray, g: GraspMark, k: int, style: Style) -> None:
    (p,) = check_points(g.pixel, f"grasps[{k}].pixel")
    if g.kind not in ("cage", "pinch"):
        raise ValueError(f"overlay: grasps[{k}].kind must be 'cage' or 'pinch', got {g.kind!r}")
    colour = style.cage_colour if g.kind == "cage" else style.pinch_colour
    marker = cv2.MARKER_SQUARE if g.kind == "cage" else cv2.MARKER_DIAMOND
    c = _ipt(p)
    cv2.drawMarker(img, c, style.outline_colour, marker, style.marker_size, 4, cv2.LINE_AA)
    cv2.drawMarker(img, c, colour, marker, style.marker_size, 2, cv2.LINE_AA)
    if g.pull is not None:
        (d,) = check_points(g.pull, f"grasps[{k}].pull")
        n = float(np.linalg.norm(d))
        if n > 0:
            tip = p + d / n * style.arrow_length
            cv2.arrowedLine(img, c, _ipt(tip), colour, 2, cv2.LINE_AA, 0, 0.25)
    _text(img, g.kind, (c[0] + style.marker_size // 2 + 3, c[1] + style.marker_size // 2 + 10), style, colour)


def _planned_into(img: np.ndarray, g: PlannedMark, k: int, style: Style) -> None:
    (p,) = check_points(g.pixel, f"planned[{k}].pixel")
    a = _check_number(g.yaw, f"planned[{k}].yaw")
    c = _ipt(p)
    d = np.array([math.cos(a), math.sin(a)]) * style.arrow_length / 2
    # The closing axis as a double-headed arrow (a parallel gripper is symmetric), the tool point a cross.
    for sign in (1.0, -1.0):
        tip = _ipt(p + sign * d)
        cv2.arrowedLine(img, c, tip, style.outline_colour, 4, cv2.LINE_AA, 0, 0.3)
        cv2.arrowedLine(img, c, tip, style.grasp_colour, 2, cv2.LINE_AA, 0, 0.3)
    cv2.drawMarker(img, c, style.outline_colour, cv2.MARKER_CROSS, style.marker_size, 4, cv2.LINE_AA)
    cv2.drawMarker(img, c, style.grasp_colour, cv2.MARKER_CROSS, style.marker_size, 2, cv2.LINE_AA)
    _text(img, f"{g.arm} {g.role}", (c[0] + 6, c[1] - style.arrow_length // 2 - 4), style, style.grasp_colour)


# ---------------------------------------------------------------- public drawing calls (copy in, copy out)


def draw_trace(image: np.ndarray, points: np.ndarray, style: Style = Style()) -> np.ndarray:
    """``image`` with the path ``points`` ((N, 2) (x, y)) coloured from start to end along
    ``style.colormap`` (by arc length; the default TURBO runs blue to red), over a dark outline.
    An empty path draws nothing; a single point is a dot in the start colour."""
    img = check_image(image).copy()
    _trace_into(img, check_points(points, "trace", min_points=0), style)
    return img


def draw_endpoints(image: np.ndarray, points: np.ndarray, style: Style = Style()) -> np.ndarray:
    """``image`` with a square box around each (x, y) of ``points`` ((K, 2), may be empty)."""
    img = check_image(image).copy()
    _endpoints_into(img, check_points(points, "endpoints", min_points=0), style)
    return img


def draw_crossings(
    image: np.ndarray, crossings: Sequence[CrossingMark], style: Style = Style()
) -> np.ndarray:
    """``image`` with a ring at each crossing (over: ``style.over_colour``, under: ``under_colour``)
    and its label, ``O 0.93`` / ``U 0.71`` / ``? 0.50`` (with ``#id`` first when given); marks at
    the same pixel (both visits of one crossing) get their labels on successive lines."""
    img = check_image(image).copy()
    _crossings_into(img, crossings, style)
    return img


def draw_knots(image: np.ndarray, knots: Sequence[KnotMark], style: Style = Style()) -> np.ndarray:
    """``image`` with each knot's crossings ringed and boxed in ``style.knot_colour``, and its label."""
    img = check_image(image).copy()
    for k, knot in enumerate(knots):
        _knot_into(img, knot, k, style)
    return img


def draw_grasps(image: np.ndarray, points: Sequence[GraspMark], style: Style = Style()) -> np.ndarray:
    """``image`` with cage points as squares and pinch points as diamonds, labelled, with the pull arrow."""
    img = check_image(image).copy()
    for k, g in enumerate(points):
        _grasp_into(img, g, k, style)
    return img


def draw_planned(image: np.ndarray, grasp: PlannedMark, style: Style = Style()) -> np.ndarray:
    """``image`` with the planned grasp: a cross at the tool point, a double arrow along the fingers'
    closing axis and ``"<arm> <role>"``."""
    img = check_image(image).copy()
    _planned_into(img, grasp, 0, style)
    return img


def draw(image: np.ndarray, scene: Scene) -> np.ndarray:
    """``image`` with everything in ``scene``, bottom to top: traces, knots, crossings, endpoints,
    grasp points, planned grasps. A bad mark raises ValueError (naming it) and the input image is
    never touched: drawing happens on a copy, which is dropped."""
    img = check_image(image).copy()
    traces = [check_points(t, f"traces[{i}]", min_points=0) for i, t in enumerate(scene.traces)]
    ends = None if scene.endpoints is None else check_points(scene.endpoints, "endpoints", min_points=0)
    st = scene.style
    for t in traces:
        _trace_into(img, t, st)
    for k, knot in enumerate(scene.knots):
        _knot_into(img, knot, k, st)
    _crossings_into(img, scene.crossings, st)
    if ends is not None:
        _endpoints_into(img, ends, st)
    for k, g in enumerate(scene.grasps):
        _grasp_into(img, g, k, st)
    for k, g in enumerate(scene.planned):
        _planned_into(img, g, k, st)
    return img


def draw_overlay(
    image: np.ndarray,
    traces: Sequence[np.ndarray] = (),
    endpoints: np.ndarray | None = None,
    crossings: Sequence[CrossingMark] = (),
    knots: Sequence[KnotMark] = (),
    grasps: Sequence[GraspMark] = (),
    planned: Sequence[PlannedMark] = (),
    style: Style = Style(),
) -> np.ndarray:
    """:func:`draw` with the scene given as keywords."""
    return draw(image, Scene(traces, endpoints, crossings, knots, grasps, planned, style))


def grasp_in_image(
    project: Callable[[np.ndarray], np.ndarray],
    position: Sequence[float],
    yaw: float,
    arm: str,
    role: str = "pinch",
    reach: float = 0.03,
) -> PlannedMark:
    """A :class:`PlannedMark` from a base-frame grasp (``position`` in metres, ``yaw`` of the closing
    axis about base z, as in ``ltodo.policy.actions.GraspPose``): ``project`` maps (N, 3) base-frame
    points to (N, 2) pixels (e.g. ``PinholeCamera.project``); the image yaw is that of the projected
    segment from the position to ``reach`` metres along the closing axis."""
    pos = np.asarray(position, dtype=np.float64).reshape(3)
    yaw = _check_number(yaw, "yaw")
    if not np.isfinite(pos).all():
        raise ValueError(f"overlay: grasp position is not finite: {pos.tolist()}")
    ends = np.stack([pos, pos + reach * np.array([math.cos(yaw), math.sin(yaw), 0.0])])
    px = check_points(project(ends), "projected grasp", min_points=2)
    d = px[1] - px[0]
    return PlannedMark(arm, role, (float(px[0, 0]), float(px[0, 1])), math.atan2(d[1], d[0]))


def crossing_marks(crossings: Sequence) -> list[CrossingMark]:
    """One :class:`CrossingMark` per physical crossing from ``ltodo.topology.Crossing`` visits (or
    anything with ``id``, ``over``, ``confidence`` and ``xy``): the first visit of each id in the
    order given (so O/U says what the trace does when it first meets the crossing); visits whose
    pixel is unknown (NaN ``xy``, e.g. crossings from a 3-D polyline) are left out."""
    out: dict[int, CrossingMark] = {}
    for c in crossings:
        if int(c.id) in out or not np.isfinite(np.asarray(c.xy, dtype=float)).all():
            continue
        out[int(c.id)] = CrossingMark(
            (float(c.xy[0]), float(c.xy[1])), bool(c.over), float(c.confidence), int(c.id)
        )
    return list(out.values())


def knot_marks(knots: Sequence, crossings: Sequence) -> list[KnotMark]:
    """:class:`KnotMark` of each ``ltodo.topology.PotentialKnot`` (``crossing_ids``, ``confidence``,
    ``knot_type``), placed at the pixels of those crossings in ``crossings`` (the visits it was
    found in); a knot none of whose crossings has a known pixel is left out."""
    where = {m.id: m.pixel for m in crossing_marks(crossings)}
    out = []
    for k in knots:
        pts = [where[i] for i in k.crossing_ids if i in where]
        if pts:
            out.append(KnotMark(np.array(pts, dtype=float), k.knot_type or "knot?", float(k.confidence)))
    return out
