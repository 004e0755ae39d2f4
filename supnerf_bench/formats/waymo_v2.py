"""Waymo Open Dataset v2 (Parquet) layout: schemas, enums, reading, range images, cameras.

A v2 dataset is ``<root>/<split>/<component>/<segment_context_name>.parquet``, one
file per component and segment. The column names are the dotted paths of the
protobuf fields that v1 stored, e.g. ``[LiDARBoxComponent].box.center.x``; keys
are ``key.segment_context_name``, ``key.frame_timestamp_micros`` and, per
component, ``key.camera_name``, ``key.laser_name`` or an object id.

Frames used here (Waymo's own):

* **Vehicle frame**: x forward, y left, z up, origin on the ground below the rear
  axle. ``world_from_vehicle`` poses are row-major 4x4 (16 doubles).
* **Waymo camera frame**: x forward (the optical axis), y left, z up. The toolkit
  works in the OpenCV camera frame (x right, y down, z forward); convert with
  :data:`OPENCV_FROM_WAYMO_CAMERA`, then project with
  :func:`supnerf_bench.geometry.project_points`.
* **Lidar boxes** live in the vehicle frame: ``size.x`` is the length, ``size.y`` the
  width, ``size.z`` the height, ``heading`` the yaw of the box's x axis about +z.

Range images follow ``waymo_open_dataset.utils.range_image_utils``: a ``[H, W, 4]``
float image (channels range, intensity, elongation, is_in_nlz) stored row-major;
row 0 is the *highest* beam, while the calibration lists the beam inclinations in
ascending order; column ``c`` looks along the vehicle-frame azimuth
``((W - c - 0.5) / W * 2 - 1) * pi`` (column 0 points backwards, azimuth falls
left to right), and the lidar-frame azimuth subtracts the yaw of the lidar
extrinsic. A pixel without a return has range -1.
"""

from __future__ import annotations

from enum import IntEnum
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from supnerf_bench.geometry import (
    box_corners,
    make_transform,
    rotation_about_z,
    transform_points,
)


class CameraName(IntEnum):
    """``key.camera_name`` values (``dataset.proto`` CameraName.Name)."""

    UNKNOWN = 0
    FRONT = 1
    FRONT_LEFT = 2
    FRONT_RIGHT = 3
    SIDE_LEFT = 4
    SIDE_RIGHT = 5


class LaserName(IntEnum):
    """``key.laser_name`` values (``dataset.proto`` LaserName.Name)."""

    UNKNOWN = 0
    TOP = 1
    FRONT = 2
    SIDE_LEFT = 3
    SIDE_RIGHT = 4
    REAR = 5


class BoxType(IntEnum):
    """Object types of lidar and camera boxes (``label.proto`` Label.Type)."""

    TYPE_UNKNOWN = 0
    TYPE_VEHICLE = 1
    TYPE_PEDESTRIAN = 2
    TYPE_SIGN = 3
    TYPE_CYCLIST = 4


class RollingShutterDirection(IntEnum):
    """``[CameraCalibrationComponent].rolling_shutter_direction`` values."""

    UNKNOWN = 0
    TOP_TO_BOTTOM = 1
    LEFT_TO_RIGHT = 2
    BOTTOM_TO_TOP = 3
    RIGHT_TO_LEFT = 4
    GLOBAL_SHUTTER = 5


class DifficultyLevel(IntEnum):
    """``difficulty_level.detection`` / ``.tracking`` values."""

    UNKNOWN = 0
    LEVEL_1 = 1
    LEVEL_2 = 2


# --------------------------------------------------------------------------- schemas

_STR = pa.string()
_I8 = pa.int8()
_I32 = pa.int32()
_I64 = pa.int64()
_F32 = pa.float32()
_F64 = pa.float64()
_TRANSFORM = pa.list_(pa.float64(), 16)
_RI_VALUES = pa.list_(pa.float32())
_RI_SHAPE = pa.list_(pa.int32(), 3)

_SEG = ("key.segment_context_name", _STR)
_TS = ("key.frame_timestamp_micros", _I64)
_CAM = ("key.camera_name", _I8)
_LASER = ("key.laser_name", _I8)


