"""Camera model: projection matches pybullet's rendering; depth is linear metres; bad sizes refused."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from services.simulator.world.camera import CameraModel, render


@pytest.fixture
def client():
    c = p.connect(p.DIRECT)
    yield c
    p.disconnect(c)


@pytest.mark.parametrize(
    "camera",
    [
        CameraModel.overhead(),
        CameraModel.overhead(333, 251),
        CameraModel(400, 300, 420.0, 450.0, 190.3, 161.7),
    ],
    ids=["default", "odd", "skewed-intrinsics"],
)
def test_projection_matches_rendered_segmentation(client, camera):
    pts = np.array(
        [[0.45, 0.0, 0.0], [0.3, 0.2, 0.01], [0.6, -0.25, 0.05], [0.25, -0.3, 0.0], [0.7, 0.3, 0.02]]
    )
    radius = 0.006
    ids = []
    for q in pts:
        shape = p.createVisualShape(p.GEOM_SPHERE, radius=radius, physicsClientId=client)
        ids.append(p.createMultiBody(0, -1, shape, basePosition=q.tolist(), physicsClientId=client))
    frame = render(client, camera, 0)
    uv, z = camera.project(pts)
    for k, body in enumerate(ids):
        rows, cols = np.nonzero(frame.segmentation == body)
        assert len(rows) > 10
        assert abs(cols.mean() - uv[k, 0]) < 0.35, k
        assert abs(rows.mean() - uv[k, 1]) < 0.35, k
        r, c = int(round(uv[k, 1])), int(round(uv[k, 0]))
        assert frame.depth[r, c] == pytest.approx(z[k] - radius, abs=1.5e-3)
    assert frame.rgb.shape == (camera.height, camera.width, 3)
    assert frame.depth.dtype == np.float32
    assert frame.segmentation.dtype == np.int32
    assert frame.segmentation[0, 0] == -1
    assert frame.depth[0, 0] == pytest.approx(camera.far, rel=1e-4)


@pytest.mark.parametrize(("w", "h"), [(0, 772), (1032, 0), (-1, 5)])
def test_zero_size_camera_is_refused(w, h):
    with pytest.raises(ValueError, match="positive"):
        CameraModel.overhead(w, h)
    with pytest.raises(ValueError, match="positive"):
        CameraModel(w, h)


def test_default_camera_sees_the_workspace():
    from services.simulator.world.layout import Workspace

    ws = Workspace()
    cam = CameraModel()
    corners = np.array(
        [[ws.x_min, ws.y_min, 0], [ws.x_max, ws.y_max, 0], [ws.x_min, ws.y_max, 0], [ws.x_max, ws.y_min, 0]]
    )
    uv, _ = cam.project(corners)
    assert np.all(uv[:, 0] >= 0) and np.all(uv[:, 0] <= cam.width - 1)
    assert np.all(uv[:, 1] >= 0) and np.all(uv[:, 1] <= cam.height - 1)
