"""Cable perception: synthetic training images, cable masks, endpoints and tracers.

Pure numpy (and torch for the learned tracer); no transport, protobuf or simulator imports.
Coordinates are pixels, ``x`` right and ``y`` down, pixel centres at integer coordinates; paths are
``(N, 2)`` float arrays of ``(x, y)``.

Modules: :mod:`~ltodo.perception.synth` (procedural renderer with exact centrelines),
:mod:`~ltodo.perception.mask` (cable mask from an RGB image), :mod:`~ltodo.perception.endpoints`
(cable ends), :mod:`~ltodo.perception.analytic` (mask-based hypothesis-search tracer),
:mod:`~ltodo.perception.learned` (small heatmap network tracer), :mod:`~ltodo.perception.train`
(training of that network), :mod:`~ltodo.perception.trace` (shared result types and stopping rules).
"""

from ltodo.perception.trace import Termination, TraceResult

__all__ = ["Termination", "TraceResult"]
