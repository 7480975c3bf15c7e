"""Exact knot topology of cables: diagrams from geometry, simplification, invariants, knot names.

The pipeline for one traced cable (points ``(N, 3)``, z up)::

    from ltodo.topology import close_above, identify, is_knotted
    diagram = close_above(points)      # cable closed by an arc above everything (appendix 7.3.1)
    is_knotted(diagram)                # False only for the unknot
    identify(diagram).name             # "0_1", "3_1", "3_1#4_1", ... or None

Modules: :mod:`~ltodo.topology.diagram` (crossings from polylines and crossing sequences),
:mod:`~ltodo.topology.gauss` (signed Gauss codes, planarity, DT codes),
:mod:`~ltodo.topology.simplify` (Reidemeister I/II and nugatory crossings),
:mod:`~ltodo.topology.polynomials` (Alexander, Kauffman bracket, Jones; conventions),
:mod:`~ltodo.topology.invariants` (``identify``, ``is_knotted``), :mod:`~ltodo.topology.table`
(the derived knot table), :mod:`~ltodo.topology.curves` (test curves of known type).
"""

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
from ltodo.topology.invariants import (
    KnotType,
    alexander,
    determinant,
    identify,
    is_knotted,
    jones,
    kauffman_bracket,
)
from ltodo.topology.laurent import Laurent
from ltodo.topology.simplify import simplify

__all__ = [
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