def _prefixed(prefix: str, fields: list[tuple[str, pa.DataType]]) -> list[tuple[str, pa.DataType]]:
    return [(f"[{prefix}].{name}", typ) for name, typ in fields]


def _range_image_fields() -> list[tuple[str, pa.DataType]]:
    return [
        ("range_image_return1.values", _RI_VALUES),
        ("range_image_return1.shape", _RI_SHAPE),
        ("range_image_return2.values", _RI_VALUES),
        ("range_image_return2.shape", _RI_SHAPE),
    ]


_COLUMNS: dict[str, list[tuple[str, pa.DataType]]] = {
    "camera_image": [_SEG, _TS, _CAM]
    + _prefixed(
        "CameraImageComponent",
        [
            ("image", pa.binary()),
            ("pose.transform", _TRANSFORM),
            ("velocity.linear_velocity.x", _F32),
            ("velocity.linear_velocity.y", _F32),
            ("velocity.linear_velocity.z", _F32),
            ("velocity.angular_velocity.x", _F64),
            ("velocity.angular_velocity.y", _F64),
            ("velocity.angular_velocity.z", _F64),
            ("pose_timestamp", _F64),
            ("rolling_shutter_params.shutter", _F64),
            ("rolling_shutter_params.camera_trigger_time", _F64),
            ("rolling_shutter_params.camera_readout_done_time", _F64),
        ],
    ),
    "camera_box": [_SEG, _TS, _CAM, ("key.camera_object_id", _STR)]
    + _prefixed(
        "CameraBoxComponent",
        [
            ("box.center.x", _F64),
            ("box.center.y", _F64),
            ("box.size.x", _F64),
            ("box.size.y", _F64),
            ("type", _I8),
            ("difficulty_level.detection", _I8),
            ("difficulty_level.tracking", _I8),
        ],
    ),
    "camera_calibration": [_SEG, _CAM]
    + _prefixed(
        "CameraCalibrationComponent",
        [
            ("intrinsic.f_u", _F64),
            ("intrinsic.f_v", _F64),
            ("intrinsic.c_u", _F64),
            ("intrinsic.c_v", _F64),
            ("intrinsic.k1", _F64),
            ("intrinsic.k2", _F64),
            ("intrinsic.p1", _F64),
            ("intrinsic.p2", _F64),
            ("intrinsic.k3", _F64),
            ("extrinsic.transform", _TRANSFORM),
            ("width", _I32),
            ("height", _I32),
            ("rolling_shutter_direction", _I8),
        ],
    ),
    "lidar_calibration": [_SEG, _LASER]
    + _prefixed(
        "LiDARCalibrationComponent",
        [
            ("extrinsic.transform", _TRANSFORM),
            ("beam_inclination.min", _F64),
            ("beam_inclination.max", _F64),
            ("beam_inclination.values", pa.list_(pa.float64())),
        ],
    ),
    "lidar_box": [_SEG, _TS, ("key.laser_object_id", _STR)]
    + _prefixed(
        "LiDARBoxComponent",
        [
            ("box.center.x", _F64),
            ("box.center.y", _F64),
            ("box.center.z", _F64),
            ("box.size.x", _F64),
            ("box.size.y", _F64),
            ("box.size.z", _F64),
            ("box.heading", _F64),
            ("type", _I8),
            ("num_lidar_points_in_box", _I64),
            ("num_top_lidar_points_in_box", _I64),
            ("speed.x", _F64),
            ("speed.y", _F64),
            ("speed.z", _F64),
            ("acceleration.x", _F64),
            ("acceleration.y", _F64),
            ("acceleration.z", _F64),
            ("difficulty_level.detection", _I8),
            ("difficulty_level.tracking", _I8),
        ],
    ),
    "projected_lidar_box": [_SEG, _TS, _CAM, ("key.laser_object_id", _STR)]
    + _prefixed(
        "ProjectedLiDARBoxComponent",
        [
            ("box.center.x", _F64),
            ("box.center.y", _F64),
            ("box.size.x", _F64),
            ("box.size.y", _F64),
            ("type", _I8),
        ],
    ),
    "camera_to_lidar_box_association": [
        _SEG,
        _TS,
        _CAM,
        ("key.camera_object_id", _STR),
        ("key.laser_object_id", _STR),
    ],
    "lidar": [_SEG, _TS, _LASER] + _prefixed("LiDARComponent", _range_image_fields()),
    "stats": [_SEG, _TS]
    + _prefixed(
        "StatsComponent",
        [
            ("time_of_day", _STR),
            ("location", _STR),
            ("weather", _STR),
            ("lidar_object_counts.types", pa.list_(pa.int8())),
            ("lidar_object_counts.counts", pa.list_(pa.int32())),
            ("camera_object_counts.types", pa.list_(pa.int8())),
            ("camera_object_counts.counts", pa.list_(pa.int32())),
        ],
    ),
    "vehicle_pose": [_SEG, _TS] + _prefixed("VehiclePoseComponent", [("world_from_vehicle.transform", _TRANSFORM)]),
}

