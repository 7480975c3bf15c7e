"""Learning from one demonstration (issue 12): the parameterisation of pixels against synthetic traces,
mapping a demo onto moved, mirrored, stretched and re-led configurations, and the demo file's errors.

The traces are parametric curves with loops (a prolate cycloid) and an open trefoil with a lead and a
tail; their crossings come from the project's crossing finder and are labelled through
``correct_crossings``, their knots from ``analyze_knots``, as on a real trace.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from ltodo.policy.demo import (
    DemoError,
    Demonstration,
    PickPlace,
    choose_mode,
    load_demo,
    map_demo,
    save_demo,
)
from ltodo.policy.demo_params import (
    FORMS,
    TraceContext,
    parameterise,
    to_pixel,
    trace_context,
)
from ltodo.topology.correction import correct_crossings
from ltodo.topology.knots import analyze_knots
from ltodo.topology.trace_crossings import crossings_from_trace

W, H = 1032, 772


def cycloid(loops: int = 2, n: int = 1400, phase: float = 0.0, lead: float = 0.0) -> np.ndarray:
    """A prolate cycloid with ``loops`` loops (one self-crossing each), left to right; ``lead``
    prepends a straight piece of that length before its start (a longer cable at the start end)."""
    th = np.linspace(-math.pi, (2 * loops - 1) * math.pi, n)
    th[1:-1] += phase * (th[1] - th[0])  # the same curve, sampled at other points
    r, d = 30.0, 55.0
    pts = np.stack([300 + r * th - d * np.sin(th), 300 - d * np.cos(th)], axis=1)
    if lead > 0:
        xs = np.arange(lead, 0, -2.0)[:, None] * np.array([-1.0, 0.0])  # the start heads along +x
        pts = np.concatenate([pts[0] + xs, pts])
    return pts


def trefoil(lead: float = 60.0, tail: float = 60.0, n: int = 900) -> np.ndarray:
    """An open trefoil (an overhand knot's drawing) with straight lead and tail (short enough not to
    cross each other)."""
    t = np.linspace(0.25, 2 * math.pi - 0.25, n)
    c = np.stack([500 + 60 * (np.sin(t) + 2 * np.sin(2 * t)), 400 + 60 * (np.cos(t) - 2 * np.cos(2 * t))], 1)
    d0 = (c[0] - c[1]) / np.linalg.norm(c[0] - c[1])
    d1 = (c[-1] - c[-2]) / np.linalg.norm(c[-1] - c[-2])
    a = c[0] + d0 * np.arange(lead, 0, -2.0)[:, None]
    b = c[-1] + d1 * np.arange(2.0, tail + 1e-9, 2.0)[:, None]
    return np.concatenate([a, c, b])


def labelled(trace: np.ndarray, first_over: bool = True):
    """The trace's self-crossings, the first visit of each crossing labelled over (or under)."""
    visits = crossings_from_trace(trace)
    seen: set[int] = set()
    p = []
    for v in visits:
        first = v.id not in seen
        seen.add(v.id)
        p.append(0.9 if first == first_over else 0.1)
    return correct_crossings(visits, p)


def context(trace: np.ndarray, first_over: bool = True) -> TraceContext:
    return trace_context(trace, labelled(trace, first_over))


def knot_context(trace: np.ndarray) -> TraceContext:
    """The trefoil's context with its knot found by the project's analysis (its three crossings
    alternating from under, as an overhand knot)."""
    visits = crossings_from_trace(trace)
    assert [v.id for v in visits] == [0, 1, 2, 0, 1, 2]
    crossings = correct_crossings(visits, [0.1, 0.9] * 3)
    knots = analyze_knots(crossings).knots
    assert len(knots) == 1 and knots[0].knot_type == "3_1"
    return trace_context(trace, crossings, knots)


def at(ctx: TraceContext, s: float, along: float = 0.0, across: float = 0.0) -> tuple[float, float]:
    """The pixel at arc length ``s`` moved by ``(along, across)`` in the trace frame there."""
    t, n = ctx.frame_at(s)
    p = ctx.point_at(s) + along * t + across * n
    return (float(p[0]), float(p[1]))


def rigid(theta_deg: float, shift: tuple[float, float], centre=(500.0, 400.0)):
    c, s = math.cos(math.radians(theta_deg)), math.sin(math.radians(theta_deg))
    rot = np.array([[c, -s], [s, c]])
    return lambda p: (np.asarray(p, dtype=float) - centre) @ rot.T + centre + np.asarray(shift)


