"""Waymo Open Dataset v2 builder: segments of a split -> object views -> rows (one shard per segment).

A unit is one segment (``<root>/<split>/<component>/<segment>.parquet``). Each camera
image is paired with every ``lidar_box`` of its frame; a box's pose in the OpenCV
camera frame comes from the box (vehicle frame) and the camera's calibration. Lidar
points are the TOP lidar's return-1 range image of the frame, decoded to the vehicle
frame. Image keys (masks table, ``image_path``) are ``"<segment>/<timestamp>/<camera int>"``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import pyarrow as pa

from supnerf_bench.curation.masks_index import MasksIndex
from supnerf_bench.curation.recipe import Recipe
from supnerf_bench.curation.views import (
    CurationError,
    ImageMasks,
    ObjectView,
    UnitResult,
    build_row,
    early_failed_rule,
    select_view,
)
from supnerf_bench.datasets import waymo as waymo_dataset
from supnerf_bench.datasets.waymo import image_key
from supnerf_bench.fileio import image_truncation
from supnerf_bench.formats.waymo_v2 import (
    BoxType,
    CameraName,
    LaserName,
    camera_from_calibration_row,
    component_path,
    lidar_box_pose,
    lidar_box_wlh,
    range_image_from_columns,
    range_image_to_points,
    transform_from_list,
)
from supnerf_bench.geometry import (
    box_corners,
    intrinsics_problem,
    invert_transform,
    project_points,
    transform_points_in_front,
)

# "Car-sized" (SPEC 4.1): TYPE_VEHICLE also labels trucks and buses, which the paper's
# car model cannot represent; a vehicle box counts as a car only within these sizes.

# Corners nearer than this are "behind" (as nuScenes' box_in_image: 0.1 m in front).
MIN_CORNER_DEPTH = 0.1
# Lidar points nearer than this are dropped before projection (the nuScenes devkit's min_dist).
MIN_LIDAR_DEPTH = 1.0

_BOX = "[LiDARBoxComponent]."
_LCAL = "[LiDARCalibrationComponent]."
_LID = "[LiDARComponent]."
_STATS = "[StatsComponent]."
# The key columns and image column prefix are the dataset layer's (which lists and reads the images).
_IMG, _SEG, _TS, _CAM = waymo_dataset.IMG, waymo_dataset.SEG, waymo_dataset.TS, waymo_dataset.CAM


@dataclass
class WaymoSource:
    """Where the data comes from and what to select.

    ``crop_from`` is the ``--box2d`` choice: the box the ROI crop is cut around.
    """

    dataroot: str
    split: str
    recipe: Recipe
    masks: MasksIndex
    crop_from: str = "mask"


def unit_function(
    dataroot: str, version: str | None, split: str, recipe: Recipe, masks: MasksIndex, box2d: str, on_error: str
) -> Callable[[str], dict]:
    """``segment name -> unit result dict`` (picklable: the process pools and Ray send it to workers)."""
    source = WaymoSource(dataroot, split, recipe, masks, box2d)
    return functools.partial(curate_unit, source, on_error=on_error)


def _read(source: WaymoSource, component: str, segment: str, columns: list[str] | None = None) -> pa.Table:
    """One component table of one segment; a missing or unreadable file raises :class:`CurationError`."""
    return waymo_dataset.read_component(source.dataroot, source.split, component, segment, columns)


def segment_units(source: WaymoSource) -> list[str]:
    """Segment names of the split (those with a ``camera_image`` file), sorted (one shard each)."""
    return waymo_dataset.split_segments(source.dataroot, source.split)


def known_images(source: WaymoSource) -> set[str]:
    """Image keys of every camera image of the split (read from the key columns only, not the JPEGs)."""
    return waymo_dataset.split_image_keys(source.dataroot, source.split)


def decode_jpeg(data: bytes, path: str, record: str) -> np.ndarray:
    """``[H, W, 3]`` uint8 RGB of JPEG bytes; empty, truncated or corrupt data raise :class:`CurationError`.

    OpenCV decodes a cut JPEG with its missing rows filled in grey (and a warning on stderr),
    so the bytes are checked for their end-of-image marker first.
    """
    why = image_truncation(data or b"")
    if why is not None:
        raise CurationError(path, record, f"corrupt JPEG image: {why}")
    buf = np.frombuffer(data or b"", dtype=np.uint8)
    bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    if bgr is None:
        raise CurationError(path, record, "corrupt or empty JPEG image")
    return np.ascontiguousarray(bgr[:, :, ::-1])


def _camera_calibration(row: dict, path: str, segment: str) -> tuple[np.ndarray, np.ndarray, int, int]:
    """:func:`camera_from_calibration_row`, checked: finite intrinsics with positive focal lengths,
    a finite extrinsic and a positive image size (else a bad record naming the camera)."""
    record = f"{segment} camera {row.get(_CAM)}"
    try:
        K, vehicle_from_cam, width, height = camera_from_calibration_row(row)
    except (TypeError, ValueError) as exc:
        raise CurationError(path, record, f"malformed camera calibration: {exc}") from None
    problem = intrinsics_problem(K)
    if problem is not None:
        raise CurationError(path, record, f"camera calibration: {problem}")
    if not np.all(np.isfinite(vehicle_from_cam)):
        raise CurationError(path, record, "camera calibration: extrinsic is not finite (NaN or inf)")
    if width <= 0 or height <= 0:
        raise CurationError(path, record, f"camera calibration: image size {width}x{height} is not positive")
    return K, vehicle_from_cam, width, height


@dataclass
class _TopLidar:
    """TOP lidar calibration: ``extrinsic [4, 4]`` vehicle_from_lidar, ``inclinations [H]`` ascending."""

    extrinsic: np.ndarray
    inclinations: np.ndarray | None
    incl_min: float
    incl_max: float

    def points(self, range_image: np.ndarray) -> tuple[np.ndarray, int]:
        """``[N, 3]`` vehicle-frame points of a ``[H, W, C]`` range image, and the number of returns
        dropped for a NaN or inf range (they count as no return, as if the sweep lacked them)."""
        incl = self.inclinations
        if incl is None or len(incl) == 0:
            # Some real segments store only min/max: Waymo's own tools then space the beams uniformly.
            incl = np.linspace(self.incl_min, self.incl_max, range_image.shape[0])
        ranges = range_image[..., 0] if range_image.ndim == 3 else range_image
        bad = ~np.isfinite(ranges)
        dropped = int(np.count_nonzero(bad))
        if dropped:
            range_image = np.array(range_image, copy=True)
            (range_image[..., 0] if range_image.ndim == 3 else range_image)[bad] = 0.0
        return range_image_to_points(range_image, self.extrinsic, incl), dropped


def _top_lidar(source: WaymoSource, segment: str) -> _TopLidar:
    t = _read(source, "lidar_calibration", segment)
    path = str(component_path(source.dataroot, source.split, "lidar_calibration", segment))
    for row in t.to_pylist():
        if int(row["key.laser_name"]) == int(LaserName.TOP):
            values = row[_LCAL + "beam_inclination.values"]
            top = _TopLidar(
                extrinsic=transform_from_list(row[_LCAL + "extrinsic.transform"]),
                inclinations=np.asarray(values, dtype=np.float64) if values else None,
                incl_min=float(row[_LCAL + "beam_inclination.min"]),
                incl_max=float(row[_LCAL + "beam_inclination.max"]),
            )
            numbers = [top.extrinsic.ravel(), [top.incl_min, top.incl_max]]
            if top.inclinations is not None:
                numbers.append(top.inclinations)
            if not all(np.all(np.isfinite(v)) for v in numbers):
                # Every point of every sweep would be NaN: the calibration is the bad record.
                raise CurationError(path, segment, "TOP lidar calibration is not finite (NaN or inf)")
            return top
    raise CurationError(path, segment, "no TOP lidar calibration row")


def _top_range_images(source: WaymoSource, segment: str) -> dict[int, tuple[pa.Table, int]]:
    """``timestamp -> (lidar table, row index)`` of the TOP lidar rows (decoded on demand)."""
    t = _read(source, "lidar", segment)
    out = {}
    for i, (ts, laser) in enumerate(zip(t.column(_TS).to_pylist(), t.column("key.laser_name").to_pylist())):
        if int(laser) == int(LaserName.TOP):
            out[int(ts)] = (t, i)
    return out


def _decode_range_image(table: pa.Table, i: int) -> np.ndarray:
    """``[H, W, C]`` return-1 range image of row ``i`` (Arrow buffers, not Python lists: ~700k floats)."""
    values = table.column(_LID + "range_image_return1.values")[i].values.to_numpy(zero_copy_only=False)
    shape = table.column(_LID + "range_image_return1.shape")[i].as_py()
    return range_image_from_columns(values, shape)


def _is_car(row: dict, recipe: Recipe) -> bool:
    """Category rule: box type in the recipe, and car-sized if it is a vehicle."""
    try:
        name = BoxType(int(row[_BOX + "type"])).name
    except ValueError:
        return False
    if name not in recipe.categories:
        return False
    # TYPE_VEHICLE also covers trucks and buses: the recipe's size limits keep car-sized ones.
    if recipe.max_box_length is not None and row[_BOX + "box.size.x"] > recipe.max_box_length:
        return False
    return recipe.max_box_height is None or row[_BOX + "box.size.z"] <= recipe.max_box_height


def curate_unit(source: WaymoSource, segment: str, on_error: str = "error") -> dict:
    """Rows of one segment plus per-rule removal counts and skipped records.

    Returns ``{"rows": [...], "removed": {rule: n}, "skipped": [messages], "views": n}``;
    ``views`` counts box-image pairs in front of the camera and overlapping the image.
    """
    try:
        return _curate_segment(source, segment, on_error)
    except CurationError as exc:
        # Errors outside one image (a missing component, a bad calibration) lose the segment.
        if on_error != "skip":
            raise
        return {
            "rows": [],
            "removed": {},
            "skipped": [str(exc)],
            "views": 0,
            "skipped_views": 0,
            "nonfinite_lidar_points": 0,
        }


def _curate_segment(source: WaymoSource, segment: str, on_error: str) -> dict:
    """:func:`curate_unit`'s result, raising the errors that lose the whole segment."""
    recipe = source.recipe
    root, split = source.dataroot, source.split
    images = _read(source, "camera_image", segment)
    images_path = str(component_path(root, split, "camera_image", segment))
    calib_path = str(component_path(root, split, "camera_calibration", segment))
    cameras, bad_cameras = _segment_cameras(source, segment, calib_path)
    lidar = _top_lidar(source, segment)
    sweeps = _top_range_images(source, segment)
    lidar_path = str(component_path(root, split, "lidar", segment))
    stats_path = str(component_path(root, split, "stats", segment))
    time_of_day = _time_of_day(source, segment)
    result = UnitResult()
    boxes = _segment_boxes(source, segment, result, on_error)

    keys = list(zip(images.column(_TS).to_pylist(), images.column(_CAM).to_pylist()))
    order = sorted(range(len(keys)), key=lambda i: (int(keys[i][0]), int(keys[i][1])))
    lidar_vehicle: dict[int, np.ndarray] = {}  # per frame, decoded once for all its cameras
    for i in order:
        ts, cam = int(keys[i][0]), int(keys[i][1])
        key = image_key(segment, ts, cam)
        try:
            if cam in bad_cameras:
                raise bad_cameras[cam]
            if cam not in cameras:
                raise CurationError(calib_path, key, f"no calibration for camera {cam}")
            if recipe.daytime_time_of_day is None:
                daytime = True
            elif ts not in time_of_day:
                raise CurationError(stats_path, key, "no stats row for the frame (time_of_day unknown)")
            else:
                daytime = time_of_day[ts] == recipe.daytime_time_of_day

            def load_lidar(ts: int = ts, key: str = key) -> np.ndarray:
                if ts not in lidar_vehicle:
                    if ts not in sweeps:
                        raise CurationError(lidar_path, key, "no TOP lidar range image for the frame")
                    lidar_vehicle[ts], dropped = lidar.points(_decode_range_image(*sweeps[ts]))
                    result.count_nonfinite(f"{lidar_path} {ts}", dropped)
                return lidar_vehicle[ts]

            def load_image(i: int = i, key: str = key, cam: int = cam) -> np.ndarray:
                image = decode_jpeg(images.column(_IMG + "image")[i].as_py(), images_path, key)
                _, _, width, height = cameras[cam]
                if image.shape[:2] != (height, width):
                    raise CurationError(
                        images_path,
                        key,
                        f"image is {image.shape[1]}x{image.shape[0]}, calibration says {width}x{height}",
                    )
                return image

            cam_rows, cam_removed, n_views = _curate_image(
                source, segment, ts, cam, cameras[cam], boxes.get(ts, []), daytime, load_lidar, load_image
            )
        except CurationError as exc:
            result.skip(exc, on_error)
            continue
        result.add(cam_rows, cam_removed, n_views)
    return result.to_dict()


