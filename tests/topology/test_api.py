"""The public names of ``ltodo.topology`` (fails when one disappears) and the docstring examples."""

from __future__ import annotations

import doctest
import importlib

import pytest

import ltodo.topology

PUBLIC = {
    "Diagram", "GaussCode", "KnotType", "Laurent", "LinkDiagram", "Visit", "alexander", "close_above",
    "crossings_from_polyline", "crossings_from_polylines", "determinant", "diagram_from_sequence",
    "from_dt", "identify", "is_knotted", "jones", "kauffman_bracket", "simplify",
}  # fmt: skip

PUBLIC |= {  # the cable-state pipeline
    "CableState", "Cancellation", "Crossing", "CrossingParameters", "Grasp", "GraspParameters",
    "KnotAnalysis", "KnotVerdict", "OverUnderClassifier", "PotentialKnot", "TraceVisit",
    "analyze_crossings", "analyze_knots", "analyze_traces", "cage_pinch_points", "cancel",
    "correct_crossings", "crossings_from_trace", "crossings_from_traces", "posterior_over",
    "potential_knots",
}  # fmt: skip

MODULES = [
    "laurent", "gauss", "diagram", "simplify", "polynomials", "invariants", "table", "curves",
    "crossing", "trace_crossings", "correction", "cancellation", "knots", "grasps", "cable_state",
    "calibration", "classifier",
]  # fmt: skip


def test_public_api():
    assert set(ltodo.topology.__all__) >= PUBLIC
    for name in PUBLIC:
        assert getattr(ltodo.topology, name).__doc__


@pytest.mark.parametrize("module", MODULES)
def test_docstring_examples(module):
    mod = importlib.import_module(f"ltodo.topology.{module}")
    result = doctest.testmod(mod, optionflags=doctest.ELLIPSIS)
    assert result.failed == 0


def test_empty_sequence_is_the_unknot():
    d = ltodo.topology.diagram_from_sequence([])
    assert d.closed and d.n_crossings == 0
    assert ltodo.topology.identify(d).name == "0_1"