def mirror(p):
    q = np.array(p, dtype=float)
    q[..., 0] = (W - 1) - q[..., 0]
    return q


def scaled(k: float, centre=(450.0, 300.0)):
    return lambda p: (np.asarray(p, dtype=float) - centre) * k + centre


def cycloid_demo(ctx: TraceContext, mode: str = "auto", endpoint: str | None = None) -> Demonstration:
    """Three steps on the two-loop cycloid: on its first loop's apex, on the stretch between the loops,
    and on its second loop; places off the cable on both sides."""
    a = [c.arc for c in ctx.crossings]
    assert len(a) == 4
    steps = (
        PickPlace(at(ctx, 0.5 * (a[0] + a[1]), across=1.0), at(ctx, 0.4 * a[0] + 0.6 * a[1], 3.0, 28.0)),
        PickPlace(at(ctx, 0.5 * (a[1] + a[2]), across=-0.5), at(ctx, 0.5 * (a[1] + a[2]), -5.0, -30.0)),
        PickPlace(at(ctx, a[2] + 0.3 * (a[3] - a[2])), at(ctx, a[2] + 0.7 * (a[3] - a[2]), 0.0, 20.0)),
    )
    return Demonstration((W, H), tuple(map(float, ctx.trace[0])), steps, mode, endpoint)


def errors(mapping, demo: Demonstration, transform) -> np.ndarray:
    """Pixel distance of each mapped point from the transformed demo point, picks then places."""
    got = np.array([[s.pick for s in mapping.steps], [s.place for s in mapping.steps]])
    want = np.array([[transform(s.pick) for s in demo.steps], [transform(s.place) for s in demo.steps]])
    return np.hypot(*(got - want).transpose(2, 0, 1))


# --- the parameterisation ------------------------------------------------------------------------


def test_the_nearest_point_is_the_nearest_on_the_polyline_not_just_a_vertex():
    trace = cycloid(n=300)  # coarse: about 5 px between vertices
    ctx = TraceContext(trace)
    fine = np.concatenate(
        [np.linspace(a, b, 50, endpoint=False) for a, b in zip(trace[:-1], trace[1:], strict=True)]
    )
    rng = np.random.default_rng(0)
    for p in trace[rng.integers(0, len(trace), 40)] + rng.uniform(-25, 25, (40, 2)):
        d = np.hypot(*(ctx.point_at(parameterise(p, ctx).arc) - p))
        assert d <= np.hypot(*(fine - p).T).min() + 1e-6


def test_crossing_fraction_and_knot_position_say_where_the_point_is():
    ctx = context(cycloid())
    a = [c.arc for c in ctx.crossings]
    apex = parameterise(at(ctx, 0.5 * (a[0] + a[1])), ctx)
    assert (apex.crossing_before, apex.n_crossing_visits) == (0, 4)
    assert apex.crossing_fraction == pytest.approx(0.5, abs=1e-3)
    assert parameterise(at(ctx, 0.5 * a[0]), ctx).crossing_before == -1  # before the first visit
    assert parameterise(at(ctx, ctx.length - 1.0), ctx).crossing_before == 3
    assert parameterise(at(ctx, 0.5 * a[0], across=12.0), ctx).offset == pytest.approx((0.0, 12.0), abs=0.05)

    kctx = knot_context(trefoil())
    span = kctx.knots[0]
    before = parameterise(at(kctx, span.start - 40.0), kctx).knot
    inside = parameterise(at(kctx, span.start + 0.25 * (span.end - span.start)), kctx).knot
    after = parameterise(at(kctx, span.end + 30.0), kctx).knot
    assert (before.where, inside.where, after.where) == ("before", "inside", "after")
    assert before.value == pytest.approx(40.0, abs=0.01)
    assert inside.value == pytest.approx(0.25, abs=1e-4)
    assert after.value == pytest.approx(30.0, abs=0.01)


@pytest.mark.parametrize("form", FORMS)
def test_a_pixel_round_trips_through_every_form(form):
    ctx = knot_context(trefoil()) if form == "knot" else context(cycloid())
    rng = np.random.default_rng(1)
    s = rng.uniform(0, ctx.length, 60)
    pixels = [at(ctx, si, *rng.uniform(-30, 30, 2)) for si in s]
    worst = max(np.hypot(*(to_pixel(parameterise(p, ctx), ctx, form) - p)) for p in pixels)
    assert worst < 0.5


