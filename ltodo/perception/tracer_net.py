"""The learned tracer's torch side: its U-Net, the batched crops training uses, torch loading.

Imported only where torch is wanted (training, ``ltodo export onnx``, ``runtime="torch"``): the
tracer itself (:class:`~ltodo.perception.learned.LearnedTracer`) steps in numpy and, with
``runtime="onnx"``, runs its network on onnxruntime, so tracing needs no torch. The batched crop
helpers here (:func:`crop_grid`, :func:`to_crop`, :func:`draw_history`, :func:`make_input`) are
what training cuts its samples with; the tracer's per-step numpy crop
(:meth:`~ltodo.perception.learned.LearnedTracer.crop_input`) gives the same numbers (a test
checks).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ltodo.perception.learned import TracerConfig
from ltodo.torch_import import F, nn, torch


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1),
        nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1),
        nn.ReLU(inplace=True),
    )


class TinyUNet(nn.Module):
    """Three-level U-Net: ``base``, 2x, 4x channels; one logit per input pixel."""

    def __init__(self, cin: int = 3, base: int = 12) -> None:
        super().__init__()
        self.e1 = _block(cin, base)
        self.e2 = _block(base, base * 2)
        self.e3 = nn.Sequential(
            nn.Conv2d(base * 2, base * 4, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(base * 4, base * 4, 3, padding=2, dilation=2),
            nn.ReLU(inplace=True),
        )
        self.d2 = _block(base * 6, base * 2)
        self.d1 = nn.Sequential(nn.Conv2d(base * 3, base, 3, padding=1), nn.ReLU(inplace=True))
        self.out = nn.Conv2d(base, 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a = self.e1(x)
        b = self.e2(F.max_pool2d(a, 2))
        c = self.e3(F.max_pool2d(b, 2))
        d = self.d2(torch.cat([F.interpolate(c, scale_factor=2.0), b], 1))
        e = self.d1(torch.cat([F.interpolate(d, scale_factor=2.0), a], 1))
        return self.out(e)[:, 0]


def crop_grid(
    cfg: TracerConfig,
    centres: torch.Tensor,
    angles: torch.Tensor,
    hw: tuple[int, int],
    flip: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sampling grids (B, S, S, 2) normalised for ``grid_sample``, and image pixels (B, S, S, 2).

    Crop pixel (row i, col j) sits at ``centre + R(angle) @ ((j - c), (i - c)) * scale``."""
    s = cfg.crop_px
    c = (s - 1) / 2.0
    j = (torch.arange(s, dtype=torch.float32) - c) * cfg.crop_scale
    v, u = torch.meshgrid(j, j, indexing="ij")  # v rows (crop y), u cols (crop x)
    u, v = u[None], v[None]
    if flip is not None:
        v = v * torch.where(flip, -1.0, 1.0)[:, None, None]
    ca, sa = torch.cos(angles)[:, None, None], torch.sin(angles)[:, None, None]
    x = centres[:, 0, None, None] + ca * u - sa * v
    y = centres[:, 1, None, None] + sa * u + ca * v
    h, w = hw
    grid = torch.stack([(2 * x + 1) / w - 1, (2 * y + 1) / h - 1], -1)
    return grid, torch.stack([x, y], -1)


def to_crop(
    cfg: TracerConfig,
    pts: torch.Tensor,
    centres: torch.Tensor,
    angles: torch.Tensor,
    flip: torch.Tensor | None = None,
) -> torch.Tensor:
    """Image pixels (B, K, 2) to crop pixels (col, row) of the crops of :func:`crop_grid`."""
    d = pts - centres[:, None, :]
    ca, sa = torch.cos(angles)[:, None], torch.sin(angles)[:, None]
    u = (ca * d[..., 0] + sa * d[..., 1]) / cfg.crop_scale
    v = (-sa * d[..., 0] + ca * d[..., 1]) / cfg.crop_scale
    if flip is not None:
        v = v * torch.where(flip, -1.0, 1.0)[:, None]
    c = (cfg.crop_px - 1) / 2.0
    return torch.stack([u + c, v + c], -1)


