"""Learning from one demonstration (appendix 7.4, issue 12): the demo file and mapping it onto a new
configuration. Pure: no transport, no robot; the robot task is :mod:`ltodo.policy.demo_policy`.

**The file** (JSON, :class:`Demonstration`)::

    {"version": 1,
     "image": {"path": "demo.png", "width": 1032, "height": 772},
     "start": [412.0, 95.5],
     "mode": "auto",
     "endpoint": null,
     "steps": [{"pick": [500, 300], "place": [520, 340], "mode": "arc_length"},
               {"pick": [610, 280], "place": [600, 250],
                "trace": [[412.0, 95.5], [416.0, 99.0], ...]}]}

``start`` is the pixel of the cable of interest's endpoint the trace starts from (it tells that cable
from the distractors and fixes the direction of arc length). ``mode`` (per demo, and optionally per
step, as in Figure 9 whose first step is arc-length relative and second crossing relative) is one of
``arc_length``, ``crossing_fraction``, ``knot`` or ``auto``; ``endpoint`` (``"start"``, ``"end"`` or
``null``) names the endpoint arc length is measured from. ``image.path`` is optional (relative to the
file); the size is not, since every pixel is checked against it. A step's optional ``trace`` is the
cable of interest just before that step (see :class:`PickPlace`). Unknown keys are errors (a typo
must not silently drop a field). Every problem is one :class:`DemoError` naming the JSON path.

**The mapping** (:func:`map_demo`): each pick and place is parameterised on the demo's trace
(:mod:`ltodo.policy.demo_params`) and re-expressed on the new trace:

* ``arc_length``: the same fraction of the trace's length when ``endpoint`` is ``null`` (equal to
  the paper's absolute arc length when the two traces are equally long, and right for a longer or
  nearer cable); with a named endpoint, the same absolute arc length from that endpoint in pixels
  (a trace cut short at its other end, or a step made relative to the far end, still maps).
* ``crossing_fraction``: the same fraction of the way between the same two self-crossing visits.
* ``knot``: the same place relative to the same knot's span.
* ``auto``: ``crossing_fraction`` when both traces have the same crossing structure (the same
  sequence of visits, paired alike, with the same over/under labels), else ``arc_length``; the result
  says which and why.

Offsets from the cable: a pick keeps its offset as measured (it is the grasp's placement on the
cable, about 0, and does not grow with the cable); a place's offset (along and across) is scaled by
the ratio, new over demo, of the length the mode measures against
(:func:`~ltodo.policy.demo_params.reference_length`): where the cable is put is part of the shape
being made, which grows with the cable. That length is the whole trace for ``arc_length`` by
fraction, the stretch from the first to the last crossing visit for ``crossing_fraction`` and the
knot's span for ``knot``, so a longer lead or tail does not blow up a place made relative to a loop;
with a named endpoint lengths are absolute and the scale is 1.

Mirroring: offsets live in the trace frame with the normal the tangent turned +90 degrees, and a
mirror image turns that into -90 degrees, so a mirrored configuration keeps every arc-length
parameter but puts the place on the other side of the cable. The demo's first self-crossing records
the handedness (:attr:`~ltodo.policy.demo_params.TraceContext.handedness`, ``sign(h1 x h2)`` of its
visits' headings: a mirror flips it, a rigid motion does not); when the new trace's first crossing
has the opposite sign, the normal part of every offset is negated. What that keeps is the side of
the cable relative to the loop it makes, which is what a knot-tying place needs, also for a loop
that was laid the other way round without mirroring anything else. When one of the two traces has
no crossing the handedness is unknown and nothing is flipped.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ltodo.policy.demo_params import Form, PointParams, TraceContext, parameterise, reference_length, to_pixel

VERSION = 1
MODES: tuple[str, ...] = ("arc_length", "crossing_fraction", "knot", "auto")
ENDPOINTS: tuple[str, ...] = ("start", "end")


class DemoError(ValueError):
    """A demonstration that cannot be used: what is wrong and where (a JSON path such as
    ``$.steps[1].place[0]``; ``source`` is the file when there is one)."""

    def __init__(self, where: str, what: str, source: str | None = None) -> None:
        self.where, self.what, self.source = where, what, source
        super().__init__(f"{source + ': ' if source else ''}{where}: {what}")


@dataclass(frozen=True)
class PickPlace:
    """One step: pick the cable at ``pick``, put that grasp down at ``place`` (pixels ``(x, y)``);
    ``mode`` overrides the demo's mapping mode for this step. ``trace``, when recorded, is the
    cable of interest as it lay just before this step, traced from the endpoint the step is
    measured from (pixels, in order): what the step's points are parameterised on when a demo of
    several steps is rolled out with a fresh look before every step (the cable has moved since the
    demo image)."""

    pick: tuple[float, float]
    place: tuple[float, float]
    mode: str | None = None
    trace: tuple[tuple[float, float], ...] | None = None


@dataclass(frozen=True)
class Demonstration:
    """A single demonstration (see the module docstring for the file).

    Attributes:
        image_size: ``(width, height)`` of the demo image, pixels.
        start: the start endpoint of the cable of interest, pixel ``(x, y)``.
        steps: the pick-and-place steps, in order (at least one).
        mode: the mapping mode of every step without its own.
        endpoint: ``"start"`` or ``"end"``: arc length in absolute pixels from that endpoint;
            ``None``: as a fraction of the trace's length.
        image: the demo image's path (relative to the demo file), if recorded.
        version: file format version.

    Raises:
        DemoError: on an unknown mode or endpoint, a non-finite or off-image pixel, no steps.
    """

    image_size: tuple[int, int]
    start: tuple[float, float]
    steps: tuple[PickPlace, ...]
    mode: str = "auto"
    endpoint: str | None = None
    image: str | None = None
    version: int = VERSION

    def __post_init__(self) -> None:
        if self.version != VERSION:
            raise DemoError(
                "$.version", f"version {self.version!r} is not supported (this reader: {VERSION})"
            )
        w, h = self.image_size
        if not (_is_int(w) and _is_int(h) and w > 0 and h > 0):
            raise DemoError("$.image", f"width and height must be positive integers, got {w!r} x {h!r}")
        if self.mode not in MODES:
            raise DemoError("$.mode", f"unknown mode {self.mode!r}; one of {', '.join(MODES)}")
        if self.endpoint is not None and self.endpoint not in ENDPOINTS:
            raise DemoError("$.endpoint", f"unknown endpoint {self.endpoint!r}; one of start, end or null")
        if not self.steps:
            raise DemoError("$.steps", "a demonstration needs at least one step")
        _check_pixel(self.start, "$.start", self.image_size)
        for i, step in enumerate(self.steps):
            _check_pixel(step.pick, f"$.steps[{i}].pick", self.image_size)
            _check_pixel(step.place, f"$.steps[{i}].place", self.image_size)
            if step.trace is not None:
                if len(step.trace) < 2:
                    raise DemoError(f"$.steps[{i}].trace", "a trace needs at least 2 points")
                for k, q in enumerate(step.trace):
                    _check_pixel(q, f"$.steps[{i}].trace[{k}]", self.image_size)
            if step.mode is not None and step.mode not in MODES:
                raise DemoError(
                    f"$.steps[{i}].mode", f"unknown mode {step.mode!r}; one of {', '.join(MODES)}"
                )

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of the file."""
        image: dict[str, Any] = {"width": self.image_size[0], "height": self.image_size[1]}
        if self.image is not None:
            image = {"path": self.image, **image}
        steps = []
        for s in self.steps:
            row: dict[str, Any] = {"pick": list(s.pick), "place": list(s.place)}
            if s.mode is not None:
                row["mode"] = s.mode
            if s.trace is not None:
                row["trace"] = [[round(x, 2), round(y, 2)] for x, y in s.trace]
            steps.append(row)
        return {
            "version": self.version,
            "image": image,
            "start": list(self.start),
            "mode": self.mode,
            "endpoint": self.endpoint,
            "steps": steps,
        }

    @classmethod
    def from_dict(cls, obj: Any, source: str | None = None) -> Demonstration:
        """Parse the JSON object of a file, strictly (see :func:`load_demo`)."""
        try:
            o = _object(
                obj, "$", required={"version", "image", "start", "steps"}, optional={"mode", "endpoint"}
            )
            img = _object(o["image"], "$.image", required={"width", "height"}, optional={"path"})
            path = img.get("path")
            if path is not None and not isinstance(path, str):
                raise DemoError("$.image.path", f"must be a string, got {type(path).__name__}")
            if not isinstance(o["steps"], list):
                raise DemoError("$.steps", f"must be a list of steps, got {type(o['steps']).__name__}")
            steps = []
            for i, row in enumerate(o["steps"]):
                r = _object(row, f"$.steps[{i}]", required={"pick", "place"}, optional={"mode", "trace"})
                trace = r.get("trace")
                if trace is not None:
                    if not isinstance(trace, list):
                        raise DemoError(
                            f"$.steps[{i}].trace", f"must be a list of pixels, got {type(trace).__name__}"
                        )
                    trace = tuple(_pixel(q, f"$.steps[{i}].trace[{k}]") for k, q in enumerate(trace))
                steps.append(
                    PickPlace(
                        _pixel(r["pick"], f"$.steps[{i}].pick"),
                        _pixel(r["place"], f"$.steps[{i}].place"),
                        _string_or_none(r.get("mode"), f"$.steps[{i}].mode"),
                        trace,
                    )
                )
            return cls(
                image_size=(img["width"], img["height"]),
                start=_pixel(o["start"], "$.start"),
                steps=tuple(steps),
                mode=_string_or_none(o.get("mode", "auto"), "$.mode") or "auto",
                endpoint=_string_or_none(o.get("endpoint"), "$.endpoint"),
                image=path,
                version=o["version"],
            )
        except DemoError as exc:
            if source is None:
                raise
            raise DemoError(exc.where, exc.what, source) from None

    def to_json(self) -> str:
        """The file's text (one pixel ``[x, y]`` per line)."""
        text = json.dumps(self.to_dict(), indent=2)
        return re.sub(r"\[\s+(-?[0-9.eE+-]+),\s+(-?[0-9.eE+-]+)\s+\]", r"[\1, \2]", text) + "\n"


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _object(obj: Any, where: str, required: set[str], optional: set[str]) -> Mapping[str, Any]:
    if not isinstance(obj, dict):
        raise DemoError(where, f"must be an object, got {type(obj).__name__}")
    for key in sorted(required):
        if key not in obj:
            raise DemoError(f"{where}.{key}", "missing")
    unknown = sorted(set(obj) - required - optional)
    if unknown:
        raise DemoError(
            f"{where}.{unknown[0]}", f"unknown field (known: {', '.join(sorted(required | optional))})"
        )
    return obj