def test_a_trace_without_the_crossing_or_knot_a_form_names_is_refused():
    p = parameterise(at(context(cycloid()), 0.9 * context(cycloid()).length), context(cycloid()))
    with pytest.raises(ValueError, match="only 2 visits"):
        to_pixel(p, context(cycloid(loops=1)), "crossing_fraction")
    with pytest.raises(ValueError, match="without knots"):
        to_pixel(p, context(cycloid()), "knot")


# --- mapping a demo ----------------------------------------------------------------------------


def test_a_demo_maps_onto_a_moved_configuration():
    demo_ctx = context(cycloid())
    demo = cycloid_demo(demo_ctx)
    move = rigid(30.0, (40.0, -30.0))
    new_ctx = context(move(cycloid(n=1000, phase=0.4)))  # sampled elsewhere along the curve too
    for mode in ("auto", "arc_length", "crossing_fraction"):
        mapping = map_demo(
            Demonstration(demo.image_size, demo.start, demo.steps, mode), demo_ctx, new_ctx, (W, H)
        )
        assert not mapping.mirrored
        assert errors(mapping, demo, move).max() < 2.0, mode
    assert mapping.auto_mode == "crossing_fraction"


def test_a_moved_configuration_traced_with_jitter():
    """0.5 px jitter on a trace at the tracer's 4 px step: the arc length grows by about 2 %, the
    crossings move with the noise and a 30 px place turns with the tangent's noise, so the bound on
    the places is looser (measured: picks up to 1.3 px, places up to 3.3 px over these seeds)."""
    demo_ctx = context(cycloid())
    demo = cycloid_demo(demo_ctx)
    move = rigid(30.0, (40.0, -30.0))
    for seed in range(4):
        noisy = move(cycloid(n=190, phase=0.4)) + np.random.default_rng(seed).normal(0.0, 0.5, (190, 2))
        mapping = map_demo(demo, demo_ctx, context(noisy))
        assert mapping.auto_mode == "crossing_fraction"
        err = errors(mapping, demo, move)
        assert err[0].max() < 2.0 and err[1].max() < 4.0, (seed, err)


def test_a_demo_maps_onto_a_mirrored_configuration():
    demo_ctx = context(cycloid())
    demo = cycloid_demo(demo_ctx)
    new_ctx = context(mirror(cycloid()))
    assert demo_ctx.handedness == -new_ctx.handedness != 0
    mapping = map_demo(demo, demo_ctx, new_ctx, (W, H))
    assert mapping.mirrored and "opposite handedness" in mapping.mirror_reason
    assert mapping.auto_mode == "crossing_fraction"  # a mirror keeps every visit's over/under
    assert errors(mapping, demo, mirror).max() < 2.0
    # the flip is what makes it right: without it every place lands on the wrong side of the cable
    unflipped = [to_pixel(s.demo_place, new_ctx, "crossing_fraction") for s in mapping.steps]
    wrong = [np.hypot(*(u - mirror(s.place))) for u, s in zip(unflipped, demo.steps, strict=True)]
    assert min(wrong) > 30.0


def test_a_moved_and_mirrored_configuration():
    demo_ctx = context(cycloid())
    demo = cycloid_demo(demo_ctx)
    both = rigid(-20.0, (10.0, 60.0))
    mapping = map_demo(demo, demo_ctx, context(both(mirror(cycloid(n=1100)))), (W, H))
    assert mapping.mirrored
    assert errors(mapping, demo, lambda p: both(mirror(p))).max() < 2.0


@pytest.mark.parametrize("mode", ["arc_length", "crossing_fraction"])
def test_a_stretched_trace_maps_by_fraction(mode):
    demo_ctx = context(cycloid())
    demo = cycloid_demo(demo_ctx, mode)
    grow = scaled(1.3)
    new_ctx = context(grow(cycloid()))
    mapping = map_demo(demo, demo_ctx, new_ctx, (W, H))
    assert mapping.length_scale == pytest.approx(1.3, rel=1e-3)
    assert all(s.place_scale == pytest.approx(1.3, rel=1e-3) for s in mapping.steps)
    # places scale with the cable; picks keep their (about 1 px) offset, so they are off by < 0.5 px
    assert errors(mapping, demo, grow).max() < 2.0