def draw_history(cfg: TracerConfig, hist_crop: torch.Tensor) -> torch.Tensor:
    """(B, S, S) trace channel from history points in crop pixels (B, K, 2), oldest first."""
    s = cfg.crop_px
    g = torch.arange(s, dtype=torch.float32)
    yy, xx = torch.meshgrid(g, g, indexing="ij")
    pix = torch.stack([xx, yy], -1).reshape(1, 1, -1, 2)  # (1, 1, P, 2)
    a, b = hist_crop[:, :-1, None, :], hist_crop[:, 1:, None, :]  # (B, K-1, 1, 2)
    ab = b - a
    t = (((pix - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-6)).clamp(0, 1)
    dist = (pix - (a + t[..., None] * ab)).norm(dim=-1)  # (B, K-1, P)
    k = hist_crop.shape[1] - 1
    inten = torch.linspace(0.5, 1.0, k)[None, :, None]
    val = (inten * (dist < 1.5)).amax(1)
    return val.reshape(-1, s, s)


def make_input(
    cfg: TracerConfig,
    feats: torch.Tensor | np.ndarray,
    centres: torch.Tensor,
    angles: torch.Tensor,
    hist: torch.Tensor,
    flip: torch.Tensor | None = None,
) -> torch.Tensor:
    """(B, 3, S, S) network input. ``feats`` (2, H, W) or (B, 2, H, W), float32 (as
    :func:`~ltodo.perception.learned.image_features` gives them, or a tensor); ``hist`` (B, K, 2)
    image px."""
    feats = torch.as_tensor(feats)
    if feats.ndim == 3:
        feats = feats[None].expand(len(centres), -1, -1, -1)
    grid, _ = crop_grid(cfg, centres, angles, feats.shape[-2:], flip)
    img = F.grid_sample(feats, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    trace = draw_history(cfg, to_crop(cfg, hist, centres, angles, flip))
    return torch.cat([img, trace[:, None]], 1)


def load_weights(path: str | Path) -> tuple[TinyUNet, TracerConfig]:
    """The U-Net and its config from a file written by :func:`save_weights`."""
    ckpt = torch.load(Path(path), map_location="cpu", weights_only=True)
    cfg = TracerConfig(**ckpt["config"])
    model = TinyUNet(3, cfg.base)
    model.load_state_dict(ckpt["model"])
    return model, cfg


def save_weights(path: str | Path, model: nn.Module, cfg: TracerConfig) -> None:
    """The config and the state dict in one ``torch.save`` file (``models/tracer/tracer.pt``)."""
    torch.save({"config": asdict(cfg), "model": model.state_dict()}, Path(path))


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """torch's intra-op threads set to ``n`` for the block, restored after it."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class CropNet:
    """The network as the tracer calls it on the torch runtime: one (3, S, S) crop to its (S, S)
    heatmap probabilities.

    Traced and frozen on first use (the same numbers as the module; about a tenth less per-call
    overhead, which is most of a call at this size). Weights changed after the first call are not
    seen (make a new tracer); a model switched back to training mode is used as it is."""

    def __init__(self, model: nn.Module, crop_px: int) -> None:
        self.model = model
        self.crop_px = crop_px
        self._frozen: torch.jit.ScriptModule | None = None

    def _net(self) -> nn.Module:
        if self.model.training:
            return self.model
        if self._frozen is None:
            example = torch.zeros(1, 3, self.crop_px, self.crop_px)
            with torch.inference_mode(False), torch.no_grad():
                self._frozen = torch.jit.freeze(torch.jit.trace(self.model, example))
        return self._frozen

    def __call__(self, inp: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return torch.sigmoid(self._net()(torch.from_numpy(inp)[None]))[0].numpy()


def reference_net() -> nn.Module:
    """Untrained U-Net with a ResNet-34 encoder (the reference's size), for timing only.

    Encoder: 7x7 stem (64), max-pool, BasicBlock stages [3, 4, 6, 3] with 64/128/256/512 channels;
    decoder: five upsampling stages of 256/128/64/32/16 channels with skip connections, 1 output."""

    class Basic(nn.Module):
        def __init__(self, cin: int, cout: int, stride: int) -> None:
            super().__init__()
            self.c1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
            self.b1 = nn.BatchNorm2d(cout)
            self.c2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
            self.b2 = nn.BatchNorm2d(cout)
            self.down = None
            if stride != 1 or cin != cout:
                self.down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

        def forward(self, x):
            y = self.b2(self.c2(F.relu(self.b1(self.c1(x)))))
            return F.relu(y + (x if self.down is None else self.down(x)))

    class Ref(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.stem = nn.Sequential(nn.Conv2d(3, 64, 7, 2, 3, bias=False), nn.BatchNorm2d(64), nn.ReLU())
            chans, blocks = [64, 128, 256, 512], [3, 4, 6, 3]
            layers, cin = [], 64
            for i, (c, n) in enumerate(zip(chans, blocks, strict=True)):
                stage = [Basic(cin, c, 1 if i == 0 else 2)] + [Basic(c, c, 1) for _ in range(n - 1)]
                layers.append(nn.Sequential(*stage))
                cin = c
            self.layers = nn.ModuleList(layers)
            skips = [256, 128, 64, 64, 0]
            dec, cin = [], 512
            for c, sk in zip([256, 128, 64, 32, 16], skips, strict=True):
                dec.append(
                    nn.Sequential(
                        nn.Conv2d(cin + sk, c, 3, 1, 1, bias=False),
                        nn.BatchNorm2d(c),
                        nn.ReLU(),
                        nn.Conv2d(c, c, 3, 1, 1, bias=False),
                        nn.BatchNorm2d(c),
                        nn.ReLU(),
                    )
                )
                cin = c
            self.dec = nn.ModuleList(dec)
            self.head = nn.Conv2d(16, 1, 3, 1, 1)

        def forward(self, x):
            feats = []
            x0 = self.stem(x)  # /2
            feats.append(x0)
            x = F.max_pool2d(x0, 3, 2, 1)  # /4
            for i, layer in enumerate(self.layers):
                x = layer(x)
                if i < 3:
                    feats.append(x)
            skips = [feats[3], feats[2], feats[1], feats[0], None]
            for block, sk in zip(self.dec, skips, strict=True):
                x = F.interpolate(x, scale_factor=2.0)
                if sk is not None:
                    x = torch.cat([x, sk], 1)
                x = block(x)
            return self.head(x)

    return Ref().eval()