def _string_or_none(v: Any, where: str) -> str | None:
    if v is not None and not isinstance(v, str):
        raise DemoError(where, f"must be a string or null, got {type(v).__name__}")
    return v


def _pixel(v: Any, where: str) -> tuple[float, float]:
    if not isinstance(v, list) or len(v) != 2:
        raise DemoError(where, f"must be a pixel [x, y], got {json.dumps(v, default=str)}")
    for k, c in enumerate(v):
        if isinstance(c, bool) or not isinstance(c, (int, float)):
            raise DemoError(f"{where}[{k}]", f"must be a number, got {json.dumps(c)}")
    return (float(v[0]), float(v[1]))


def _check_pixel(p: Sequence[float], where: str, size: tuple[int, int]) -> None:
    for k, c in enumerate(p):
        if not math.isfinite(c):
            raise DemoError(f"{where}[{k}]", f"must be a finite number, got {c}")
    x, y = p
    if not (0 <= x < size[0] and 0 <= y < size[1]):
        raise DemoError(where, f"pixel ({x:g}, {y:g}) is off the {size[0]} x {size[1]} image")


def load_demo(path: str | Path) -> Demonstration:
    """Read and validate a demo file.

    Raises:
        DemoError: the file cannot be read, is not JSON (with line and column), or is not a valid
            demonstration (with the JSON path of the first bad field).
    """
    source = str(path)
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise DemoError("$", f"cannot read the file: {exc}", source) from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DemoError("$", f"not JSON: {exc.msg} at line {exc.lineno} column {exc.colno}", source) from None
    return Demonstration.from_dict(obj, source)