def test_a_longer_lead_maps_by_crossing_fraction_or_from_the_far_end_not_by_length_fraction():
    demo_ctx = context(cycloid())
    demo = cycloid_demo(demo_ctx)
    new_ctx = context(cycloid(lead=150.0))  # the same loops, 150 px more cable before them
    same = lambda p: np.asarray(p, dtype=float)  # noqa: E731
    by_crossing = map_demo(demo, demo_ctx, new_ctx)
    assert by_crossing.steps[0].mode == "crossing_fraction"
    assert errors(by_crossing, demo, same).max() < 2.0
    from_end = map_demo(Demonstration((W, H), demo.start, demo.steps, "arc_length", "end"), demo_ctx, new_ctx)
    assert errors(from_end, demo, same).max() < 2.0
    by_fraction = map_demo(Demonstration((W, H), demo.start, demo.steps, "arc_length"), demo_ctx, new_ctx)
    assert errors(by_fraction, demo, same)[0].min() > 20.0  # every pick slides along the cable


def test_the_knot_mode_follows_the_knot():
    demo_ctx = knot_context(trefoil())
    span = demo_ctx.knots[0]
    w = span.end - span.start
    steps = (
        PickPlace(at(demo_ctx, span.start - 45.0), at(demo_ctx, span.start - 25.0, 0.0, 25.0)),
        PickPlace(at(demo_ctx, span.start + 0.4 * w), at(demo_ctx, span.start + 0.45 * w, 0.0, -15.0)),
        PickPlace(at(demo_ctx, span.end + 30.0, across=1.0), at(demo_ctx, span.end + 15.0, 0.0, 30.0)),
    )
    demo = Demonstration((W, H), tuple(map(float, demo_ctx.trace[0])), steps, "knot")
    move = rigid(15.0, (-30.0, 20.0))
    new_ctx = knot_context(move(trefoil(lead=150.0, tail=40.0, n=800)))
    mapping = map_demo(demo, demo_ctx, new_ctx, (W, H))
    assert errors(mapping, demo, move).max() < 2.0
    # by length fraction the 90 px of lead added and 20 px of tail cut move every point along
    by_fraction = map_demo(Demonstration((W, H), demo.start, steps, "arc_length"), demo_ctx, new_ctx)
    assert errors(by_fraction, demo, move)[0].min() > 20.0


def test_auto_chooses_crossing_fraction_only_when_the_crossings_match():
    demo_ctx = context(cycloid())
    mode, why = choose_mode(demo_ctx, context(rigid(50.0, (0.0, 0.0))(cycloid())))
    assert mode == "crossing_fraction" and "same 4 crossing visits" in why
    mode, why = choose_mode(demo_ctx, context(cycloid(loops=1)))
    assert mode == "arc_length" and "4 crossing visits, the new one 2" in why
    mode, why = choose_mode(demo_ctx, context(cycloid(), first_over=False))
    assert mode == "arc_length" and "over/under differs from crossing visit 0" in why
    mode, why = choose_mode(demo_ctx, trace_context(cycloid(), crossings_from_trace(cycloid())))
    assert mode == "arc_length" and "not known" in why
    mode, why = choose_mode(TraceContext(cycloid()), demo_ctx)
    assert mode == "arc_length" and "no self-crossing" in why
    mapping = map_demo(cycloid_demo(demo_ctx), demo_ctx, context(cycloid(), first_over=False))
    assert {s.mode for s in mapping.steps} == {"arc_length"}


def test_a_step_can_choose_its_own_mode():
    demo_ctx = context(cycloid())
    demo = cycloid_demo(demo_ctx, "crossing_fraction")
    steps = (PickPlace(demo.steps[0].pick, demo.steps[0].place, "arc_length"), *demo.steps[1:])
    mapping = map_demo(Demonstration((W, H), demo.start, steps, "crossing_fraction"), demo_ctx, demo_ctx)
    assert [s.mode for s in mapping.steps] == ["arc_length", "crossing_fraction", "crossing_fraction"]


def test_a_step_that_cannot_be_mapped_says_which_and_why():
    demo_ctx = context(cycloid())
    demo = cycloid_demo(demo_ctx, "crossing_fraction")
    with pytest.raises(DemoError, match=r"\$\.steps\[2\]\.pick: cannot map by crossing_fraction"):
        map_demo(demo, demo_ctx, context(cycloid(loops=1)))
    with pytest.raises(DemoError, match=r"\$\.steps\[0\]\.pick: cannot map by knot"):
        map_demo(cycloid_demo(demo_ctx, "knot"), demo_ctx, demo_ctx)
    far = rigid(0.0, (900.0, 0.0))
    with pytest.raises(DemoError, match=r"\$\.steps\[0\]\.pick: maps by crossing_fraction to .* off the"):
        map_demo(demo, demo_ctx, context(far(cycloid())), (W, H))
    with pytest.raises(DemoError, match=r"\$\.start: the demo's trace ends nearer"):
        map_demo(demo, context(cycloid()[::-1]), demo_ctx)