def _segment_cameras(
    source: WaymoSource, segment: str, calib_path: str
) -> tuple[dict[int, tuple[np.ndarray, np.ndarray, int, int]], dict[int, CurationError]]:
    """The checked calibration of each camera of the segment (:func:`_camera_calibration`), and the
    error of each camera whose calibration is bad."""
    # A camera with a bad calibration loses its images only: each is skipped naming the record.
    cameras: dict[int, tuple[np.ndarray, np.ndarray, int, int]] = {}
    bad_cameras: dict[int, CurationError] = {}
    for r in _read(source, "camera_calibration", segment).to_pylist():
        try:
            cameras[int(r[_CAM])] = _camera_calibration(r, calib_path, segment)
        except CurationError as exc:
            bad_cameras[int(r[_CAM])] = exc
    return cameras, bad_cameras


def _time_of_day(source: WaymoSource, segment: str) -> dict[int, str]:
    """``timestamp -> time_of_day`` of the segment's frames; empty when the recipe has no daytime rule."""
    time_of_day: dict[int, str] = {}
    if source.recipe.daytime_time_of_day is not None:  # the stats file is needed for the daytime rule only
        stats = _read(source, "stats", segment, columns=[_TS, _STATS + "time_of_day"])
        time_of_day = dict(zip(stats.column(_TS).to_pylist(), stats.column(_STATS + "time_of_day").to_pylist()))
    return time_of_day


