"""Simulator benchmark: physics speed of a knotted 1.5 m cable and capture time at 1032 x 772.

``python -m services.simulator.bench`` prints the figures; :func:`run` returns them as a dict for
``BENCHMARKS.md``. Physics speed is simulated seconds per wall-clock second at 250 Hz with the YuMi
loaded (the service's configuration); capture time is one RGB + depth + segmentation render with
the CPU renderer, no shadows.
"""

from __future__ import annotations

import json
import platform
import time

import numpy as np


def _knotted_cable(length: float):
    from services.simulator.world.cable import CableParams
    from services.simulator.world.layout import knotted_cable
    from services.simulator.world.scenarios import WORKSPACE, CableDesign, SceneDesign

    def generator(rng: np.random.Generator) -> SceneDesign:
        path = knotted_cable(rng, WORKSPACE, ["trefoil"], tails=(0.4, 0.5))  # too short: next attempt
        return SceneDesign([CableDesign(CableParams(length=length), path, "3_1")])

    return generator


def run(physics_seconds: float = 4.0, captures: int = 5, seed: int = 0) -> dict:
    """Measure and return ``{"physics_rtf", "step_ms", "capture_ms", ...}``."""
    from services.simulator.world import World

    with World() as world:
        info = world.build("bench_knot_1.5m", seed, _knotted_cable(1.5))
        steps = int(physics_seconds * world.physics.rate)
        t0 = time.perf_counter()
        world.step(steps)
        wall = time.perf_counter() - t0
        world.capture()  # warm-up
        times = []
        for _ in range(captures):
            t0 = time.perf_counter()
            world.capture()
            times.append(time.perf_counter() - t0)
        cam = world.camera
        return {
            "cable_segments": len(world.cables[0].bodies),
            "knot_type": info.knot_types[0],
            "physics_rate_hz": world.physics.rate,
            "physics_rtf": round(steps / world.physics.rate / wall, 2),
            "step_ms": round(wall / steps * 1000, 3),
            "capture_ms": round(float(np.median(times)) * 1000, 1),
            "capture_size": f"{cam.width}x{cam.height}",
            "machine": f"{platform.machine()}, Python {platform.python_version()}",
        }


def report(result: dict) -> str:
    """The BENCHMARKS.md section for one run."""
    return "\n".join(
        [
            "### Simulator physics and capture",
            "",
            "| what | measured |",
            "|---|---|",
            f"| physics, knotted 1.5 m cable ({result['cable_segments']} capsules, {result['knot_type']}), "
            f"YuMi loaded, {result['physics_rate_hz']} Hz | {result['physics_rtf']} simulated s per wall s "
            f"({result['step_ms']} ms per step) |",
            f"| capture RGB + depth + segmentation, {result['capture_size']}, CPU renderer | "
            f"{result['capture_ms']} ms (median) |",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    """``ltodo bench sim``: measure, print, write the BENCHMARKS.md section (the README's: ``--readme``)."""
    import argparse

    from benchmarks.results import write_section

    parser = argparse.ArgumentParser(prog="ltodo bench sim", description=__doc__)
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args(argv)
    result = run()
    text = report(result)
    print(text)
    print(json.dumps(result))
    if not args.no_write:
        write_section("sim", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
