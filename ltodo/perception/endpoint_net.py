"""The learned endpoint detector's torch side: its network, torch inference, torch loading.

Imported only where torch is wanted (training, ``ltodo export onnx``, ``runtime="torch"``):
:class:`~ltodo.perception.endpoint_model.EndpointDetector` reads its features and its peaks in
numpy and, with ``runtime="onnx"``, runs the exported network on onnxruntime, so detecting
endpoints needs no torch.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np

from ltodo.perception.endpoint_model import EndpointConfig, features_np
from ltodo.torch_import import F, nn, torch

KIND = "ltodo-endpoints"  # what a weights file says it holds


def _cbr(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride, padding=dilation, dilation=dilation), nn.ReLU(inplace=True)
    )


class EndpointNet(nn.Module):
    """Encoder to 1/32 scale with dilated convs, additive top-down path back to 1/8, 2 logits per cell.

    Additive (not concatenated) skips keep the 1/8 decoder conv narrow, which is most of the cost."""

    def __init__(self, cin: int = 4, base: int = 12) -> None:
        super().__init__()
        b = base
        self.stem = _cbr(cin, b)
        self.e1 = nn.Sequential(_cbr(b, 2 * b, 2), _cbr(2 * b, 2 * b))
        self.e2 = nn.Sequential(_cbr(2 * b, 3 * b, 2), _cbr(3 * b, 3 * b, dilation=2))
        self.e3 = nn.Sequential(_cbr(3 * b, 4 * b, 2), _cbr(4 * b, 4 * b, dilation=2))
        self.lat3 = nn.Conv2d(4 * b, 2 * b, 1)
        self.lat2 = nn.Conv2d(3 * b, 2 * b, 1)
        self.dec = nn.Sequential(_cbr(2 * b, 2 * b), _cbr(2 * b, 2 * b))
        self.head = nn.Conv2d(2 * b, 2, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        e1 = self.e1(self.stem(x))
        e2 = self.e2(e1)
        e3 = self.e3(e2)
        u = self.lat2(e2) + F.interpolate(self.lat3(e3), size=e2.shape[-2:], mode="nearest")
        u = e1 + F.interpolate(u, size=e1.shape[-2:], mode="nearest")
        return self.head(self.dec(u))


def features(rgb: np.ndarray) -> torch.Tensor:
    """:func:`~ltodo.perception.endpoint_model.features_np` as a tensor (training, torch runtime)."""
    return torch.from_numpy(features_np(rgb))


def _rotated_pass(model: nn.Module, x: torch.Tensor, out_hw: tuple[int, int]) -> torch.Tensor:
    """Probabilities of the 180-degree rotated input, mapped back onto the unrotated cells.

    Output cell j is centred on input pixel 2j; after a flip of an input of odd size n, pixel k goes
    to n - 1 - k, an even pixel again, so the cells line up. An even side is padded by one first."""
    h, w = x.shape[-2:]
    xp = F.pad(x, (0, 1 - w % 2, 0, 1 - h % 2))
    out = torch.sigmoid(model(xp.flip(-1, -2)[None]))[0].flip(-1, -2)
    return out[:, : out_hw[0], : out_hw[1]]


@torch.inference_mode()
def heatmaps(model: nn.Module, x: np.ndarray, flip: bool, threads: int) -> np.ndarray:
    """(2, h, w) probabilities of the features ``x`` (4, H, W) on ``threads`` torch threads; with
    ``flip`` the mean with the 180-degree rotated input's (:func:`_rotated_pass`)."""
    t = torch.from_numpy(x)
    n = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        model = model.float()
        prob = torch.sigmoid(model(t[None]))[0]
        if flip:
            prob = 0.5 * (prob + _rotated_pass(model, t, prob.shape[-2:]))
        return prob.numpy()
    finally:
        torch.set_num_threads(n)


def load_weights(path: str | Path) -> tuple[EndpointNet, EndpointConfig]:
    """The network and its config from a file written by :func:`save_weights`; ValueError when the
    file is not an endpoint model, FileNotFoundError when there is none."""
    ck = torch.load(Path(path), map_location="cpu", weights_only=False)
    if not isinstance(ck, dict) or ck.get("kind") != KIND:
        raise ValueError(f"{path}: not an ltodo endpoint model")
    cfg = EndpointConfig(**ck["config"])
    model = EndpointNet(4, cfg.base)
    model.load_state_dict(ck["model"])
    return model, cfg


def save_weights(path: str | Path, model: nn.Module, cfg: EndpointConfig) -> None:
    """Half-precision weights (keeps the file small) and the config."""
    state = {k: v.half() for k, v in model.state_dict().items()}
    torch.save({"kind": KIND, "config": asdict(cfg), "model": state}, Path(path))
