"""Turntables: ``N`` views around one object at its refined codes, rendered by the model's own renderer.

The virtual camera circles the object's up axis (object frame z) at an elevation of
:data:`ELEVATION_DEG`, starting at the front-left three-quarter view (azimuth :data:`START_AZIMUTH_DEG`
from the object's forward x axis) and looking at the box centre. Its intrinsics are those of a square
``size x size`` image with focal length ``size`` pixels (a 53-degree field of view); its distance puts
the ball of radius ``|wlh| / 2`` (everything the renderers sample) inside the view with a margin.

Renderers, unchanged: a toolkit model renders with :meth:`ObjectReconstructor.render_rays`
(:mod:`supnerf_bench.models.rendering`, its background colour, the run's sampling), a release
network with :func:`supnerf_bench.models.release.rendering.render_grid` (its sample depths without
jitter: the bin centres), as their runs render.

The views are written as one PNG strip (rows of :data:`STRIP_COLUMNS`) and an animated GIF (Pillow),
each frame with a thin bar along its bottom edge that shows the azimuth.
"""

from __future__ import annotations

import io

import numpy as np

ELEVATION_DEG = 20.0
START_AZIMUTH_DEG = 45.0
VIEW_SIZE = 96
FRAME_MS = 120
STRIP_COLUMNS = 12
# Rays per renderer call: bounds the decoder's activations (rays x samples x width floats).
RAY_CHUNK = 2048


def orbit_poses(n: int, radius: float, size: int = VIEW_SIZE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Object-to-camera poses of ``n`` views around an object whose renderers sample the ball ``radius``.

    Returns:
        ``R_o2c [n, 3, 3]``, ``T_o2c [n, 3]`` (metres; OpenCV camera: x right, y down, z forward) and
        ``K [3, 3]`` of a ``size x size`` image (principal point at its centre).
    """
    focal = float(size)
    half_fov = np.arctan(0.5 * size / focal)
    distance = 1.1 * radius / np.sin(half_fov)
    el = np.radians(ELEVATION_DEG)
    R, T = [], []
    for k in range(n):
        az = np.radians(START_AZIMUTH_DEG + 360.0 * k / n)
        centre = distance * np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)])
        forward = -centre / np.linalg.norm(centre)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        R_c2o = np.stack([right, down, forward], axis=1)  # columns: camera axes in the object frame
        R.append(R_c2o.T)
        T.append(-R_c2o.T @ centre)
    K = np.array([[focal, 0.0, size / 2.0], [0.0, focal, size / 2.0], [0.0, 0.0, 1.0]])
    return np.stack(R), np.stack(T), K


def render_turntable(
    model, protocol, shape_code, texture_code, wlh, n: int, size: int = VIEW_SIZE, sampling: str = "sphere"
) -> np.ndarray:
    """``n`` views ``[n, size, size, 3]`` in [0, 1] around one object (module docstring), rendered by
    ``protocol``'s network (:meth:`~supnerf_bench.protocols.base.Protocol.render_views`)."""
    radius = 0.5 * float(np.linalg.norm(np.asarray(wlh, dtype=np.float64)))
    R, T, K = orbit_poses(n, radius, size)
    return protocol.render_views(model, (shape_code, texture_code), wlh, (R, T, K, size), sampling=sampling)


def _frames(views: np.ndarray) -> list[np.ndarray]:
    """uint8 frames ``[size, size, 3]`` with the azimuth bar (also keeps identical views distinct frames)."""
    n, size = views.shape[0], views.shape[1]
    frames = []
    for k in range(n):
        img = np.round(views[k] * 255).astype(np.uint8)
        img[-2:, :] = 255
        img[-2:, : max(1, round(size * (k + 1) / n))] = (40, 90, 200)
        frames.append(img)
    return frames


def write_turntable(views: np.ndarray) -> dict[str, bytes]:
    """``{"turntable.png": strip, "turntable.gif": animation}`` of ``views [n, size, size, 3]`` in [0, 1]."""
    from PIL import Image

    frames = _frames(views)
    n, size = len(frames), frames[0].shape[0]
    cols = min(n, STRIP_COLUMNS)
    rows = -(-n // cols)
    strip = np.full((rows * size, cols * size, 3), 255, dtype=np.uint8)
    for k, f in enumerate(frames):
        r, c = divmod(k, cols)
        strip[r * size : (r + 1) * size, c * size : (c + 1) * size] = f
    png, gif = io.BytesIO(), io.BytesIO()
    Image.fromarray(strip).save(png, format="PNG")
    images = [Image.fromarray(f) for f in frames]
    images[0].save(gif, format="GIF", save_all=True, append_images=images[1:], duration=FRAME_MS, loop=0)
    return {"turntable.png": png.getvalue(), "turntable.gif": gif.getvalue()}