def save_demo(demo: Demonstration, path: str | Path) -> None:
    """Write ``demo`` as a demo file (what :func:`load_demo` reads back)."""
    Path(path).write_text(demo.to_json())


@dataclass(frozen=True)
class MappedStep:
    """One demo step on the new configuration.

    Attributes:
        pick, place: the new pixels.
        mode: the mode used (``auto`` resolved).
        place_scale: the factor the place's offset was scaled by.
        demo_pick, demo_place: the two points' parameters on the demo's trace.
    """

    pick: tuple[float, float]
    place: tuple[float, float]
    mode: str
    place_scale: float
    demo_pick: PointParams
    demo_place: PointParams


@dataclass(frozen=True)
class DemoMapping:
    """A whole demo mapped onto a new trace.

    Attributes:
        steps: the mapped steps, in order.
        auto_mode: what ``auto`` resolves to for this pair of traces, and ``auto_reason`` why.
        mirrored: the normal offsets were negated (the first crossings have opposite handedness).
        mirror_reason: why (or why not).
        length_scale: ``L_new / L_demo`` (for the record; each step says the scale it used).
    """

    steps: tuple[MappedStep, ...]
    auto_mode: str
    auto_reason: str
    mirrored: bool
    mirror_reason: str
    length_scale: float


def choose_mode(demo_ctx: TraceContext, new_ctx: TraceContext) -> tuple[str, str]:
    """What ``auto`` means for this pair of traces: ``crossing_fraction`` when their crossing
    structure is the same (visit sequence paired alike, same over/under labels), else
    ``arc_length``; and the reason, in words."""
    (w_demo, o_demo), (w_new, o_new) = demo_ctx.signature, new_ctx.signature
    if not w_demo:
        return "arc_length", "the demo's trace has no self-crossing to be relative to"
    if len(w_demo) != len(w_new):
        return "arc_length", f"the demo's trace has {len(w_demo)} crossing visits, the new one {len(w_new)}"
    if w_demo != w_new:
        return "arc_length", "the crossings pair up differently along the two traces"
    if None in o_demo or None in o_new:
        return "arc_length", "over/under is not known on both traces, so the crossings cannot be matched"
    if o_demo != o_new:
        first = next(i for i, (a, b) in enumerate(zip(o_demo, o_new, strict=True)) if a != b)
        return "arc_length", f"over/under differs from crossing visit {first} on"
    return (
        "crossing_fraction",
        f"both traces have the same {len(w_demo)} crossing visits in the same over/under order",
    )


