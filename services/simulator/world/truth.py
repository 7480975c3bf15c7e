"""Ground truth of a frame, computed from the simulator's state (never from pixels).

Per cable: the ordered centreline (capsule centres, world frame), its pixels, per-point visibility
(depth test against the rendered depth), the endpoints in pixels, the segmentation id of its first
capsule, and its knot type closed above (of the whole axis, :meth:`Cable.axis_points`: the capsule
centres and the two ends half a segment beyond them, so that an end whose last capsule runs under a
strand counts as under it). Per crossing in the image: the two centreline segments
whose projections intersect (within one cable or across cables), which is over (higher in the
world), the height gap, and the crossing pixel.

:func:`knot_type` is the one function the simulator uses for knot types. It calls the pure library
``ltodo.topology`` when that package exists and falls back to the independent invariant of
:mod:`services.simulator.world.invariant` until then (``KNOT_TYPE_SOURCE`` says which).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.simulator.world import invariant
from services.simulator.world.camera import CameraModel

log = logging.getLogger(__name__)

KNOT_TYPE_SOURCE = "services.simulator.world.invariant"
_topology_failed = False


def _topology_identify():
    """``points -> name`` from ``ltodo.topology`` (identify(close_above(points)).label), or None."""
    try:
        from ltodo.topology import close_above, identify  # type: ignore[attr-defined]
    except ImportError:
        try:
            from ltodo.topology.diagram import close_above  # type: ignore[import-not-found]
            from ltodo.topology.invariants import identify  # type: ignore[import-not-found]
        except ImportError:
            return None
    return lambda points: str(identify(close_above(points)).label)


def knot_type(centreline: np.ndarray) -> str:
    """Knot type ("0_1", "3_1", "4_1", "3_1#3_1", ...) of a cable centreline (N, 3), ends joined
    by an arc above everything."""
    global KNOT_TYPE_SOURCE, _topology_failed
    if not _topology_failed:
        identify = _topology_identify()
        if identify is not None:
            try:
                name = identify(np.asarray(centreline, dtype=float))
                KNOT_TYPE_SOURCE = "ltodo.topology"
                return name
            except Exception as exc:  # a library still being written: say so once, keep working
                log.warning(
                    "ltodo.topology failed on a centreline (%s); using the simulator's invariant", exc
                )
                _topology_failed = True
    KNOT_TYPE_SOURCE = "services.simulator.world.invariant"
    return invariant.knot_type(centreline)


@dataclass
class CableTruth:
    index: int
    centreline: np.ndarray  # (n, 3) m
    pixels: np.ndarray  # (n, 2) px
    visible: np.ndarray  # (n,) bool
    knot_type: str
    segment_id_base: int  # segmentation value of capsule 0; capsule i is segment_id_base + i
    body_ids: list[int]
    radius: float
    adapter_id: int | None = None
    adapter_pixel: np.ndarray | None = None

    @property
    def endpoint_a(self) -> np.ndarray:
        return self.pixels[0]

    @property
    def endpoint_b(self) -> np.ndarray:
        return self.pixels[-1]


@dataclass
class CrossingTruth:
    pixel: np.ndarray  # (2,) px
    over_cable: int
    over_segment: int  # centreline segment from point i to i + 1
    under_cable: int
    under_segment: int
    height_gap: float  # m
    over_fraction: float = 0.0  # where along each segment (0..1) the crossing is
    under_fraction: float = 0.0


@dataclass
class GroundTruth:
    scenario: str
    seed: int
    step: int
    sim_time: float
    camera: CameraModel
    cables: list[CableTruth] = field(default_factory=list)
    crossings: list[CrossingTruth] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """Plain JSON-able dict (the dataset format, see services/simulator/DATASET.md)."""
        cam = self.camera
        return {
            "format": "ltodo-sim-truth/1",
            "scenario": self.scenario,
            "seed": int(self.seed),
            "step": int(self.step),
            "sim_time": self.sim_time,
            "knot_type_source": KNOT_TYPE_SOURCE,
            "camera": {
                "width": cam.width,
                "height": cam.height,
                "fx": cam.fx,
                "fy": cam.fy,
                "cx": cam.cx,
                "cy": cam.cy,
                "world_from_camera": np.round(cam.world_from_camera, 9).tolist(),
                "near": cam.near,
                "far": cam.far,
            },
            "cables": [
                {
                    "index": c.index,
                    "knot_type": c.knot_type,
                    "radius": c.radius,
                    "segment_id_base": c.segment_id_base,
                    "centreline": np.round(c.centreline, 6).tolist(),
                    "pixels": np.round(c.pixels, 3).tolist(),
                    "visible": c.visible.astype(bool).tolist(),
                    "endpoint_a": np.round(c.endpoint_a, 3).tolist(),
                    "endpoint_b": np.round(c.endpoint_b, 3).tolist(),
                    "adapter_id": c.adapter_id,
                    "adapter_pixel": None
                    if c.adapter_pixel is None
                    else np.round(c.adapter_pixel, 3).tolist(),
                }
                for c in self.cables
            ],
            "crossings": [
                {
                    "pixel": np.round(x.pixel, 3).tolist(),
                    "over_cable": x.over_cable,
                    "over_segment": x.over_segment,
                    "under_cable": x.under_cable,
                    "under_segment": x.under_segment,
                    "height_gap": round(x.height_gap, 6),
                }
                for x in self.crossings
            ],
        }


def visibility(
    camera: CameraModel, points: np.ndarray, radius: float, depth: np.ndarray | None
) -> np.ndarray:
    """Per point: inside the image and not hidden under something (rendered depth at its pixel is
    no nearer than the top of its own capsule by more than one radius)."""
    uv, z = camera.project(points)
    col = np.rint(uv[:, 0]).astype(int)
    row = np.rint(uv[:, 1]).astype(int)
    inside = (col >= 0) & (col < camera.width) & (row >= 0) & (row < camera.height) & (z > 0)
    if depth is None:
        return inside
    vis = np.zeros(len(points), dtype=bool)
    idx = np.nonzero(inside)[0]
    rendered = depth[row[idx], col[idx]]
    vis[idx] = rendered > z[idx] - 2.0 * radius
    return vis


def image_crossings(cables: list[CableTruth]) -> list[CrossingTruth]:
    """Intersections of the projected centrelines, within and across cables, with the over strand."""
    out: list[CrossingTruth] = []
    for a in range(len(cables)):
        for b in range(a, len(cables)):
            pa, pb = cables[a].pixels, cables[b].pixels
            ca, cb = cables[a].centreline, cables[b].centreline
            a0, a1, b0, b1 = pa[:-1], pa[1:], pb[:-1], pb[1:]
            i, j, s, t = invariant._segment_intersections(a0, a1, b0, b1)
            if a == b:
                keep = j > i + 1
                i, j, s, t = i[keep], j[keep], s[keep], t[keep]
            for ii, jj, ss, tt in zip(i, j, s, t, strict=True):
                za = ca[ii, 2] + ss * (ca[ii + 1, 2] - ca[ii, 2])
                zb = cb[jj, 2] + tt * (cb[jj + 1, 2] - cb[jj, 2])
                pixel = a0[ii] + ss * (a1[ii] - a0[ii])
                if za >= zb:
                    out.append(
                        CrossingTruth(pixel, a, int(ii), b, int(jj), float(za - zb), float(ss), float(tt))
                    )
                else:
                    out.append(
                        CrossingTruth(pixel, b, int(jj), a, int(ii), float(zb - za), float(tt), float(ss))
                    )
    return out