SCHEMAS: dict[str, pa.Schema] = {
    name: pa.schema([pa.field(col, typ) for col, typ in cols]) for name, cols in _COLUMNS.items()
}
"""Explicit Arrow schema of each component this toolkit writes (and checks on read)."""

COMPONENTS: tuple[str, ...] = tuple(SCHEMAS)


def table_from_rows(component: str, rows: list[dict]) -> pa.Table:
    """A table of ``component`` from row dicts keyed by full column names, cast to its schema.

    Every column of the schema must be present in every row; extra keys raise, so a
    misspelt column name cannot slip through as a silently missing column.
    """
    schema = SCHEMAS[component]
    names = schema.names
    for i, row in enumerate(rows):
        if set(row) != set(names):
            missing = sorted(set(names) - set(row))
            extra = sorted(set(row) - set(names))
            raise ValueError(f"{component} row {i}: missing columns {missing}, unknown {extra}")
    return pa.table({n: [row[n] for row in rows] for n in names}, schema=schema)


def component_path(root: str | Path, split: str, component: str, segment: str) -> Path:
    """``<root>/<split>/<component>/<segment>.parquet``."""
    return Path(root) / split / component / f"{segment}.parquet"


def write_component(table: pa.Table, path: str | Path) -> Path:
    """Write a component table as Waymo's files are: list children named ``item``.

    pyarrow's default (Parquet-compliant nesting) renames list children to
    ``element``, which changes the Arrow type strings readers see, e.g.
    ``list<element: float>`` instead of Waymo's ``list<item: float>``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path, use_compliant_nested_type=False)
    return path


def read_component(root: str | Path, split: str, component: str, segment: str) -> pa.Table:
    """Read one component of one segment.

    Raises:
        FileNotFoundError: the file is missing; the message names the path.
    """
    path = component_path(root, split, component, segment)
    if not path.is_file():
        raise FileNotFoundError(f"Waymo v2 component {component!r} not found: {path}")
    return pq.read_table(path)


def list_segments(root: str | Path, split: str, component: str = "camera_image") -> list[str]:
    """Sorted segment names that have a file of ``component`` under ``<root>/<split>``."""
    folder = Path(root) / split / component
    return sorted(p.stem for p in folder.glob("*.parquet"))


def transform_from_list(values: list[float] | np.ndarray) -> np.ndarray:
    """``[4, 4]`` transform from Waymo's 16 row-major doubles."""
    return np.asarray(values, dtype=np.float64).reshape(4, 4)


def transform_to_list(T: np.ndarray) -> list[float]:
    """Waymo's 16 row-major doubles of a ``[4, 4]`` transform."""
    return [float(x) for x in np.asarray(T, dtype=np.float64).reshape(16)]


# --------------------------------------------------------------------------- cameras

OPENCV_FROM_WAYMO_CAMERA = np.array(
    [
        [0.0, -1.0, 0.0],
        [0.0, 0.0, -1.0],
        [1.0, 0.0, 0.0],
    ]
)
"""``[3, 3]`` rotation taking Waymo camera-frame points (x fwd, y left, z up) to OpenCV."""


def intrinsic_matrix(f_u: float, f_v: float, c_u: float, c_v: float) -> np.ndarray:
    """``[3, 3]`` pinhole ``K`` of Waymo's intrinsic (distortion is not modelled here)."""
    return np.array([[f_u, 0.0, c_u], [0.0, f_v, c_v], [0.0, 0.0, 1.0]])


