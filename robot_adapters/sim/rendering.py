"""Camera images from pybullet, with exactly the intrinsics of a `PinholeCamera`.

The view matrix comes from the optical frame's pose (z forward, y down) turned
into OpenGL's camera frame (z backward, y up); the projection is built from
fx, fy, cx, cy so that pixel (u, v) of the rendered image is where
`PinholeCamera.project` puts it (OpenCV convention). The EGL renderer (Mesa
software rendering when there is no GPU) is used when its plugin loads, else
TinyRenderer.
"""

from __future__ import annotations

import logging
import pkgutil
from dataclasses import dataclass

import numpy as np

from backend.geometry.camera import PinholeCamera
from backend.util.quiet_import import import_quietly, silenced_stdio

pybullet = import_quietly("pybullet")
log = logging.getLogger(__name__)

NEAR_M = 0.02
FAR_M = 12.0
# Optical frame (x right, y down, z forward) -> OpenGL camera frame (x right, y up, z backward).
_OPTICAL_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class Lights:
    direction: tuple[float, float, float] = (0.3, 0.2, 1.0)
    ambient: float = 0.6
    diffuse: float = 0.5
    specular: float = 0.15


def view_matrix(T_world_camera: np.ndarray) -> list[float]:
    """pybullet's view matrix (column-major 4x4) for a camera whose optical frame sits at this pose."""
    T_world_gl = np.asarray(T_world_camera, float) @ _OPTICAL_TO_GL
    return np.linalg.inv(T_world_gl).T.reshape(-1).tolist()


def projection_matrix(camera: PinholeCamera, near_m: float = NEAR_M, far_m: float = FAR_M) -> list[float]:
    """OpenGL projection (column-major) that reproduces the camera's intrinsics pixel for pixel."""
    w, h = camera.width_px, camera.height_px
    p = np.zeros((4, 4))
    p[0, 0] = 2 * camera.fx_px / w
    p[0, 2] = 1 - 2 * (camera.cx_px + 0.5) / w
    p[1, 1] = 2 * camera.fy_px / h
    p[1, 2] = 2 * (camera.cy_px + 0.5) / h - 1
    p[2, 2] = -(far_m + near_m) / (far_m - near_m)
    p[2, 3] = -2 * far_m * near_m / (far_m - near_m)
    p[3, 2] = -1.0
    return p.T.reshape(-1).tolist()


def load_egl(client: int) -> int | None:
    """Load the EGL renderer plugin into a client (before any body exists); None when unavailable."""
    loader = pkgutil.get_loader("eglRenderer")
    if loader is None:
        return None
    with silenced_stdio():
        plugin = pybullet.loadPlugin(loader.get_filename(), "_eglRendererPlugin", physicsClientId=client)
    if plugin < 0:
        log.info("pybullet's EGL renderer did not load; using TinyRenderer")
        return None
    return plugin


# pybullet's OpenGL renderer (EGL) lights the first two frames a client draws differently from every later one
# (up to 32 levels brighter in the lower half of a view; with or without shadows); from the third draw on, one
# view of one scene is the same image every time. Frames drawn by two clients agree only once both are past it.
WARM_UP_DRAWS = 2
_WARM_UP_CAMERA = PinholeCamera(16, 12, 10.0, 10.0, 8.0, 6.0)


def warm_up(client: int, lights: Lights, use_egl: bool) -> None:
    """Draw and drop the frames that a new client lights differently (call once its bodies exist)."""
    for _ in range(WARM_UP_DRAWS if use_egl else 0):
        with silenced_stdio():  # the EGL plugin names its GL vendor on stdout now and then
            render(client, _WARM_UP_CAMERA, np.eye(4), lights, use_egl=True)


def render(
    client: int,
    camera: PinholeCamera,
    T_world_camera: np.ndarray,
    lights: Lights,
    use_egl: bool,
    shadows: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """(RGB uint8 image, segmentation mask of body ids) seen by the camera."""
    renderer = pybullet.ER_BULLET_HARDWARE_OPENGL if use_egl else pybullet.ER_TINY_RENDERER
    _, _, rgba, _, segmentation = pybullet.getCameraImage(
        camera.width_px,
        camera.height_px,
        viewMatrix=view_matrix(T_world_camera),
        projectionMatrix=projection_matrix(camera),
        renderer=renderer,
        shadow=1 if shadows else 0,
        lightDirection=list(lights.direction),
        lightAmbientCoeff=lights.ambient,
        lightDiffuseCoeff=lights.diffuse,
        lightSpecularCoeff=lights.specular,
        physicsClientId=client,
    )
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(camera.height_px, camera.width_px, 4)[:, :, :3].copy()
    seg = np.asarray(segmentation, dtype=np.int32).reshape(camera.height_px, camera.width_px)
    return rgb, seg


def look_at(eye_m, target_m, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Pose of an optical frame (z forward, x right, y down) at `eye_m` looking at `target_m`."""
    eye, target = np.asarray(eye_m, float), np.asarray(target_m, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T
