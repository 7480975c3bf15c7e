"""The three shipped networks served by onnxruntime (torch is for training and export).

Why: the tracer runs its 65k-parameter U-Net once per step on one 32 x 32 crop, so the per-call
cost of the framework is most of a step; onnxruntime's is several times smaller than TorchScript's
on this machine, and a serving image then needs no torch (and no CUDA libraries) at all. The
``.onnx`` files sit beside the shipped weights (``models/*/*.onnx``) and are written from them by
``ltodo export onnx`` (:mod:`ltodo.onnx_export`). Each carries in its metadata what it is
(``kind``), the SHA-256 of the weights file it was exported from (``source_sha256``), and the
settings inference needs (``config``, JSON), so a file exported from other weights than the ones
in use is refused instead of silently serving old numbers.

``runtime`` names where a network runs: ``onnx`` or ``torch`` (the default of the library loaders
and the services: the benchmarks and the recorded replays were measured so). torch is the
``train`` extra of the package; nothing on the onnx path imports it (``tests/test_torch_free.py``).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Protocol, TypeVar

import numpy as np

RUNTIMES = ("onnx", "torch")


def check_runtime(runtime: str) -> str:
    """``runtime`` if it is one of :data:`RUNTIMES`, else ValueError."""
    if runtime not in RUNTIMES:
        raise ValueError(f"unknown runtime {runtime!r}; expected one of {', '.join(RUNTIMES)}")
    return runtime


def require_runtime(runtime: str) -> str:
    """:func:`check_runtime`, and for ``torch`` that torch is installed: else the ImportError of
    :mod:`ltodo.torch_import`, which names the ``train`` extra. A service checks this at its start,
    so a serving image without torch configured for runtime torch fails there and says why, not at
    its first request."""
    if check_runtime(runtime) == "torch":
        import ltodo.torch_import  # noqa: F401  (raises the ImportError that says what to do)
    return runtime


class _Module(Protocol):
    """What :func:`choose_runtime` needs of a torch network (torch is not imported here)."""

    def eval(self: _M) -> _M: ...


_M = TypeVar("_M", bound=_Module)


def choose_runtime(model: _M | None, onnx: OnnxModel | None) -> tuple[_M | None, str]:
    """(the torch ``model`` in eval mode, ``"torch"``) or (None, ``"onnx"``) for the exported
    ``onnx`` network: a network class is built from exactly one of them, so it refuses both or
    neither (ValueError) here, once for every network that can run either way."""
    if (model is None) == (onnx is None):
        raise ValueError("give the torch model or the exported network (onnx), one of them")
    return (None, "onnx") if model is None else (model.eval(), "torch")


def onnx_path(weights: str | Path) -> Path:
    """The ``.onnx`` file exported from ``weights`` (beside it, same stem)."""
    return Path(weights).with_suffix(".onnx")


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


class OnnxModel:
    """One exported network in an onnxruntime session (CPU, ``threads`` intra-op threads).

    Call it with the network's input (float32 numpy, any batch) to get its first output."""

    def __init__(self, path: str | Path, threads: int = 1) -> None:
        import onnxruntime as ort

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no exported network (run `ltodo export onnx`)")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = max(1, int(threads))
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self.path = path
        self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        self.input = self.session.get_inputs()[0].name
        self.metadata: dict[str, str] = dict(self.session.get_modelmeta().custom_metadata_map)

    @property
    def config(self) -> dict:
        """The settings saved with the network (``config`` metadata, JSON)."""
        return json.loads(self.metadata.get("config", "{}"))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.session.run(None, {self.input: np.ascontiguousarray(x, dtype=np.float32)})[0]


def load_exported(weights: str | Path, kind: str, threads: int = 1) -> OnnxModel:
    """The network exported from ``weights`` (its ``.onnx`` sibling), checked to be a ``kind``
    network exported from exactly those weights; FileNotFoundError / ValueError otherwise."""
    weights = Path(weights)
    model = OnnxModel(onnx_path(weights), threads)
    if model.metadata.get("kind") != kind:
        raise ValueError(f"{model.path}: not an exported {kind} network ({model.metadata.get('kind')!r})")
    if weights.is_file() and model.metadata.get("source_sha256") != file_sha256(weights):
        raise ValueError(
            f"{model.path} was exported from other weights than {weights.name}: run `ltodo export onnx`"
        )
    return model
