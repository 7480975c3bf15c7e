"""Exact knot topology of cables: diagrams from geometry, simplification, invariants, knot names.

The pipeline for one traced cable (points ``(N, 3)``, z up), here a trefoil:

>>> from ltodo.topology import close_above, identify, is_knotted
>>> from ltodo.topology.curves import torus_knot
>>> points = torus_knot(2, 3)
>>> diagram = close_above(points)  # cable closed by an arc above everything (appendix 7.3.1)
>>> is_knotted(diagram)            # False only for the unknot
True
>>> identify(diagram).name         # "0_1", "3_1", "3_1#4_1", ... or None
'3_1'

Modules: :mod:`~ltodo.topology.diagram` (crossings from polylines and crossing sequences),
:mod:`~ltodo.topology.gauss` (signed Gauss codes, planarity, DT codes),
:mod:`~ltodo.topology.simplify` (Reidemeister I/II and nugatory crossings),
:mod:`~ltodo.topology.polynomials` (Alexander, Kauffman bracket, Jones; conventions),
:mod:`~ltodo.topology.invariants` (``identify``, ``is_knotted``), :mod:`~ltodo.topology.table`
(the derived knot table), :mod:`~ltodo.topology.curves` (test curves of known type).

Cable state from traces (issue 5): :mod:`~ltodo.topology.trace_crossings` (crossings of pixel traces),
:mod:`~ltodo.topology.correction` (two-visit over/under posterior), :mod:`~ltodo.topology.cancellation`
(Reidemeister I/II on the crossing sequence), :mod:`~ltodo.topology.knots` (potential knots and the
exact verdict), :mod:`~ltodo.topology.grasps` (cage and pinch points), all run by
:func:`~ltodo.topology.cable_state.analyze_traces`; :class:`~ltodo.topology.crossing.Crossing` is the
labelled visit they pass along.
"""

from ltodo.topology.cable_state import CableState, OverUnderClassifier, analyze_crossings, analyze_traces
from ltodo.topology.cancellation import Cancellation, cancel
from ltodo.topology.correction import correct_crossings, posterior_over
from ltodo.topology.crossing import Crossing
from ltodo.topology.diagram import (
    Diagram,
    LinkDiagram,
    Visit,
    close_above,
    crossings_from_polyline,
    crossings_from_polylines,
    diagram_from_sequence,
)
from ltodo.topology.gauss import GaussCode, from_dt
from ltodo.topology.grasps import Grasp, GraspParameters, cage_pinch_points
from ltodo.topology.invariants import (
    KnotType,
    alexander,
    determinant,
    identify,
    is_knotted,
    jones,
    kauffman_bracket,
)
from ltodo.topology.knots import KnotAnalysis, KnotVerdict, PotentialKnot, analyze_knots, potential_knots
from ltodo.topology.laurent import Laurent
from ltodo.topology.simplify import simplify
from ltodo.topology.trace_crossings import (
    CrossingParameters,
    TraceVisit,
    crossings_from_trace,
    crossings_from_traces,
)

__all__ = [
    "CableState",
    "Cancellation",
    "Crossing",
    "CrossingParameters",
    "Grasp",
    "GraspParameters",
    "KnotAnalysis",
    "KnotVerdict",
    "OverUnderClassifier",
    "PotentialKnot",
    "TraceVisit",
    "analyze_crossings",
    "analyze_knots",
    "analyze_traces",
    "cage_pinch_points",
    "cancel",
    "correct_crossings",
    "crossings_from_trace",
    "crossings_from_traces",
    "posterior_over",
    "potential_knots",
    "Diagram",
    "GaussCode",
    "KnotType",
    "Laurent",
    "LinkDiagram",
    "Visit",
    "alexander",
    "close_above",
    "crossings_from_polyline",
    "crossings_from_polylines",
    "determinant",
    "diagram_from_sequence",
    "from_dt",
    "identify",
    "is_knotted",
    "jones",
    "kauffman_bracket",
    "simplify",
]
