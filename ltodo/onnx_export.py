"""Export the shipped networks to ONNX (``ltodo export onnx``): tracer, endpoint detector, classifier.

Each network is exported with ``torch.onnx.export`` from the weights in ``models/`` as
inference uses it (sigmoid included where inference takes probabilities), with a dynamic batch
(and, for the endpoint detector, dynamic image size), and its metadata says what it is, which
weights file it came from (SHA-256) and the settings inference needs
(:mod:`ltodo.onnx_runtime`). Running the command again on the same weights writes the same graph.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from ltodo.onnx_runtime import file_sha256, onnx_path
from ltodo.torch_import import nn, torch

OPSET = 17
MODELS = Path(__file__).resolve().parents[1] / "models"


class _Sigmoid(nn.Module):
    """A network followed by a sigmoid: the probabilities inference reads."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.net(x))


def _write(
    net: nn.Module, example: torch.Tensor, out: Path, kind: str, source: Path, config: dict, axes: dict
) -> Path:
    import onnx

    net = net.eval().float()
    out.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad():
        torch.onnx.export(
            net,
            (example,),
            str(out),
            input_names=["input"],
            output_names=["output"],
            dynamic_axes={"input": axes, "output": {0: "batch"}},
            opset_version=OPSET,
            do_constant_folding=True,
        )
    model = onnx.load(str(out))
    meta = {
        "kind": kind,
        "source": source.name,
        "source_sha256": file_sha256(source),
        "config": json.dumps(config),
    }
    del model.metadata_props[:]
    for k, v in meta.items():
        model.metadata_props.add(key=k, value=v)
    model.producer_name = "ltodo export onnx"
    onnx.checker.check_model(model)
    onnx.save(model, str(out))
    return out


def export_tracer(weights: str | Path, out: str | Path | None = None) -> Path:
    """The learned tracer's U-Net: (B, 3, S, S) crops -> (B, S, S) heatmap probabilities."""
    from ltodo.perception.learned import LearnedTracer

    weights = Path(weights)
    t = LearnedTracer.load(weights, runtime="torch")
    s = t.cfg.crop_px
    return _write(
        _Sigmoid(t.model),
        torch.zeros(1, 3, s, s),
        Path(out) if out else onnx_path(weights),
        "ltodo-tracer",
        weights,
        asdict(t.cfg),
        {0: "batch"},
    )


def export_endpoints(weights: str | Path, out: str | Path | None = None) -> Path:
    """The endpoint detector: (1, 4, h, w) features -> (1, 2, ceil(h / 2), ceil(w / 2)) probabilities."""
    from ltodo.perception.endpoint_model import EndpointDetector

    weights = Path(weights)
    det = EndpointDetector.load(weights, runtime="torch")
    return _write(
        _Sigmoid(det.model.float()),
        torch.zeros(1, 4, 193, 258),
        Path(out) if out else onnx_path(weights),
        "ltodo-endpoints",
        weights,
        asdict(det.cfg),
        {0: "batch", 2: "height", 3: "width"},
    )


def export_classifier(weights: str | Path, out: str | Path | None = None) -> Path:
    """The over/under classifier: (B, C, S, S) crops -> (B,) raw logits (the temperature and the
    symmetric average stay outside, as in :class:`~ltodo.topology.classifier.CnnClassifier`)."""
    from ltodo.topology.classifier import CnnClassifier

    weights = Path(weights)
    c = CnnClassifier.load(weights, runtime="torch")
    s = c.crop.size
    config = {"temperature": c.temperature, "crop": asdict(c.crop), "symmetric": c.symmetric}
    return _write(
        c.net,
        torch.zeros(1, c.net.in_channels, s, s),
        Path(out) if out else onnx_path(weights),
        "ltodo-classifier",
        weights,
        config,
        {0: "batch"},
    )


def export_all(models: str | Path = MODELS) -> list[Path]:
    """Every shipped network under ``models`` (``tracer/tracer.pt``, ``endpoints/endpoints.pt``,
    ``classifier/classifier.pt``) to its ``.onnx`` sibling; returns the files written."""
    models = Path(models)
    return [
        export_tracer(models / "tracer" / "tracer.pt"),
        export_endpoints(models / "endpoints" / "endpoints.pt"),
        export_classifier(models / "classifier" / "classifier.pt"),
    ]


def main(argv: list[str] | None = None) -> int:
    """``ltodo export onnx [--models DIR]``."""
    import argparse

    p = argparse.ArgumentParser(prog="ltodo export", description=__doc__)
    sub = p.add_subparsers(dest="what", required=True)
    o = sub.add_parser("onnx", help="write models/*/*.onnx from the shipped weights")
    o.add_argument("--models", default=str(MODELS), help="folder holding tracer/, endpoints/, classifier/")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    for path in export_all(args.models):
        print(f"wrote {path} ({path.stat().st_size // 1024} KiB)")
    return 0
