"""The box-prior method's geometry: pure NumPy, one object at a time, in the toolkit's conventions.

Conventions are those of :mod:`supnerf_bench.geometry`: OpenCV camera frame (x right, y down, z
forward), nuScenes box frame (x along the length, y to the left, z up, origin at the box centre),
``wlh = (width, length, height)``, object-to-camera poses ``p_cam = R @ p_obj + T`` and pixel
``(0, 0)`` at the top-left corner of the top-left pixel (a 2D box's extent is continuous, as the
object table's ``box2d_mask`` is).

Three functions make the method:

* :func:`facing_rotation`: the rotation of a car whose front faces the camera along the ray of a pixel,
  standing upright on a ground plane seen by a level camera;
* :func:`place_box`: the translation that makes a box of known size and rotation project onto a 2D
  box (its height in pixels fixes the depth, its centre the bearing);
* :func:`ray_box_depth`: the z-depth at which pixel rays first meet the box (ray-box intersection).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from supnerf_bench.geometry import box_corners

# The ground's up direction in the camera frame of a level camera (y points down).
CAMERA_UP = np.array([0.0, -1.0, 0.0])


def pixel_rays(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``[N, 3]`` camera-frame ray directions with z = 1 of the pixels ``uv [N, 2]``: a point at parameter
    ``t`` along one is at z-depth ``t``."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    hom = np.concatenate([uv, np.ones((len(uv), 1))], axis=1)
    return hom @ np.linalg.inv(np.asarray(K, dtype=np.float64).reshape(3, 3)).T


def facing_rotation(ray: np.ndarray, up: np.ndarray = CAMERA_UP) -> np.ndarray:
    """``[3, 3]`` object-to-camera rotation of an upright box whose front (+x) faces the camera.

    ``ray [3]``: the direction from the camera to the box centre. The box's z axis is ``up``; its x
    axis is the horizontal part of ``-ray`` (towards the camera); y completes a right-handed frame.
    A ray along ``up`` has no horizontal part: the box then faces along the camera's -z.
    """
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    ray = np.asarray(ray, dtype=np.float64)
    horizontal = ray - (ray @ up) * up
    norm = np.linalg.norm(horizontal)
    x = -horizontal / norm if norm > 1e-9 else np.array([0.0, 0.0, -1.0])
    y = np.cross(up, x)
    return np.stack([x, y, up], axis=1)


@dataclass(frozen=True)
class Placement:
    """One box placed from its 2D box: ``R [3, 3]``, ``T [3]`` (metres), the solver's ``steps`` and the
    projected box's ``residual_px`` (the largest gap between its extent's height and centre and the
    2D box's, in pixels: 0 when the box fits exactly)."""

    R: np.ndarray
    T: np.ndarray
    steps: int
    residual_px: float