def vehicle_from_opencv_camera(vehicle_from_camera: np.ndarray) -> np.ndarray:
    """``[4, 4]`` pose of the OpenCV camera frame from Waymo's ``extrinsic.transform``.

    Args:
        vehicle_from_camera: ``[4, 4]`` Waymo extrinsic (Waymo camera frame -> vehicle).
    """
    return np.asarray(vehicle_from_camera, dtype=np.float64) @ make_transform(OPENCV_FROM_WAYMO_CAMERA.T, np.zeros(3))


def waymo_camera_extrinsic(vehicle_from_opencv: np.ndarray) -> np.ndarray:
    """Waymo's ``[4, 4]`` camera extrinsic from an OpenCV-frame camera pose (inverse of above)."""
    return np.asarray(vehicle_from_opencv, dtype=np.float64) @ make_transform(OPENCV_FROM_WAYMO_CAMERA, np.zeros(3))


def camera_from_calibration_row(row: dict) -> tuple[np.ndarray, np.ndarray, int, int]:
    """``K [3, 3]``, ``vehicle_from_camera [4, 4]`` (OpenCV frame), width, height of a
    ``camera_calibration`` row (as from ``Table.to_pylist()``)."""
    p = "[CameraCalibrationComponent]."
    K = intrinsic_matrix(
        row[p + "intrinsic.f_u"],
        row[p + "intrinsic.f_v"],
        row[p + "intrinsic.c_u"],
        row[p + "intrinsic.c_v"],
    )
    extrinsic = transform_from_list(row[p + "extrinsic.transform"])
    return K, vehicle_from_opencv_camera(extrinsic), int(row[p + "width"]), int(row[p + "height"])


# --------------------------------------------------------------------------- boxes


def lidar_box_pose(cx: float, cy: float, cz: float, heading: float) -> np.ndarray:
    """``[4, 4]`` ``vehicle_from_object`` of a lidar box (object frame: x along the length)."""
    return make_transform(rotation_about_z(heading), [cx, cy, cz])


def lidar_box_wlh(size_x: float, size_y: float, size_z: float) -> np.ndarray:
    """``[3]`` toolkit ``wlh`` of a lidar box's size (``size.x`` is the length)."""
    return np.array([size_y, size_x, size_z], dtype=np.float64)


def lidar_box_corners(row: dict) -> np.ndarray:
    """``[8, 3]`` vehicle-frame corners of a ``lidar_box`` row, in nuScenes corner order."""
    p = "[LiDARBoxComponent].box."
    pose = lidar_box_pose(row[p + "center.x"], row[p + "center.y"], row[p + "center.z"], row[p + "heading"])
    wlh = lidar_box_wlh(row[p + "size.x"], row[p + "size.y"], row[p + "size.z"])
    return box_corners(wlh, pose[:3, :3], pose[:3, 3])


# --------------------------------------------------------------------------- range images

RANGE_IMAGE_CHANNELS = ("range", "intensity", "elongation", "is_in_nlz")
NO_RETURN = -1.0


def count_points_in_box(
    points: np.ndarray,
    centre: np.ndarray | tuple[float, float, float],
    size_xyz: tuple[float, float, float],
    heading: float,
) -> int:
    """Number of ``[N, 3]`` vehicle-frame points strictly inside a lidar box.

    The definition of Google's ``compute_num_points_in_box_3d`` (``num_lidar_points_in_box``):
    a point counts when it is inside on every axis of the box frame; points on a face do
    not. ``size_xyz`` is the box's ``size.x`` (length), ``size.y`` (width), ``size.z``.
    """
    if len(points) == 0:
        return 0
    c, s = np.cos(heading), np.sin(heading)
    d = np.asarray(points, dtype=np.float64) - np.asarray(centre, dtype=np.float64)
    # Into the box frame: rotate by -heading about z.
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
    half = np.asarray(size_xyz, dtype=np.float64) / 2
    return int(np.all(np.abs(local) < half, axis=1).sum())