def _segment_boxes(source: WaymoSource, segment: str, result: UnitResult, on_error: str) -> dict[int, list[dict]]:
    """``timestamp -> lidar_box rows`` of the segment; a box with a NaN or inf field is skipped into ``result``."""
    box_path = str(component_path(source.dataroot, source.split, "lidar_box", segment))
    boxes: dict[int, list[dict]] = {}
    for r in _read(source, "lidar_box", segment).to_pylist():
        values = [
            r[_BOX + k]
            for k in (
                "box.center.x",
                "box.center.y",
                "box.center.z",
                "box.size.x",
                "box.size.y",
                "box.size.z",
                "box.heading",
            )
        ]
        if not np.all(np.isfinite(np.asarray(values, dtype=np.float64))):
            result.skip(
                CurationError(box_path, f"{r[_TS]}/{r['key.laser_object_id']}", "box is not finite (NaN or inf)"),
                on_error,
            )
            continue
        boxes.setdefault(int(r[_TS]), []).append(r)
    return boxes


def box_in_camera(corners_cam: np.ndarray, K: np.ndarray, hw: tuple[int, int]) -> tuple[bool, bool]:
    """``(visible, fully_in_image)`` of a box's ``[8, 3]`` camera-frame corners.

    ``visible``: some corner is in front and the in-front corners' extent overlaps
    the image. ``fully_in_image``: all 8 corners in front and projected inside.
    """
    h, w = hw
    front = corners_cam[:, 2] > MIN_CORNER_DEPTH
    if not front.any():
        return False, False
    uv, _ = project_points(corners_cam[front], K)
    x0, y0 = uv.min(axis=0)
    x1, y1 = uv.max(axis=0)
    if x1 <= 0 or y1 <= 0 or x0 >= w or y0 >= h:
        return False, False
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= w) & (uv[:, 1] >= 0) & (uv[:, 1] <= h)
    return True, bool(front.all() and inside.all())


