"""The "knot-detection miss" of untangling-feasibility.md, pinned on two states it was found in.

Two figure8 (seed 0) states after 20 cm cage-pinch dilations, written by
``scripts/repro_knot_miss.py`` (``figure8_seed0_dilation2``: the analysis' own grasp points, two
dilations; ``figure8_seed0_standing3``: the pinch two points outside the knot on the standing part,
three dilations); both physically clean (joint gaps <= 0.2 mm, overlaps <= 0.1 mm). In both the
tail's last capsule runs under a strand of the knot: its centre lies short of that strand in plan,
its end beyond it. The simulator's truth used to close the capsule centres above and said 4_1; the
whole axis (the centres and both ends) is the unknot, and so is what the knot detection finds from
the camera's view of the whole axis with true over/under. The miss was the truth's, not detection's:
detection with perfect input agrees with the whole axis, and its potential-knot rule (7.3.4) never
drops a knot its exact verdict sees (checked here for every drawable sequence of up to 4 crossings).
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from ltodo.topology.cable_state import analyze_traces
from ltodo.topology.cancellation import cancel
from ltodo.topology.crossing import Crossing
from ltodo.topology.diagram import close_above, crossings_from_polyline
from ltodo.topology.gauss import close_open_code, open_code_is_planar
from ltodo.topology.invariants import identify
from ltodo.topology.knots import potential_knots

FIXTURES = Path(__file__).parent / "fixtures"
STATES = ["figure8_seed0_dilation2", "figure8_seed0_standing3"]


def load(name: str) -> dict:
    return json.loads((FIXTURES / f"{name}.json").read_text())


def camera_view(state: dict, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) and depths (N,) of world points in the state's pinhole camera."""
    cam = state["camera"]
    camera_from_world = np.linalg.inv(np.asarray(cam["world_from_camera"], dtype=float))
    pc = points @ camera_from_world[:3, :3].T + camera_from_world[:3, 3]
    uv = np.column_stack(
        [cam["fx"] * pc[:, 0] / pc[:, 2] + cam["cx"], cam["fy"] * pc[:, 1] / pc[:, 2] + cam["cy"]]
    )
    return uv, pc[:, 2]


def true_over_under(depth: np.ndarray):
    """p_over from the true depths: of a crossing's two visits, the nearer one is over."""

    def p_over(visits):
        idx = np.arange(len(depth), dtype=float)
        z = [float(np.interp(v.index, idx, depth)) for v in visits]
        where: dict[int, list[int]] = {}
        for k, v in enumerate(visits):
            where.setdefault(v.id, []).append(k)
        p = [0.5] * len(visits)
        for a, b in where.values():
            p[a], p[b] = (1.0, 0.0) if z[a] < z[b] else (0.0, 1.0)
        return p

    return p_over


@pytest.mark.parametrize("name", STATES)
def test_the_capsule_centres_leave_out_the_crossing_under_the_last_capsule(name):
    state = load(name)
    axis = np.asarray(state["axis_m"], dtype=float)
    centres = axis[1:-1]
    assert state["checks"]["max_joint_gap_m"] < 0.001 and state["checks"]["max_penetration_m"] < 0.001
    assert np.allclose(np.linalg.norm(axis[1] - axis[0]), 0.01, atol=1e-4)  # half a 2 cm segment
    short, whole = close_above(centres), close_above(axis)
    assert identify(short).name == "4_1"  # what the ground truth said
    assert identify(whole).name == "0_1"
    # the cable itself: the whole axis has one crossing more, under a strand on its end segment
    # (axis[0] -> axis[1]); closing the centres above instead takes the arc over that strand
    own_short, own_whole = crossings_from_polyline(centres), crossings_from_polyline(axis)
    assert own_whole.n_crossings == own_short.n_crossings + 1
    end = [v for v in own_whole.visits if v.segment == 0]
    assert len(end) == 1 and not end[0].over
    over = next(v for v in own_whole.visits if v.crossing == end[0].crossing and v.over)
    assert over.z - end[0].z > 0.008  # the strand lies about a cable's width above the end
    closing = {v.crossing for v in short.visits if v.closure}
    assert len({v.crossing for v in whole.visits if v.closure}) == len(closing) - 1


@pytest.mark.parametrize("name", STATES)
def test_detection_with_perfect_input_agrees_with_the_whole_axis(name):
    state = load(name)
    axis = np.asarray(state["axis_m"], dtype=float)
    uv, depth = camera_view(state, axis)
    result = analyze_traces([uv], true_over_under(depth))
    assert result.analysis.verdict.knot_type == "0_1"
    assert result.analysis.knots == ()
    # and with the centres alone the camera's parallax decides: the same answer here, 4_1 there
    uv_c, depth_c = camera_view(state, axis[1:-1])
    short = analyze_traces([uv_c], true_over_under(depth_c))
    expected = {"figure8_seed0_dilation2": "0_1", "figure8_seed0_standing3": "4_1"}[name]
    assert short.analysis.verdict.knot_type == expected
    assert bool(short.analysis.knots) == (expected != "0_1")


def _open_codes(n: int):
    """Crossing-id sequences of an open cable with n crossings, ids numbered by first visit."""

    def grow(seq: list[int], opened: int):
        if len(seq) == 2 * n:
            yield tuple(seq)
            return
        if opened < n:
            yield from grow([*seq, opened], opened + 1)
        for c in range(opened):
            if seq.count(c) == 1:
                yield from grow([*seq, c], opened)

    yield from grow([], 0)


def test_every_knotted_closure_has_a_potential_knot_up_to_four_crossings():
    """7.3.4 is a necessary condition: no drawable open sequence (1-4 crossings, every over/under
    and sign choice) is knotted closed above while its cancelled sequence has no potential knot.
    (5 crossings, checked once off-line: 100360 drawable sequences without a potential knot, none
    knotted.) So the rule cannot hide a knot the exact verdict sees; ``analyze_knots`` keeps every
    candidate when its localisation would reject them all."""
    knotted_seen = 0
    for n in range(1, 5):
        for seq in _open_codes(n):
            first = {c: seq.index(c) for c in range(n)}
            for flags in itertools.product((True, False), repeat=n):
                over = tuple(flags[c] if first[c] == k else not flags[c] for k, c in enumerate(seq))
                kept = cancel([Crossing(c, o) for c, o in zip(seq, over, strict=True)]).crossings
                has_candidate = bool(potential_knots(list(kept)))  # type: ignore[arg-type]
                for signs in itertools.product((1, -1), repeat=n):
                    if not open_code_is_planar(seq, over, signs):
                        continue
                    if identify(close_open_code(seq, over, signs)[0]).knotted:
                        knotted_seen += 1
                        assert has_candidate, (seq, over, signs)
    assert knotted_seen > 0  # the search does meet knots (trefoils from 3 crossings)
