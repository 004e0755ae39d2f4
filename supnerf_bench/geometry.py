"""Pose conventions and the one projection function of the toolkit.

Conventions (used everywhere in the package):

* **Camera frame** (OpenCV): x right, y down, z forward; pixel ``(u, v)`` with
  ``u`` to the right and ``v`` down, ``(0, 0)`` the top-left corner of the
  top-left pixel's *corner*; a pixel centre sits at ``(i + 0.5, j + 0.5)``.
* **Object (box) frame** (nuScenes box convention): origin at the box centre,
  x along the length (towards the front of the car), y along the width (to the
  car's left), z up. A box has size ``wlh = (width, length, height)``.
* **Poses** are object-to-camera: ``p_cam = R_o2c @ p_obj + T_o2c``. ``T_o2c``
  is the box centre in the camera frame, in metres.
* 4x4 transforms are named ``<to>_from_<from>``, e.g. ``world_from_ego``.
* Quaternions are ``(w, x, y, z)`` as in nuScenes and pyquaternion.
"""

from __future__ import annotations

import numpy as np

# Corner order of nuScenes' ``Box.corners()``: the four front corners (x = +l/2)
# first, then the four rear ones; within each, top-left, top-right... as below.
_CORNER_SIGNS = np.array(
    [
        [1, 1, 1],
        [1, -1, 1],
        [1, -1, -1],
        [1, 1, -1],
        [-1, 1, 1],
        [-1, -1, 1],
        [-1, -1, -1],
        [-1, 1, -1],
    ],
    dtype=np.float64,
)


def box_corners(wlh: np.ndarray, R: np.ndarray | None = None, T: np.ndarray | None = None) -> np.ndarray:
    """Corners of a box, in nuScenes' ``Box.corners()`` order.

    Args:
        wlh: ``[3]`` width, length, height in metres.
        R: ``[3, 3]`` rotation from the box frame to the target frame (identity if None).
        T: ``[3]`` box centre in the target frame (origin if None).

    Returns:
        ``[8, 3]`` corners in the target frame.
    """
    w, l, h = np.asarray(wlh, dtype=np.float64)
    corners = _CORNER_SIGNS * np.array([l / 2.0, w / 2.0, h / 2.0])
    if R is not None:
        corners = corners @ np.asarray(R, dtype=np.float64).T
    if T is not None:
        corners = corners + np.asarray(T, dtype=np.float64)
    return corners


def project_points(points_cam: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of camera-frame points.

    Args:
        points_cam: ``[N, 3]`` points in the camera frame (metres).
        K: ``[3, 3]`` intrinsics.

    Returns:
        ``uv [N, 2]`` pixel coordinates and ``z [N]`` camera z-depth. Points with
        ``z <= 0`` get ``uv = nan``.
    """
    pts = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    z = pts[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        hom = pts @ np.asarray(K, dtype=np.float64).T
        uv = hom[:, :2] / hom[:, 2:3]
    uv[z <= 0] = np.nan
    return uv, z


def projected_box_extent(corners_uv: np.ndarray) -> np.ndarray:
    """``[4]`` extent ``x0, y0, x1, y1`` of ``[8, 2]`` projected corners."""
    return np.concatenate([corners_uv.min(axis=0), corners_uv.max(axis=0)])


def rotation_about_z(angle: float) -> np.ndarray:
    """``[3, 3]`` rotation by ``angle`` radians about +z (counter-clockwise seen from above)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_about_y(angle: float) -> np.ndarray:
    """``[3, 3]`` rotation by ``angle`` radians about +y."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_about_x(angle: float) -> np.ndarray:
    """``[3, 3]`` rotation by ``angle`` radians about +x."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``[4, 4]`` homogeneous transform from rotation ``[3, 3]`` and translation ``[3]``."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid ``[4, 4]`` transform."""
    R, t = T[:3, :3], T[:3, 3]
    return make_transform(R.T, -R.T @ t)


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a ``[4, 4]`` transform to ``[N, 3]`` points."""
    return np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def transform_points_in_front(T: np.ndarray, points: np.ndarray, min_depth: float) -> np.ndarray:
    """``transform_points(T, points)`` rows whose camera z is above ``min_depth``: ``[M, 3]``.

    Only the points that may be in front (z from one row of ``T``, with a 1e-6 m allowance for its
    rounding) are transformed in full, then the exact test runs on their full transform: the same rows
    and values as filtering the whole sweep's transform, for the cost of the points in front.
    """
    points = np.asarray(points, dtype=np.float64)
    z = points @ T[2, :3] + T[2, 3]
    out = transform_points(T, points[z > min_depth - 1e-6])
    return out[out[:, 2] > min_depth]


def pose_in_frame(new_from_old: np.ndarray, R: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A box pose moved into another frame.

    Args:
        new_from_old: ``[4, 4]`` rigid transform from the frame of the pose to the new frame
            (e.g. ``world_from_camera`` takes an object-to-camera pose to object-to-world).
        R: ``[3, 3]`` rotation from the box frame to the old frame.
        T: ``[3]`` box centre in the old frame.

    Returns:
        ``R [3, 3]`` and ``T [3]`` of the same box in the new frame.
    """
    M = np.asarray(new_from_old, dtype=np.float64)
    return M[:3, :3] @ np.asarray(R, dtype=np.float64), M[:3, :3] @ np.asarray(T, dtype=np.float64) + M[:3, 3]


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """``[3, 3]`` rotation of a unit quaternion ``(w, x, y, z)``."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` of a ``[3, 3]`` rotation."""
    R = np.asarray(R, dtype=np.float64)
    trace = np.trace(R)
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def camera_rotation_from_yaw(yaw: float, pitch: float = 0.0) -> np.ndarray:
    """``[3, 3]`` rotation from an OpenCV camera frame to a z-up vehicle frame.

    The camera looks along vehicle heading ``yaw`` (radians, 0 = vehicle +x,
    counter-clockwise positive), tilted down by ``pitch`` radians.
    """
    forward = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), -np.sin(pitch)])
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    down = np.cross(forward, right)
    return np.stack([right, down, forward], axis=1)


def intrinsics_problem(K: np.ndarray) -> str | None:
    """Why ``K [3, 3]`` cannot be a pinhole camera's intrinsics, or None when it can.

    A focal length of 0 (or a NaN/inf entry) projects every point to one pixel (or to NaN), so
    that all of the camera's views would vanish under the ordinary rules instead of being
    named as a bad record. ``fx`` and ``fy`` must be positive and every entry finite.
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        return f"intrinsics of shape {list(K.shape)}, expected 3x3"
    if not np.all(np.isfinite(K)):
        return "intrinsics are not finite (NaN or inf)"
    fx, fy = float(K[0, 0]), float(K[1, 1])
    if fx <= 0 or fy <= 0:
        return f"focal length fx={fx:g}, fy={fy:g}: both must be positive"
    return None