def _curate_image(
    source: WaymoSource,
    segment: str,
    ts: int,
    cam: int,
    calibration: tuple[np.ndarray, np.ndarray, int, int],
    boxes: list[dict],
    daytime: bool,
    load_lidar: Callable[[], np.ndarray],
    load_image: Callable[[], np.ndarray],
) -> tuple[list[dict], dict[str, int], int]:
    """Rows, removal counts and view count of one camera image.

    Masks, lidar (``load_lidar() -> [N, 3]`` vehicle frame) and the JPEG
    (``load_image() -> [H, W, 3]``) are loaded only when a view needs them, so
    images whose boxes all fail the early rules cost no decoding.
    """
    recipe = source.recipe
    K, vehicle_from_cam, width, height = calibration
    hw = (height, width)
    cam_from_vehicle = invert_transform(vehicle_from_cam)
    key = image_key(segment, ts, cam)
    try:
        camera = CameraName(cam).name
    except ValueError:  # a camera id this toolkit does not know: keep its number
        camera = str(cam)
    removed: dict[str, int] = {}
    out: list[dict] = []
    n_views = 0
    image = None
    masks: ImageMasks | None = None
    lidar_cam: np.ndarray | None = None
    for b in boxes:
        pose = cam_from_vehicle @ lidar_box_pose(
            b[_BOX + "box.center.x"], b[_BOX + "box.center.y"], b[_BOX + "box.center.z"], b[_BOX + "box.heading"]
        )
        wlh = lidar_box_wlh(b[_BOX + "box.size.x"], b[_BOX + "box.size.y"], b[_BOX + "box.size.z"])
        R, T = pose[:3, :3], pose[:3, 3]
        visible, full = box_in_camera(box_corners(wlh, R, T), K, hw)
        if not visible:
            continue  # behind the camera or outside the image: not a view of this camera
        n_views += 1
        oid = b["key.laser_object_id"]
        view = ObjectView(
            object_id=f"{segment}/{ts}/{cam}/{oid}",
            instance_id=f"{segment}/{oid}",
            ann_token=None,
            frame_id=f"{segment}/{ts}",
            camera=camera,
            image_path=key,
            image_hw=hw,
            K=K,
            R_o2c=R,
            T_o2c=T,
            wlh=wlh,
            category_ok=_is_car(b, recipe),
            daytime_ok=daytime,
            fully_in_image=full,
        )
        if masks is None and early_failed_rule(view, recipe) is None:
            masks = source.masks.get(key, hw)
            lidar_cam = transform_points_in_front(cam_from_vehicle, load_lidar(), MIN_LIDAR_DEPTH)
        failed, meas, extra = select_view(view, masks, lidar_cam, recipe)
        if failed is not None:
            removed[failed] = removed.get(failed, 0) + 1
            continue
        if image is None:
            image = load_image()
        out.append(build_row(view, image, masks, meas, extra, recipe, "waymo", source.split, source.crop_from))
    return out, removed, n_views
