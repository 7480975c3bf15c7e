"""Pinhole camera model with a pose, and lifting pixels to the robot base frame with depth.

The simulator's ``CameraModel`` lives in the simulator service (a policy may not import it); this is
the policy's own copy of the same convention (``ltodo_msgs.CameraModel``): OpenCV camera axes (z
forward, x right, y down), pixel centres at integer coordinates, ``u = fx * x / z + cx``, depth in
metres along the optical axis, ``world_from_camera`` a 4x4 rigid transform.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class PinholeCamera:
    """Intrinsics (pixels), image size and the camera pose in the robot base frame."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    world_from_camera: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        self.world_from_camera = np.asarray(self.world_from_camera, dtype=float)
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera size must be positive, got {self.width} x {self.height}")
        if not all(np.isfinite([self.fx, self.fy, self.cx, self.cy])) or self.fx <= 0 or self.fy <= 0:
            raise ValueError(
                f"intrinsics must be finite with fx, fy > 0, got {self.fx, self.fy, self.cx, self.cy}"
            )
        if self.world_from_camera.shape != (4, 4) or not np.all(np.isfinite(self.world_from_camera)):
            raise ValueError("world_from_camera must be a finite 4x4 matrix")

    def rays(self, pixels: np.ndarray) -> np.ndarray:
        """Camera-frame directions ``(N, 3)`` with z = 1 through ``pixels`` ``(N, 2)``."""
        px = np.asarray(pixels, dtype=float).reshape(-1, 2)
        return np.column_stack(
            [(px[:, 0] - self.cx) / self.fx, (px[:, 1] - self.cy) / self.fy, np.ones(len(px))]
        )

    def to_world(self, cam_points: np.ndarray) -> np.ndarray:
        r, t = self.world_from_camera[:3, :3], self.world_from_camera[:3, 3]
        return np.asarray(cam_points, dtype=float).reshape(-1, 3) @ r.T + t

    def project(self, world_points: np.ndarray) -> np.ndarray:
        """Pixels ``(N, 2)`` of base-frame points ``(N, 3)``."""
        inv = np.linalg.inv(self.world_from_camera)
        cam = np.asarray(world_points, dtype=float).reshape(-1, 3) @ inv[:3, :3].T + inv[:3, 3]
        return np.column_stack(
            [self.fx * cam[:, 0] / cam[:, 2] + self.cx, self.fy * cam[:, 1] / cam[:, 2] + self.cy]
        )

    def on_plane(self, pixels: np.ndarray, z: float = 0.0) -> np.ndarray:
        """Where the rays through ``pixels`` meet the horizontal plane at height ``z`` (base frame)."""
        origin = self.world_from_camera[:3, 3]
        dirs = self.rays(pixels) @ self.world_from_camera[:3, :3].T
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (z - origin[2]) / dirs[:, 2]
        return origin + s[:, None] * dirs

    def lift(self, pixels: np.ndarray, depth: np.ndarray, window: int = 5) -> tuple[np.ndarray, np.ndarray]:
        """Base-frame points ``(N, 3)`` of ``pixels`` from a depth image, and which had depth.

        A trace pixel sits on the cable's centreline in the image, but a pixel near its edge can see
        the table behind it; the nearest depth in a ``window`` x ``window`` patch is the cable's top.
        Pixels with no valid depth in their patch (outside the image, NaN, <= 0) are put on the
        table plane instead (``valid`` False), so a caller can say so rather than grasp thin air."""
        px = np.asarray(pixels, dtype=float).reshape(-1, 2)
        depth = np.asarray(depth, dtype=np.float32)
        if depth.shape != (self.height, self.width):
            raise ValueError(f"depth is {depth.shape}, camera is {self.height} x {self.width}")
        half = window // 2
        z = np.full(len(px), np.nan)
        for i, (u, v) in enumerate(px):
            if not (np.isfinite(u) and np.isfinite(v)):
                continue
            c, r = int(round(u)), int(round(v))
            patch = depth[max(r - half, 0) : r + half + 1, max(c - half, 0) : c + half + 1]
            good = patch[np.isfinite(patch) & (patch > 0)]
            if good.size:
                z[i] = float(good.min())
        valid = np.isfinite(z)
        out = self.on_plane(px, 0.0)
        if valid.any():
            out[valid] = self.to_world(self.rays(px[valid]) * z[valid, None])
        return out, valid
