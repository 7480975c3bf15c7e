"""The over/under classifier's torch side: its network, torch inference, torch loading.

Imported only where torch is wanted (training, ``ltodo export onnx``, ``runtime="torch"``):
:class:`~ltodo.topology.classifier.CnnClassifier` cuts its crops in numpy and, with
``runtime="onnx"``, runs the exported network on onnxruntime, so classifying crossings needs no
torch.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np

from ltodo.topology.classifier import CropParameters
from ltodo.torch_import import nn, torch


class OverUnderNet(nn.Module):
    """Three conv blocks, global average pooling, one logit (positive: this visit is over)."""

    def __init__(self, width: int = 16, in_channels: int = 6) -> None:
        super().__init__()
        self.width, self.in_channels = width, in_channels
        layers: list[nn.Module] = []
        cin = in_channels
        for cout in (width, 2 * width, 4 * width):
            layers += [
                nn.Conv2d(cin, cout, 3, padding=1, bias=False),
                nn.BatchNorm2d(cout),
                nn.ReLU(),
                nn.MaxPool2d(2),
            ]
            cin = cout
        self.features = nn.Sequential(*layers)
        self.head = nn.Linear(cin, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, 3, S, S)`` crops to ``(B,)`` logits."""
        return self.head(self.features(x).mean(dim=(2, 3))).squeeze(1)


def symmetric_logits(net: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """The logit averaged over the crop and its mirror images across and along the strand.

    Mirroring the picture in the table plane keeps which strand is on top, and so does turning it
    by 180 degrees (the crop is only defined up to the direction of travel), so the four views are
    equally valid; averaging them removes what is left of the net's asymmetry."""
    return 0.25 * (net(x) + net(x.flip(-1)) + net(x.flip(-2)) + net(x.flip(-1, -2)))


def torch_logits(net: nn.Module, x: np.ndarray, symmetric: bool) -> np.ndarray:
    """float64 logits of the crops ``x`` (B, C, S, S): :func:`symmetric_logits` or the plain net."""
    with torch.no_grad():
        t = torch.from_numpy(x)
        z = symmetric_logits(net, t) if symmetric else net(t)
    return z.double().numpy()


def save_weights(
    path: str | Path, net: OverUnderNet, temperature: float, crop: CropParameters, symmetric: bool
) -> None:
    """Weights, net shape, temperature and crop parameters in one ``torch.save`` file."""
    torch.save(
        {
            "state_dict": net.state_dict(),
            "net": {"width": net.width, "in_channels": net.in_channels},
            "temperature": temperature,
            "crop": asdict(crop),
            "symmetric": symmetric,
        },
        str(path),
    )


def load_weights(path: str | Path) -> tuple[OverUnderNet, float, CropParameters, bool]:
    """(net, temperature, crop parameters, symmetric) from a file written by :func:`save_weights`
    (older files: a 3-channel net of width 16, grey crops, not symmetric)."""
    blob = torch.load(str(path), map_location="cpu", weights_only=True)
    shape = blob.get("net", {"width": 16, "in_channels": 3})
    net = OverUnderNet(int(shape["width"]), int(shape["in_channels"]))
    net.load_state_dict(blob["state_dict"])
    crop = CropParameters(**{"colour": False, **blob["crop"]})
    return net, float(blob["temperature"]), crop, bool(blob.get("symmetric", False))
