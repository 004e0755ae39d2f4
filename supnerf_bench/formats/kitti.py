"""The KITTI object format: calibration, labels and velodyne scans, and their pose conventions.

Frames of the KITTI object benchmark (``training/calib/*.txt``):

* **velodyne**: x forward, y left, z up.
* **camera 0** (the reference grey camera): ``x_cam0 = Tr_velo_to_cam @ [x_velo, 1]``, OpenCV
  axes (x right, y down, z forward).
* **rectified camera 0** ("rect"): ``x_rect = R0_rect @ x_cam0``. Labels live in this frame.
* **camera i** (``P0..P3`` project rect points into image i): ``P_i = K_i [I | t_i]``, so image
  i's own pinhole frame has the rect axes and its origin at ``-t_i`` in rect coordinates:
  ``x_cam_i = x_rect + t_i`` with ``t_i = K_i^-1 P_i[:, 3]`` (:func:`camera_offset`). For
  image 2 (the left colour camera) ``t_2`` is about 6 cm along x.

Labels (``training/label_2/*.txt``): one object per line, 15 fields (16 with a detection score)::

    type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y [score]

``x y z`` is the bottom centre of the box in the rect frame, ``h w l`` its height, width and
length, ``rotation_y`` the rotation about the rect y axis (down) with 0 meaning the object's
front points along rect +x, and ``alpha = rotation_y - atan2(x, z)`` the observation angle.
The toolkit's object frame (see :mod:`supnerf_bench.geometry`) is x forward (length), y left
(width), z up, origin at the box centre; :func:`label_to_pose` and :func:`pose_to_label_fields`
convert between the two.

Bounding boxes ``x1 y1 x2 y2`` are written in the toolkit's continuous pixel coordinates: a
box tight around pixel columns ``i0..i1`` spans ``x1 = i0`` to ``x2 = i1 + 1``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

CALIB_KEYS = ("P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo")
# KITTI's tracking and raw-data calib files spell some keys differently.
_CALIB_ALIASES = {
    "R_rect": "R0_rect",
    "Tr_velo_cam": "Tr_velo_to_cam",
    "Tr_imu_velo": "Tr_imu_to_velo",
}
_CALIB_SHAPES = {k: (3, 3) if k == "R0_rect" else (3, 4) for k in CALIB_KEYS}


@dataclass(frozen=True)
class KittiCalib:
    """One ``calib/*.txt`` file.

    Attributes:
        P0, P1, P2, P3: ``[3, 4]`` projection of rect-frame points into image 0..3.
        R0_rect: ``[3, 3]`` rotation from camera 0 to the rectified camera 0 frame.
        Tr_velo_to_cam: ``[3, 4]`` rigid transform from the velodyne to camera 0.
        Tr_imu_to_velo: ``[3, 4]`` rigid transform from the IMU to the velodyne.
    """

    P0: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    P3: np.ndarray
    R0_rect: np.ndarray
    Tr_velo_to_cam: np.ndarray
    Tr_imu_to_velo: np.ndarray

    def projection(self, camera: int) -> np.ndarray:
        """``[3, 4]`` projection matrix ``P<camera>``."""
        return getattr(self, f"P{camera}")

    def rect_from_velo(self) -> np.ndarray:
        """``[4, 4]`` transform from velodyne to rect coordinates: ``R0_rect @ Tr_velo_to_cam``."""
        return _homogeneous(self.R0_rect) @ _homogeneous(self.Tr_velo_to_cam)

    def K(self, camera: int = 2) -> np.ndarray:
        """``[3, 3]`` intrinsics of image ``camera`` (the left 3x3 block of its ``P``)."""
        return self.projection(camera)[:, :3].copy()

    def cam_from_rect(self, camera: int = 2) -> np.ndarray:
        """``[4, 4]`` transform from rect coordinates to camera ``camera``'s pinhole frame."""
        T = np.eye(4)
        T[:3, 3] = camera_offset(self.projection(camera))
        return T


def _homogeneous(M: np.ndarray) -> np.ndarray:
    """``[4, 4]`` of a ``[3, 3]`` rotation or a ``[3, 4]`` rigid transform."""
    T = np.eye(4)
    T[:3, : M.shape[1]] = M
    return T


def camera_offset(P: np.ndarray) -> np.ndarray:
    """``[3]`` offset ``t`` with ``P = K [I | t]``: a rect point is at ``x_rect + t`` in P's camera.

    With this offset, ``project_points(x_rect + t, P[:, :3])`` equals ``P @ [x_rect, 1]``.
    """
    P = np.asarray(P, dtype=np.float64)
    return np.linalg.solve(P[:, :3], P[:, 3])


def _parse_floats(fields: list[str], where: str) -> list[float]:
    try:
        return [float(f) for f in fields]
    except ValueError as exc:
        raise ValueError(f"{where}: not a number: {exc}") from exc


def read_calib(path: str | Path) -> KittiCalib:
    """Read a KITTI object ``calib/*.txt`` file; a malformed or missing entry raises ``ValueError``."""
    path = Path(path)
    values: dict[str, np.ndarray] = {}
    with open(path) as fh:
        for lineno, line in enumerate(fh, start=1):
            if not line.strip():
                continue
            key, sep, rest = line.partition(":")
            where = f"{path}:{lineno}"
            if not sep:
                raise ValueError(f"{where}: expected 'KEY: values', got {line.strip()[:60]!r}")
            key = _CALIB_ALIASES.get(key.strip(), key.strip())
            if key not in _CALIB_SHAPES:
                continue  # tolerate extra matrices, as the devkit does
            shape = _CALIB_SHAPES[key]
            numbers = _parse_floats(rest.split(), where)
            if len(numbers) != shape[0] * shape[1]:
                raise ValueError(f"{where}: {key} needs {shape[0] * shape[1]} numbers, got {len(numbers)}")
            values[key] = np.array(numbers, dtype=np.float64).reshape(shape)
    missing = [k for k in CALIB_KEYS if k not in values]
    if missing:
        raise ValueError(f"{path}: calib file lacks {missing}")
    return KittiCalib(**values)


def write_calib(path: str | Path, calib: KittiCalib) -> None:
    """Write ``calib`` in KITTI's layout: ``KEY: `` then the row-major numbers in ``%.12e``."""
    lines = []
    for key in CALIB_KEYS:
        M = np.asarray(getattr(calib, key), dtype=np.float64)
        if M.shape != _CALIB_SHAPES[key]:
            raise ValueError(f"{path}: {key} has shape {M.shape}, expected {_CALIB_SHAPES[key]}")
        lines.append(f"{key}: " + " ".join(f"{v:.12e}" for v in M.ravel()))
    Path(path).write_text("\n".join(lines) + "\n\n")


@dataclass(frozen=True)
class KittiLabel:
    """One line of a ``label_2/*.txt`` file.

    Attributes:
        type: ``Car``, ``Van``, ``Truck``, ``Pedestrian``, ``Cyclist``, ``DontCare``, ...
        truncated: share of the object outside the image, in [0, 1].
        occluded: 0 fully visible, 1 partly occluded, 2 largely occluded, 3 unknown.
        alpha: observation angle in radians, ``rotation_y - atan2(x, z)`` wrapped to [-pi, pi].
        bbox: ``(x1, y1, x2, y2)`` 2D box in image pixels.
        dimensions: ``(h, w, l)`` metres.
        location: ``(x, y, z)`` bottom centre of the box in the rect frame, metres.
        rotation_y: radians about rect y, in [-pi, pi].
        score: detection confidence (results files only), else ``None``.
    """

    type: str
    truncated: float
    occluded: int
    alpha: float
    bbox: tuple[float, float, float, float]
    dimensions: tuple[float, float, float]
    location: tuple[float, float, float]
    rotation_y: float
    score: float | None = None


def parse_label_line(line: str, where: str) -> KittiLabel:
    fields = line.split()
    if len(fields) not in (15, 16):
        raise ValueError(f"{where}: expected 15 fields (16 with a score), got {len(fields)}")
    nums = _parse_floats(fields[1:], where)
    occluded = nums[1]
    if not float(occluded).is_integer():
        raise ValueError(f"{where}: occluded must be an integer, got {fields[2]!r}")
    return KittiLabel(
        type=fields[0],
        truncated=nums[0],
        occluded=int(occluded),
        alpha=nums[2],
        bbox=(nums[3], nums[4], nums[5], nums[6]),
        dimensions=(nums[7], nums[8], nums[9]),
        location=(nums[10], nums[11], nums[12]),
        rotation_y=nums[13],
        score=nums[14] if len(nums) == 15 else None,
    )


def read_labels(path: str | Path) -> list[KittiLabel]:
    """Read a ``label_2/*.txt`` file (an empty file has no objects).

    A line without 15 or 16 fields, or with a non-numeric field, raises ``ValueError``
    naming the file and the 1-based line number.
    """
    path = Path(path)
    labels = []
    with open(path) as fh:
        for lineno, line in enumerate(fh, start=1):
            if line.strip():
                labels.append(parse_label_line(line, f"{path}:{lineno}"))
    return labels


def format_label(label: KittiLabel) -> str:
    """One label line, with KITTI's 2 decimals (occluded as an integer), no newline."""
    nums = [
        label.alpha,
        *label.bbox,
        *label.dimensions,
        *label.location,
        label.rotation_y,
    ]
    parts = [label.type, f"{label.truncated:.2f}", str(int(label.occluded))]
    parts += [f"{v:.2f}" for v in nums]
    if label.score is not None:
        parts.append(f"{label.score:.4f}")
    # Rounding tiny negatives gives "-0.00"; KITTI writes "0.00".
    return " ".join("0.00" if p == "-0.00" else p for p in parts)


def write_labels(path: str | Path, labels: list[KittiLabel]) -> None:
    """Write a ``label_2/*.txt`` file, one line per label (an empty list gives an empty file)."""
    Path(path).write_text("".join(format_label(lab) + "\n" for lab in labels))


def read_velodyne(path: str | Path) -> np.ndarray:
    """``[N, 4]`` float32 ``x, y, z, reflectance`` of a ``velodyne/*.bin`` scan (velodyne frame)."""
    path = Path(path)
    raw = np.fromfile(path, dtype=np.float32)
    if raw.size % 4:
        raise ValueError(f"{path}: {raw.size} floats is not a whole number of (x, y, z, r) points")
    return raw.reshape(-1, 4)


def write_velodyne(path: str | Path, points: np.ndarray) -> None:
    """Write ``[N, 4]`` ``x, y, z, reflectance`` points as KITTI's raw little-endian float32."""
    pts = np.ascontiguousarray(points, dtype="<f4")
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise ValueError(f"{path}: velodyne points must be [N, 4], got {pts.shape}")
    pts.tofile(Path(path))


def wrap_angle(angle: float) -> float:
    """``angle`` wrapped to [-pi, pi)."""
    return float((angle + math.pi) % (2.0 * math.pi) - math.pi)


def alpha_from_rotation_y(rotation_y: float, x: float, z: float) -> float:
    """KITTI observation angle of an object at rect ``(x, z)`` with yaw ``rotation_y``."""
    return wrap_angle(rotation_y - math.atan2(x, z))


def rotation_from_rotation_y(rotation_y: float) -> np.ndarray:
    """``[3, 3]`` rotation from the toolkit's object frame to the rect frame.

    Columns are the object's forward ``(cos ry, 0, -sin ry)``, left ``(sin ry, 0, cos ry)``
    and up ``(0, -1, 0)`` axes in rect coordinates.
    """
    c, s = math.cos(rotation_y), math.sin(rotation_y)
    return np.array([[c, s, 0.0], [0.0, 0.0, -1.0], [-s, c, 0.0]])


def label_to_pose(label: KittiLabel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose of a label in the toolkit's object convention, in the rect frame.

    Returns:
        ``R_o2c [3, 3]`` (object to rect), ``T_o2c [3]`` box centre in rect coordinates
        (the bottom centre raised by ``h / 2``, i.e. ``y - h / 2`` since rect y points down),
        ``wlh [3]``. For image i's own camera frame add :func:`camera_offset` of ``P_i``
        to ``T_o2c``.
    """
    h, w, l = label.dimensions
    x, y, z = label.location
    R = rotation_from_rotation_y(label.rotation_y)
    T = np.array([x, y - h / 2.0, z], dtype=np.float64)
    return R, T, np.array([w, l, h], dtype=np.float64)


def pose_to_label_fields(
    R_o2c: np.ndarray, T_o2c: np.ndarray, wlh: np.ndarray
) -> tuple[tuple[float, float, float], tuple[float, float, float], float, float]:
    """Label fields of a rect-frame pose (the inverse of :func:`label_to_pose`).

    Args:
        R_o2c: ``[3, 3]`` object to rect rotation. KITTI keeps only the yaw about rect y:
            ``rotation_y`` is the heading of the object's forward axis projected on the
            rect x-z plane; any roll or pitch is dropped.
        T_o2c: ``[3]`` box centre in rect coordinates.
        wlh: ``[3]`` width, length, height.

    Returns:
        ``dimensions (h, w, l)``, ``location (x, y, z)`` bottom centre, ``rotation_y``,
        ``alpha``.
    """
    R = np.asarray(R_o2c, dtype=np.float64)
    T = np.asarray(T_o2c, dtype=np.float64)
    w, l, h = (float(v) for v in wlh)
    forward = R[:, 0]
    rotation_y = wrap_angle(math.atan2(-forward[2], forward[0]))
    location = (float(T[0]), float(T[1] + h / 2.0), float(T[2]))
    alpha = alpha_from_rotation_y(rotation_y, location[0], location[2])
    return (h, w, l), location, rotation_y, alpha
