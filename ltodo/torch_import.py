"""torch for the modules that need it, or one clear error saying how to get it.

Serving needs no torch: with ``runtime="onnx"`` the tracer, the endpoint detector and the crossing
classifier run their exported networks on onnxruntime (:mod:`ltodo.onnx_runtime`), and the serving
image carries no torch (and so none of the CUDA libraries PyPI's torch build brings). torch is the
``train`` extra, for what only torch does: training, exporting the networks to ONNX, and
``runtime="torch"``. Every module of those imports torch from here, and only when that path is
taken, so wherever torch is reached without it installed the error says what to do instead of a
bare ``No module named 'torch'``.
"""

from __future__ import annotations

MISSING = (
    "torch is not installed: training, `ltodo export onnx` and runtime torch need it. Install the "
    "train extra (pip install 'ltodo[train]'), or use runtime onnx, which serves the exported "
    "networks (models/*/*.onnx) without torch"
)

try:
    import torch
    from torch import nn
    from torch.nn import functional as F
except ImportError as exc:
    raise ImportError(f"{MISSING} ({exc})", name="torch") from exc

__all__ = ["F", "MISSING", "nn", "torch"]