# --- the file --------------------------------------------------------------------------------------

GOOD = {
    "version": 1,
    "image": {"path": "demo.png", "width": W, "height": H},
    "start": [300.0, 355.0],
    "mode": "auto",
    "endpoint": None,
    "steps": [
        {"pick": [500, 300], "place": [520, 340], "mode": "arc_length"},
        {"pick": [610, 280], "place": [600, 250]},
    ],
}


def test_a_demo_file_round_trips(tmp_path: Path):
    demo = Demonstration.from_dict(GOOD)
    assert demo.steps[0].mode == "arc_length" and demo.steps[1].mode is None and demo.image == "demo.png"
    save_demo(demo, tmp_path / "d.json")
    assert load_demo(tmp_path / "d.json") == demo
    assert json.loads((tmp_path / "d.json").read_text()) == json.loads(json.dumps(GOOD))
    minimal = {k: GOOD[k] for k in ("version", "start", "steps")} | {"image": {"width": W, "height": H}}
    assert Demonstration.from_dict(minimal).mode == "auto"


def _with(path: str, value=None, delete: bool = False) -> dict:
    obj = json.loads(json.dumps(GOOD))
    keys = [int(k) if k.isdigit() else k for k in path.split(".")]
    node = obj
    for k in keys[:-1]:
        node = node[k]
    if delete:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return obj


@pytest.mark.parametrize(
    "obj, where, what",
    [
        (_with("steps", delete=True), "$.steps", "missing"),
        (_with("image.width", delete=True), "$.image.width", "missing"),
        (_with("steps.1.place", delete=True), "$.steps[1].place", "missing"),
        (_with("steps.0.pick.1", math.nan), "$.steps[0].pick[1]", "finite"),
        (_with("start.0", math.inf), "$.start[0]", "finite"),
        (_with("steps.1.place", [600, 772]), "$.steps[1].place", "off the 1032 x 772 image"),
        (_with("steps.0.pick", [-0.5, 10]), "$.steps[0].pick", "off the"),
        (_with("start", [2000, 10]), "$.start", "off the"),
        (_with("steps", []), "$.steps", "at least one step"),
        (_with("steps", {"pick": [1, 2]}), "$.steps", "list of steps"),
        (_with("steps.0.pick", [1, 2, 3]), "$.steps[0].pick", "pixel [x, y]"),
        (_with("steps.0.pick.0", "12"), "$.steps[0].pick[0]", "number"),
        (_with("steps.0.pick.0", True), "$.steps[0].pick[0]", "number"),
        (_with("steps.0.plcae", [1, 2]), "$.steps[0].plcae", "unknown field"),
        (_with("mode", "crossing"), "$.mode", "unknown mode"),
        (_with("steps.1.mode", "knots"), "$.steps[1].mode", "unknown mode"),
        (_with("endpoint", "middle"), "$.endpoint", "unknown endpoint"),
        (_with("version", 2), "$.version", "not supported"),
        (_with("image.width", 1032.5), "$.image", "positive integers"),
        (_with("image.path", 3), "$.image.path", "string"),
        ([GOOD], "$", "must be an object"),
    ],
)
def test_every_bad_field_is_one_clear_error_at_its_json_path(obj, where, what, tmp_path: Path):
    with pytest.raises(DemoError) as err:
        Demonstration.from_dict(obj)
    assert (err.value.where, what in err.value.what) == (where, True), str(err.value)
    # and from a file, naming the file first (json writes NaN and Infinity, which Python reads back)
    (tmp_path / "bad.json").write_text(json.dumps(obj))
    with pytest.raises(DemoError, match=rf"^{tmp_path / 'bad.json'}: {re.escape(where)}: "):
        load_demo(tmp_path / "bad.json")


def test_a_file_that_does_not_parse_or_cannot_be_read(tmp_path: Path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"version": 1,\n "steps": [}')
    with pytest.raises(DemoError, match=r"bad\.json: \$: not JSON: .* at line 2 column 12"):
        load_demo(bad)
    with pytest.raises(DemoError, match=r"cannot read the file"):
        load_demo(tmp_path / "absent.json")


def test_the_constructor_checks_as_the_file_does():
    with pytest.raises(DemoError, match=r"\$\.steps\[0\]\.place: pixel \(1100, 5\) is off"):
        Demonstration((W, H), (10.0, 10.0), (PickPlace((5.0, 5.0), (1100.0, 5.0)),))
