"""``ltodo sim dataset`` and ``ltodo sim view``: datasets and pictures from the simulator.

Dataset layout (``dataset(scenario, n, seed, out)``; the format is also in ``DATASET.md``)::

    OUT/index.json                 {"format": "ltodo-sim-dataset/1", "scenario", "seed", "n", "samples"}
    OUT/000000/rgb.png             8-bit RGB, H x W
    OUT/000000/depth.png           16-bit grey: depth along the optical axis in units of 0.1 mm (0 = none)
    OUT/000000/seg.png             16-bit grey: pybullet objectUid + 1 of the body seen (0 = nothing)
    OUT/000000/truth.json          ground truth ("ltodo-sim-truth/1", see DATASET.md)

Sample ``k`` is scenario ``scenario`` with seed ``seed + k``, so ``ltodo sim view --scenario NAME
--seed SEED+k`` shows it again, bit for bit.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ltodo import image_io

DATASET_FORMAT = "ltodo-sim-dataset/1"


def _depth_png(depth: np.ndarray, far: float) -> np.ndarray:
    d = np.where(depth >= far * 0.9999, 0.0, depth)
    return np.clip(np.rint(d * 10000.0), 0, 65535).astype(np.uint16)


def _seg_png(seg: np.ndarray) -> np.ndarray:
    uid = np.where(seg < 0, -1, seg & ((1 << 24) - 1))
    return (uid + 1).astype(np.uint16)


def downscale(rgb: np.ndarray, factor: int) -> np.ndarray:
    """Box-filter an RGB image by an integer factor (for small pictures)."""
    if factor <= 1:
        return rgb
    h, w = rgb.shape[0] // factor * factor, rgb.shape[1] // factor * factor
    blocks = rgb[:h, :w].reshape(h // factor, factor, w // factor, factor, 3).astype(np.float32)
    return np.rint(blocks.mean(axis=(1, 3))).astype(np.uint8)


def dataset(scenario: str, n: int, seed: int, out: str | Path, width: int = 1032, height: int = 772) -> Path:
    """Write ``n`` samples of ``scenario`` (seeds ``seed .. seed + n - 1``) to ``out``; returns it."""
    from services.simulator.world import CameraModel, World

    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    samples = []
    from ltodo.progress import progress

    with World(CameraModel.overhead(width, height)) as world:
        for k in progress(range(n), f"{scenario} frames"):
            info = world.load(scenario, seed + k)
            frame = world.capture()
            truth = world.ground_truth(frame)
            name = f"{k:06d}"
            d = out / name
            d.mkdir(exist_ok=True)
            image_io.write(d / "rgb.png", frame.rgb)
            image_io.write(d / "depth.png", _depth_png(frame.depth, world.camera.far))
            image_io.write(d / "seg.png", _seg_png(frame.segmentation))
            record = truth.to_json()
            record["table_id"] = world.table
            record["robot_id"] = world.robot.body if world.robot else None
            record["attempt"] = info.attempt
            (d / "truth.json").write_text(json.dumps(record, separators=(",", ":")))
            samples.append(name)
    index = {"format": DATASET_FORMAT, "scenario": scenario, "seed": seed, "n": n, "samples": samples}
    (out / "index.json").write_text(json.dumps(index, indent=1))
    return out


def view(scenario: str, seed: int, out_png: str | Path, downscale_by: int = 1) -> Path:
    """Render ``scenario``/``seed`` from the overhead camera into a PNG; returns its path."""
    from services.simulator.world import World

    with World() as world:
        world.load(scenario, seed)
        frame = world.capture()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    image_io.write(out, downscale(frame.rgb, downscale_by))
    return out


def tiers(out_dir: str | Path = "docs/tiers", seed: int = 0) -> list[Path]:
    """One small picture (516 x 386) per scenario: ``OUT_DIR/<scenario>.png``."""
    from services.simulator.world import SCENARIOS

    return [view(name, seed, Path(out_dir) / f"{name}.png", downscale_by=2) for name in SCENARIOS]


def main(argv: list[str] | None = None) -> int:
    from services.simulator.world import SCENARIOS, ScenarioError

    parser = argparse.ArgumentParser(prog="ltodo sim", description="simulator datasets and pictures")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("dataset", help="write N samples (PNG images + ground-truth JSON)")
    p.add_argument("--scenario", required=True, help=f"one of: {', '.join(SCENARIOS)}")
    p.add_argument("--n", type=int, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--width", type=int, default=1032)
    p.add_argument("--height", type=int, default=772)
    p = sub.add_parser("view", help="render one scene to a PNG")
    p.add_argument("--scenario", required=True, help=f"one of: {', '.join(SCENARIOS)}")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--downscale", type=int, default=1)
    p = sub.add_parser("tiers", help="one small picture per scenario")
    p.add_argument("--out", default="docs/tiers")
    p.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    t0 = time.monotonic()
    try:
        if args.command == "dataset":
            path = dataset(args.scenario, args.n, args.seed, args.out, args.width, args.height)
            print(f"wrote {args.n} samples to {path} in {time.monotonic() - t0:.1f} s")
        elif args.command == "view":
            print(f"wrote {view(args.scenario, args.seed, args.out, args.downscale)}")
        else:
            for path in tiers(args.out, args.seed):
                print(f"wrote {path}")
    except (ScenarioError, ValueError) as exc:
        print(f"ltodo sim: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
