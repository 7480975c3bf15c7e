"""The overhead camera: a pinhole model, the matrices pybullet renders with, and rendering.

Conventions (the same as ``ltodo_msgs.CameraModel``): the camera frame is OpenCV's (z forward, x right,
y down); pixel ``(u, v)`` has its centre at integer coordinates, ``u`` to the right along a row and
``v`` down the image, so ``u = fx * x / z + cx``. The OpenGL projection handed to pybullet is built
from these intrinsics (not from a field of view), so rendering and :meth:`CameraModel.project` agree
to a fraction of a pixel; ``tests/sim/test_camera.py`` checks it against the rendered segmentation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

DEFAULT_WIDTH = 1032
DEFAULT_HEIGHT = 772

# OpenCV camera axes expressed in OpenGL eye axes (x same, y and z flipped).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def look_down_pose(centre: tuple[float, float], height: float) -> np.ndarray:
    """world_from_camera (4x4) for a camera ``height`` m above ``centre`` looking straight down.

    Image up is world +x (away from the robot), image right is world -y (the robot's right), so the
    robot sits below the bottom edge of the picture."""
    pose = np.eye(4)
    pose[:3, 0] = (0.0, -1.0, 0.0)  # camera x (image right)
    pose[:3, 1] = (-1.0, 0.0, 0.0)  # camera y (image down)
    pose[:3, 2] = (0.0, 0.0, -1.0)  # camera z (optical axis)
    pose[:3, 3] = (centre[0], centre[1], height)
    return pose


@dataclass
class CameraModel:
    """Pinhole intrinsics (pixels), pose and clipping planes of one camera.

    ``world_from_camera`` maps OpenCV camera coordinates to world coordinates (metres)."""

    width: int = DEFAULT_WIDTH
    height: int = DEFAULT_HEIGHT
    fx: float = 1150.0
    fy: float = 1150.0
    cx: float = (DEFAULT_WIDTH - 1) / 2
    cy: float = (DEFAULT_HEIGHT - 1) / 2
    world_from_camera: np.ndarray = field(default_factory=lambda: look_down_pose((0.45, 0.0), 1.0))
    near: float = 0.1
    far: float = 3.0

    def __post_init__(self) -> None:
        self.world_from_camera = np.asarray(self.world_from_camera, dtype=float)
        if not (isinstance(self.width, int | np.integer) and isinstance(self.height, int | np.integer)):
            raise ValueError(f"camera size must be integers, got {self.width!r} x {self.height!r}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera size must be positive, got {self.width} x {self.height}")
        if self.width > 8192 or self.height > 8192:
            raise ValueError(f"camera size at most 8192 x 8192, got {self.width} x {self.height}")
        if not (self.fx > 0 and self.fy > 0 and math.isfinite(self.fx) and math.isfinite(self.fy)):
            raise ValueError(f"focal lengths must be positive and finite, got {self.fx}, {self.fy}")
        if not 0 < self.near < self.far:
            raise ValueError(f"need 0 < near < far, got {self.near}, {self.far}")
        if self.world_from_camera.shape != (4, 4):
            raise ValueError("world_from_camera must be 4x4")

    @classmethod
    def overhead(
        cls,
        width: int = DEFAULT_WIDTH,
        height: int = DEFAULT_HEIGHT,
        centre: tuple[float, float] = (0.45, 0.0),
        distance: float = 1.0,
        view_width: float = 0.9,
    ) -> CameraModel:
        """A camera ``distance`` m above ``centre`` whose image spans ``view_width`` m (world y) at
        the table; square pixels, principal point at the image centre."""
        if width <= 0 or height <= 0:
            raise ValueError(f"camera size must be positive, got {width} x {height}")
        f = width / 2 / (view_width / 2 / distance)
        return cls(width, height, f, f, (width - 1) / 2, (height - 1) / 2, look_down_pose(centre, distance))

    # --- matrices -------------------------------------------------------------------------------
    def view_matrix(self) -> np.ndarray:
        """OpenGL view matrix (4x4, world to eye), row-major numpy; pybullet wants it column-major."""
        return _CV_TO_GL @ np.linalg.inv(self.world_from_camera)

    def projection_matrix(self) -> np.ndarray:
        """OpenGL projection matrix (4x4) equivalent to the intrinsics, row-major numpy."""
        w, h, n, f = self.width, self.height, self.near, self.far
        proj = np.zeros((4, 4))
        proj[0, 0] = 2 * self.fx / w
        # TinyRenderer rasterises with pixel centres half a pixel off the OpenGL convention (right in u,
        # up in v, measured against segmentation masks); these offsets make its pixels match
        # ``project`` exactly (u = fx x / z + cx with integer pixel centres).
        proj[0, 2] = 1 - 2 * self.cx / w
        proj[1, 1] = 2 * self.fy / h
        proj[1, 2] = 2 * (self.cy + 1.0) / h - 1
        proj[2, 2] = -(f + n) / (f - n)
        proj[2, 3] = -2 * f * n / (f - n)
        proj[3, 2] = -1.0
        return proj

    def gl_matrices(self) -> tuple[list[float], list[float]]:
        """(view, projection) as the column-major 16-float lists ``getCameraImage`` takes."""
        return self.view_matrix().T.reshape(-1).tolist(), self.projection_matrix().T.reshape(-1).tolist()

    # --- geometry -------------------------------------------------------------------------------
    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3) in OpenCV camera coordinates (N, 3)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        cam_from_world = np.linalg.inv(self.world_from_camera)
        return pts @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) of world points (N, 3), and their depth along the optical axis (N,)."""
        cam = self.to_camera(points)
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.column_stack([self.fx * cam[:, 0] / z + self.cx, self.fy * cam[:, 1] / z + self.cy])
        return uv, z

    def linearise_depth(self, buffer: np.ndarray) -> np.ndarray:
        """pybullet's depth buffer (0..1) as metres along the optical axis."""
        n, f = self.near, self.far
        return (f * n / (f - (f - n) * np.asarray(buffer, dtype=np.float64))).astype(np.float32)


@dataclass
class Render:
    """One rendered frame: RGB (H, W, 3) uint8, depth (H, W) float32 metres, segmentation (H, W) int32
    (pybullet's value ``objectUid + ((linkIndex + 1) << 24)``; -1 where nothing was hit)."""

    rgb: np.ndarray
    depth: np.ndarray
    segmentation: np.ndarray
    step: int


def render(client: int, camera: CameraModel, step: int, shadow: bool = False) -> Render:
    """Render ``camera`` with the CPU renderer (ER_TINY_RENDERER), no display needed."""
    import pybullet as p

    view, proj = camera.gl_matrices()
    _w, _h, rgba, depth, seg = p.getCameraImage(
        camera.width,
        camera.height,
        viewMatrix=view,
        projectionMatrix=proj,
        renderer=p.ER_TINY_RENDERER,
        shadow=int(shadow),
        lightDirection=[0.4, -0.3, 1.0],
        lightAmbientCoeff=0.75,
        lightDiffuseCoeff=0.35,
        lightSpecularCoeff=0.05,
        flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
        physicsClientId=client,
    )
    h, w = camera.height, camera.width
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()
    depth_m = camera.linearise_depth(np.asarray(depth, dtype=np.float32).reshape(h, w))
    segm = np.asarray(seg, dtype=np.int32).reshape(h, w)
    return Render(rgb, depth_m, segm, step)