def azimuth_correction(vehicle_from_lidar: np.ndarray) -> float:
    """Yaw of the lidar in the vehicle frame, ``atan2(R[1, 0], R[0, 0])``, radians."""
    R = np.asarray(vehicle_from_lidar, dtype=np.float64)
    return float(np.arctan2(R[1, 0], R[0, 0]))


def range_image_angles(
    inclinations: np.ndarray, width: int, vehicle_from_lidar: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Beam angles of a range image, in the lidar frame.

    Args:
        inclinations: ``[H]`` beam inclinations in radians, ascending (as calibrated).
        width: ``W`` columns.
        vehicle_from_lidar: ``[4, 4]`` lidar extrinsic.

    Returns:
        ``inclination [H]`` per row (row 0 the highest beam) and ``azimuth [W]`` per
        column, both radians in the lidar frame.
    """
    incl = np.asarray(inclinations, dtype=np.float64)[::-1]
    cols = np.arange(width, dtype=np.float64)
    azimuth = ((width - cols - 0.5) / width * 2.0 - 1.0) * np.pi
    return incl.copy(), azimuth - azimuth_correction(vehicle_from_lidar)


def range_image_to_points(range_image: np.ndarray, extrinsic: np.ndarray, inclinations: np.ndarray) -> np.ndarray:
    """Vehicle-frame points of the returns of a range image.

    Args:
        range_image: ``[H, W, C]`` with the range in channel 0 (or ``[H, W]`` ranges).
        extrinsic: ``[4, 4]`` ``vehicle_from_lidar``.
        inclinations: ``[H]`` beam inclinations in radians, ascending.

    Returns:
        ``[N, 3]`` points of the pixels with range > 0, in row-major pixel order.
    """
    ri = np.asarray(range_image)
    ranges = (ri[..., 0] if ri.ndim == 3 else ri).astype(np.float64)
    h, w = ranges.shape
    if len(inclinations) != h:
        raise ValueError(f"range image has {h} rows but {len(inclinations)} inclinations")
    incl, az = range_image_angles(inclinations, w, extrinsic)
    rows, cols = np.nonzero(ranges > 0)
    r, e, a = ranges[rows, cols], incl[rows], az[cols]
    pts = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=1) * r[:, None]
    return transform_points(np.asarray(extrinsic, dtype=np.float64), pts)


def encode_range_image(
    ranges: np.ndarray,
    intensity: np.ndarray | None = None,
    elongation: np.ndarray | None = None,
    in_nlz: np.ndarray | None = None,
) -> np.ndarray:
    """``[H, W, 4]`` float32 range image from per-pixel channels (rows in range-image order).

    Args:
        ranges: ``[H, W]`` metres, 0 or negative where there is no return.
        intensity, elongation: ``[H, W]`` (0 if None).
        in_nlz: ``[H, W]`` bool, pixel inside a no-label zone (Waymo stores 1 / -1).

    Pixels without a return get -1 in every channel.
    """
    ranges = np.asarray(ranges, dtype=np.float64)
    zeros = np.zeros_like(ranges)
    nlz = np.where(np.asarray(in_nlz, dtype=bool), 1.0, -1.0) if in_nlz is not None else -1 + zeros
    out = np.stack(
        [
            ranges,
            np.asarray(intensity, dtype=np.float64) if intensity is not None else zeros,
            np.asarray(elongation, dtype=np.float64) if elongation is not None else zeros,
            nlz,
        ],
        axis=-1,
    )
    out[ranges <= 0] = NO_RETURN
    return out.astype(np.float32)


def range_image_columns(range_image: np.ndarray | None, shape: tuple[int, int, int]) -> dict:
    """``values`` (flat row-major list) and ``shape`` of a range image; None: all no-return."""
    if range_image is None:
        range_image = np.full(shape, NO_RETURN, dtype=np.float32)
    ri = np.asarray(range_image, dtype=np.float32)
    return {"values": ri.ravel(), "shape": [int(s) for s in ri.shape]}


def range_image_from_columns(values: list[float] | np.ndarray, shape: list[int]) -> np.ndarray:
    """``[H, W, C]`` float32 range image from the stored ``values`` and ``shape``."""
    return np.asarray(values, dtype=np.float32).reshape([int(s) for s in shape])