def _form(mode: str, endpoint: str | None) -> Form:
    if mode == "arc_length":
        return {"start": "arc", "end": "arc_from_end", None: "arc_fraction"}[endpoint]  # type: ignore[return-value]
    return mode  # type: ignore[return-value]


def map_demo(
    demo: Demonstration,
    demo_ctx: TraceContext,
    new_ctx: TraceContext,
    new_image_size: tuple[int, int] | None = None,
) -> DemoMapping:
    """Every step of ``demo`` (parameterised on ``demo_ctx``, the trace from ``demo.start``) on the
    trace ``new_ctx`` of a new configuration (see the module docstring for the rules).

    Raises:
        DemoError: the demo trace does not start at ``demo.start``; a step's mode needs a crossing or
            a knot the new trace lacks; a mapped point falls off ``new_image_size`` (when given).
    """
    start = np.asarray(demo.start)
    if np.hypot(*(demo_ctx.trace[-1] - start)) < np.hypot(*(demo_ctx.trace[0] - start)):
        raise DemoError(
            "$.start", "the demo's trace ends nearer the start pixel than it begins: trace from it"
        )
    auto_mode, auto_reason = choose_mode(demo_ctx, new_ctx)
    hd, hn = demo_ctx.handedness, new_ctx.handedness
    if hd == 0 or hn == 0:
        flip, mirror_reason = False, "no first crossing on one of the traces: handedness unknown, not flipped"
    elif hd != hn:
        flip, mirror_reason = True, "the first crossings have opposite handedness: normal offsets negated"
    else:
        flip, mirror_reason = False, "the first crossings have the same handedness"
    steps = []
    for i, step in enumerate(demo.steps):
        mode = step.mode or demo.mode
        if mode == "auto":
            mode = auto_mode
        form = _form(mode, demo.endpoint)
        pp, qp = parameterise(step.pick, demo_ctx), parameterise(step.place, demo_ctx)
        knot = qp.knot.index if qp.knot is not None else 0
        ref_demo, ref_new = reference_length(demo_ctx, form, knot), reference_length(new_ctx, form, knot)
        place_scale = 1.0 if ref_demo is None or ref_new is None else ref_new / ref_demo
        pixels = []
        for name, params, k in (("pick", pp, 1.0), ("place", qp, place_scale)):
            where = f"$.steps[{i}].{name}"
            try:
                xy = to_pixel(params, new_ctx, form, offset_scale=k, flip_normal=flip)
            except ValueError as exc:
                raise DemoError(where, f"cannot map by {mode}: {exc}") from None
            if new_image_size is not None and not (
                0 <= xy[0] < new_image_size[0] and 0 <= xy[1] < new_image_size[1]
            ):
                w, h = new_image_size
                raise DemoError(
                    where, f"maps by {mode} to ({xy[0]:.1f}, {xy[1]:.1f}), off the {w} x {h} image"
                )
            pixels.append((float(xy[0]), float(xy[1])))
        steps.append(MappedStep(pixels[0], pixels[1], mode, place_scale, pp, qp))
    return DemoMapping(
        tuple(steps), auto_mode, auto_reason, flip, mirror_reason, new_ctx.length / demo_ctx.length
    )
