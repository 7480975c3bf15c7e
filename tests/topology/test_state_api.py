"""The public names of the cable-state modules (fails when one disappears) and their doctests."""

from __future__ import annotations

import doctest
import importlib

import pytest

import ltodo.topology

PUBLIC = {
    "CableState", "Cancellation", "Crossing", "CrossingParameters", "Grasp", "GraspParameters",
    "KnotAnalysis", "KnotVerdict", "OverUnderClassifier", "PotentialKnot", "TraceVisit",
    "analyze_crossings", "analyze_knots", "analyze_traces", "cage_pinch_points", "cancel",
    "correct_crossings", "crossings_from_trace", "crossings_from_traces", "posterior_over",
    "potential_knots",
}  # fmt: skip

MODULES = [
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