def projected_extent(wlh: np.ndarray, R: np.ndarray, T: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``[4]`` ``x0, y0, x1, y1`` of the box ``(wlh, R, T)`` projected with ``K`` (its eight corners'
    extent; every corner must lie in front of the camera)."""
    corners = box_corners(wlh, R, T)
    hom = corners @ np.asarray(K, dtype=np.float64).reshape(3, 3).T
    uv = hom[:, :2] / hom[:, 2:3]
    return np.concatenate([uv.min(axis=0), uv.max(axis=0)])


def place_box(
    box2d: np.ndarray,
    wlh: np.ndarray,
    K: np.ndarray,
    R: np.ndarray | None = None,
    depth_scale: float = 1.0,
    steps: int = 30,
    tol_px: float = 1e-6,
) -> Placement:
    """The pose of a box of size ``wlh [3]`` whose projection with ``K [3, 3]`` spans ``box2d [4]``.

    The depth starts at the pinhole estimate ``Z = f_y * h / (y1 - y0)`` (the box's height in metres
    against its height in pixels) on the ray through the 2D box's centre. Then, with the rotation
    ``R`` (or, where it is None, :func:`facing_rotation` of the current ray), each step projects the
    box, moves the ray by the gap between the projected and the observed centres, and solves for the
    depth at which the projected height equals the observed one. Only the height and the centre are
    matched: the width depends on the yaw, which the method does not know.

    The projected height is ``f h' / (Z - d)`` while the same corners bound it (``h'`` and ``d``: the
    vertical size and depth offset of the extreme corners), so its inverse is linear in ``Z``: the
    secant step on ``1 / height`` is exact from the second step on, and the first (a ratio step)
    already shrinks the depth's error by ``d / (Z - d)``. Steps stop when the residual is below
    ``tol_px``. Finally ``T`` is scaled by ``depth_scale`` (the fitted prior; 1: none), which moves
    the box along its ray and keeps its image position.
    """
    x0, y0, x1, y1 = (float(v) for v in np.asarray(box2d, dtype=np.float64).reshape(4))
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    wlh = np.asarray(wlh, dtype=np.float64).reshape(3)
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"2D box {[x0, y0, x1, y1]}: empty (x1 <= x0 or y1 <= y0)")
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    height = y1 - y0
    # Every corner stays in front of the camera: the centre is kept beyond the box's half diagonal.
    z_min = 0.5 * float(np.linalg.norm(wlh)) + 0.1
    z = max(K[1, 1] * wlh[2] / height, z_min)
    pixel = centre.copy()
    residual, step = np.inf, 0
    previous: tuple[float, float] | None = None  # (depth, 1 / projected height) of the step before
    for step in range(1, steps + 1):
        ray = pixel_rays(pixel, K)[0]
        rot = facing_rotation(ray) if R is None else np.asarray(R, dtype=np.float64).reshape(3, 3)
        extent = projected_extent(wlh, rot, z * ray, K)
        got_height = extent[3] - extent[1]
        got_centre = (extent[:2] + extent[2:]) / 2
        residual = max(abs(got_height - height), float(np.abs(got_centre - centre).max()))
        if residual <= tol_px:
            break
        inverse = 1.0 / got_height
        if previous is not None and abs(inverse - previous[1]) > 1e-15:
            new_z = z + (1.0 / height - inverse) * (z - previous[0]) / (inverse - previous[1])
        else:
            new_z = z * got_height / height
        previous = (z, inverse)
        # A step never more than doubles or halves the depth (a change of the bounding corners between two
        # steps bends the secant), nor brings a corner behind the camera.
        z = max(min(max(new_z, z / 2), 2 * z), z_min)
        pixel = pixel + (centre - got_centre)
    ray = pixel_rays(pixel, K)[0]
    rot = facing_rotation(ray) if R is None else np.asarray(R, dtype=np.float64).reshape(3, 3)
    return Placement(R=rot, T=depth_scale * z * ray, steps=step, residual_px=float(residual))


def ray_box_depth(
    uv: np.ndarray, K: np.ndarray, wlh: np.ndarray, R: np.ndarray, T: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Where the rays of the pixels ``uv [N, 2]`` first meet the box ``(wlh, R, T)`` (slab test).

    Returns ``depth [N]``, the camera z-depth of the entry point (the box's visible face; NaN where the
    ray misses the box or the camera is inside it) and ``hit [N]`` bool.
    """
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    T = np.asarray(T, dtype=np.float64).reshape(3)
    half = np.array([wlh[1], wlh[0], wlh[2]], dtype=np.float64) / 2  # object x, y, z: length, width, height
    origin = -R.T @ T  # the camera centre in the object frame
    d = pixel_rays(uv, K) @ R  # each ray in the object frame (R^T d), still with camera z = 1
    # A ray parallel to a slab never crosses it: a tiny direction gives the infinite parameters that
    # make the slab test decide by the origin alone.
    d = np.where(np.abs(d) < 1e-12, 1e-12, d)
    t1, t2 = (-half - origin) / d, (half - origin) / d
    t_near = np.minimum(t1, t2).max(axis=1)
    t_far = np.maximum(t1, t2).min(axis=1)
    hit = (t_near <= t_far) & (t_near > 0)
    return np.where(hit, t_near, np.nan), hit
