"""``ltodo topology FILE.json|- [--json]``: knot analysis of traces, a crossing sequence or a 3-D polyline.

FILE (or ``--input FILE``; ``-``: standard input, so ``ltodo trace IMG --json | ltodo topology -``
works) holds one of

* what ``ltodo trace IMAGE --json`` prints: ``{"image": "IMAGE.png", "traces": [{"points": [[x, y],
  ...]}, ...]}`` - traced cables in pixels; crossings are found between the traces, and the
  self-crossings of the cable of interest (``--cable``, default the first trace) are classified
  over/under by the classifier (``--classifier``, default the shipped weights) on crops of the
  image (``--image`` overrides the path the JSON names);

* ``{"crossings": [{"id": int, "over": bool, "confidence": float, "xy": [x, y], "heading": [dx, dy]},
  ...]}`` - one cable's crossing visits in trace order, each id exactly twice (``confidence``
  optional, default 1; two visits with the same label are resolved by the posterior correction);
* ``{"polyline": [[x, y, z], ...]}`` - a cable in 3-D, ``z`` up: crossings by projection onto the
  table plane, over/under from ``z``.

Output (``--json``): ``knotted``, ``knot_type`` (Rolfsen name or null), ``crossings`` (the corrected
input sequence), ``cancelled`` (the visits left after Reidemeister I/II cancellation, each with its
``index`` into the input), ``knots`` (potential knots kept after the exact check: ``first``/``last``
are the input indices of the opening undercrossing and the closing overcrossing, ``start``/``end``
the knot's region, with ``confidence`` and the region's ``knot_type``) and ``candidates`` (every
potential knot, before the exact check). Exit status 0, or 2 with a message on a malformed file.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ltodo.topology.cable_state import CableState, analyze_crossings, analyze_traces
from ltodo.topology.crossing import Crossing
from ltodo.topology.diagram import crossings_from_polyline
from ltodo.topology.knots import PotentialKnot

EXIT_INPUT = 2


class InputError(ValueError):
    """The input file is not a valid crossing sequence or polyline."""


def _pair(value: object, what: str) -> tuple[float, float]:
    if (
        not isinstance(value, list)
        or len(value) != 2
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    ):
        raise InputError(f"{what} must be a list of two numbers, got {json.dumps(value)}")
    if not all(math.isfinite(v) for v in value):
        raise InputError(f"{what} has a non-finite value: {json.dumps(value)}")
    return float(value[0]), float(value[1])


def parse_crossings(items: object) -> list[Crossing]:
    """The ``"crossings"`` list as :class:`Crossing` records; raises :class:`InputError`."""
    if not isinstance(items, list):
        raise InputError(f'"crossings" must be a list, got {type(items).__name__}')
    out = []
    for k, rec in enumerate(items):
        where = f"crossings[{k}]"
        if not isinstance(rec, dict):
            raise InputError(f"{where} must be an object, got {type(rec).__name__}")
        for key in ("id", "over", "xy", "heading"):
            if key not in rec:
                raise InputError(f'{where} has no "{key}"')
        cid, over = rec["id"], rec["over"]
        if not isinstance(cid, int) or isinstance(cid, bool) or cid < 0:
            raise InputError(f"{where}.id must be a non-negative integer, got {json.dumps(cid)}")
        if not isinstance(over, bool):
            raise InputError(f"{where}.over must be true or false, got {json.dumps(over)}")
        conf = rec.get("confidence", 1.0)
        if isinstance(conf, bool) or not isinstance(conf, (int, float)) or not 0.0 <= conf <= 1.0:
            raise InputError(f"{where}.confidence must be a number in [0, 1], got {json.dumps(conf)}")
        xy = _pair(rec["xy"], f"{where}.xy")
        heading = _pair(rec["heading"], f"{where}.heading")
        norm = math.hypot(*heading)
        if norm == 0:
            raise InputError(f"{where}.heading is the zero vector")
        out.append(Crossing(cid, over, float(conf), xy, (heading[0] / norm, heading[1] / norm)))
    counts: dict[int, list[int]] = {}
    for k, c in enumerate(out):
        counts.setdefault(c.id, []).append(k)
    for cid, ks in counts.items():
        if len(ks) != 2:
            raise InputError(f"crossing id {cid} occurs {len(ks)} times (at {ks}); every id must occur twice")
    return out


def parse_polyline(items: object) -> list[Crossing]:
    """Crossings (over/under from ``z``) of the ``"polyline"`` list; raises :class:`InputError`."""
    if not isinstance(items, list) or not items:
        raise InputError('"polyline" must be a non-empty list of [x, y, z] points')
    for k, p in enumerate(items):
        if (
            not isinstance(p, list)
            or len(p) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p)
        ):
            raise InputError(f"polyline[{k}] must be a list of three numbers [x, y, z], got {json.dumps(p)}")
        if not all(math.isfinite(v) for v in p):
            raise InputError(f"polyline[{k}] has a non-finite value: {json.dumps(p)}")
    if len(items) < 2:
        raise InputError(f'"polyline" needs at least 2 points, got {len(items)}')
    try:
        d = crossings_from_polyline(np.array(items, dtype=float))
    except ValueError as exc:
        raise InputError(f"polyline: {exc}") from None
    return [Crossing(v.crossing, v.over, 1.0, v.xy, v.heading, float(v.segment)) for v in d.visits]


INPUT_KEYS = ("traces", "crossings", "polyline")


def read_input(path: Path | str) -> tuple[str, dict]:
    """FILE's JSON object and the one input key it holds; ``-`` reads standard input. Raises
    :class:`InputError` naming what is wrong."""
    name = "standard input" if str(path) == "-" else str(path)
    try:
        text = sys.stdin.read() if str(path) == "-" else Path(path).read_text()
    except OSError as exc:
        raise InputError(f"cannot read {name}: {exc.strerror or exc}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(
            f"{name} is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
        ) from None
    if not isinstance(data, dict):
        raise InputError(
            f'{name}: expected an object with "traces", "crossings" or "polyline", got {type(data).__name__}'
        )
    keys = [k for k in INPUT_KEYS if k in data]
    if len(keys) != 1:
        found = ", ".join(sorted(data)) or "nothing"
        raise InputError(
            f'{name}: expected exactly one of "traces", "crossings" or "polyline", found {found}'
        )
    return keys[0], data


def parse_traces(items: object) -> list[np.ndarray]:
    """The ``"traces"`` list of ``ltodo trace --json`` as ``(N, 2)`` pixel polylines."""
    if not isinstance(items, list) or not items:
        raise InputError('"traces" must be a non-empty list of {"points": [[x, y], ...]}')
    out = []
    for k, t in enumerate(items):
        pts = t.get("points") if isinstance(t, dict) else None
        try:
            arr = np.array(pts, dtype=float)
        except (TypeError, ValueError):
            arr = np.zeros((0,))
        if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) < 2 or not np.isfinite(arr).all():
            raise InputError(
                f"traces[{k}].points must be at least 2 finite [x, y] pixels, got {json.dumps(pts)[:80]}"
            )
        out.append(arr)
    return out


def state_from_traces(
    data: dict, image: str | None = None, classifier: str | None = None, cable: int = 0
) -> CableState:
    """The cable state of trace ``cable`` in ``ltodo trace --json`` output: crossings between the
    traces, self-crossings classified over/under on the image (``image``, else the path the
    output names) by the classifier saved at ``classifier`` (default: the shipped weights)."""
    from ltodo import image_io
    from services.topology.service import DEFAULT_CLASSIFIER, load_classifier

    traces = parse_traces(data["traces"])
    if not 0 <= cable < len(traces):
        raise InputError(f"--cable {cable}: the input has {len(traces)} trace(s)")
    path = image or data.get("image")
    if not isinstance(path, str) or not path:
        raise InputError('traces without an image: give --image (ltodo trace --json names it as "image")')
    try:
        rgb = image_io.read_rgb(path)
        p_over = load_classifier(classifier or DEFAULT_CLASSIFIER)
    except (OSError, image_io.ImageReadError) as exc:
        raise InputError(str(exc)) from None
    return analyze_traces(traces, p_over, cable=cable, image=rgb)


def _knot(k: PotentialKnot) -> dict[str, object]:
    return {
        "first": k.first,
        "last": k.last,
        "start": k.start,
        "end": k.end,
        "crossings": list(k.crossing_ids),
        "confidence": k.confidence,
        "knotted": k.knotted,
        "knot_type": k.knot_type,
    }


def report(crossings: Sequence[Crossing]) -> dict[str, object]:
    """The JSON report for a crossing sequence."""
    return report_state(analyze_crossings(crossings))


def report_state(state: CableState) -> dict[str, object]:
    """The JSON report for an analysed cable state."""
    a = state.analysis
    if a.verdict.knotted is None:
        raise InputError(f"the crossing sequence has no knot diagram: {a.verdict.reason}")
    cancelled = [
        {"index": i, **c.record()} for i, c in zip(a.cancellation.kept, a.cancellation.crossings, strict=True)
    ]
    return {
        "knotted": a.verdict.knotted,
        "knot_type": a.verdict.knot_type,
        "crossings": [c.record() for c in state.crossings],
        "cancelled": cancelled,
        "knots": [_knot(k) for k in a.knots],
        "candidates": [_knot(k) for k in a.candidates],
        **({"reason": a.verdict.reason} if a.verdict.reason else {}),
    }


def _text(out: dict[str, object]) -> str:
    kt = out["knot_type"] or "unknown"
    lines = [
        f"knotted: {out['knotted']}  type: {kt}",
        f"crossing visits: {len(out['crossings'])}, after cancellation: {len(out['cancelled'])}",  # type: ignore[arg-type]
    ]
    for k in out["knots"]:  # type: ignore[attr-defined]
        lines.append(
            f"knot: visits {k['first']}..{k['last']} (region {k['start']}..{k['end']}), "
            f"type {k['knot_type'] or 'unknown'}, confidence {k['confidence']:.3f}"
        )
    if out.get("reason"):
        lines.append(f"note: {out['reason']}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``ltodo topology``: returns the exit status (2 on a malformed input file)."""
    parser = argparse.ArgumentParser(
        prog="ltodo topology", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "file", nargs="?", default=None, help="traces, crossings or polyline JSON; - for stdin"
    )
    parser.add_argument("--input", default=None, help="the same as FILE")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--cable", type=int, default=0, help="traces only: the trace to analyse")
    parser.add_argument(
        "--image", default=None, help="traces only: the image (default: the one the JSON names)"
    )
    parser.add_argument(
        "--classifier", default=None, help="traces only: over/under weights (default: shipped)"
    )
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    if args.file is not None and args.input is not None:
        parser.error("give FILE or --input, not both")
    args.input = args.input or args.file
    if args.input is None:
        parser.error("give FILE (- for standard input)")
    try:
        key, data = read_input(args.input)
        if key == "traces":
            out = report_state(state_from_traces(data, args.image, args.classifier, args.cable))
        else:
            out = report(parse_crossings(data[key]) if key == "crossings" else parse_polyline(data[key]))
    except InputError as exc:
        print(f"ltodo topology: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except ValueError as exc:  # e.g. a sequence that cannot be drawn in the plane
        print(f"ltodo topology: error: {args.input}: {exc}", file=sys.stderr)
        return EXIT_INPUT
    print(json.dumps(out, indent=2) if args.json else _text(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
