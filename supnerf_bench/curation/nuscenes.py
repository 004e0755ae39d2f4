"""nuScenes builder: scenes of a split -> object views -> rows (one shard per scene)."""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from supnerf_bench.curation.masks_index import MasksIndex
from supnerf_bench.curation.nuscenes_boxes import AnnotationArrays, CameraBoxes, annotation_arrays, camera_boxes
from supnerf_bench.curation.recipe import Recipe
from supnerf_bench.curation.views import (
    CurationError,
    ObjectView,
    UnitResult,
    build_row,
    early_failed_rule,
    finite_points,
    load_image_rgb,
    select_view,
)
from supnerf_bench.datasets.nuscenes import _NUSC_CACHE, data_path, open_nuscenes  # noqa: F401
from supnerf_bench.geometry import (
    intrinsics_problem,
    invert_transform,
    make_transform,
    quaternion_to_matrix,
    transform_points,
    transform_points_in_front,
)

# The devkit's tables are opened and cached by the dataset layer; _NUSC_CACHE is named here for the
# callers that clear that cache.


def load_lidar_points(path: Path, record: str) -> tuple[np.ndarray, int]:
    """``[N, 3]`` finite sensor-frame points of a ``.pcd.bin`` (5 float32 per point), and how many
    points were dropped for a NaN or inf coordinate (see :func:`finite_points`)."""
    if not path.exists():
        raise CurationError(str(path), record, "lidar file not found")
    if not path.is_file():  # a named pipe would block the read forever
        raise CurationError(str(path), record, "not a regular file")
    raw = np.fromfile(path, dtype=np.float32)
    if raw.size % 5:
        raise CurationError(str(path), record, f"{raw.size} floats is not a whole number of 5-float points")
    return finite_points(raw.reshape(-1, 5)[:, :3].astype(np.float64))


def _pose(record: dict) -> np.ndarray:
    return make_transform(quaternion_to_matrix(record["rotation"]), record["translation"])


def _checked_pose(root: Path, version: str, table: str, record: dict) -> np.ndarray:
    """``[4, 4]`` pose of a ``calibrated_sensor`` or ``ego_pose`` record; a pose that is not
    finite is a bad record (it would turn every point and box of the sensor into NaN)."""
    try:
        values = np.asarray([*record["rotation"], *record["translation"]], dtype=np.float64)
    except (TypeError, ValueError, KeyError):
        values = np.array([np.nan])
    if values.shape != (7,) or not np.all(np.isfinite(values)):
        raise CurationError(
            str(root / version / f"{table}.json"),
            record.get("token", "?"),
            "rotation and translation must be 4 + 3 finite numbers",
        )
    return _pose(record)


def camera_intrinsics(root: Path, version: str, cs: dict) -> np.ndarray:
    """``K [3, 3]`` of a camera's ``calibrated_sensor`` record, checked (see :func:`intrinsics_problem`)."""
    try:
        K = np.asarray(cs["camera_intrinsic"], dtype=np.float64)
    except (TypeError, ValueError, KeyError):
        K = np.zeros(0)
    problem = intrinsics_problem(K) if K.size else "camera_intrinsic is not a 3x3 matrix of numbers"
    if problem is not None:
        raise CurationError(
            str(root / version / "calibrated_sensor.json"), cs.get("token", "?"), f"camera_intrinsic: {problem}"
        )
    return K


@dataclass
class NuScenesSource:
    """Where the data comes from and what to select."""

    dataroot: str
    version: str
    split: str
    recipe: Recipe
    masks: MasksIndex
    crop_from: str = "mask"


def unit_function(
    dataroot: str, version: str | None, split: str, recipe: Recipe, masks: MasksIndex, box2d: str, on_error: str
) -> Callable[[str], dict]:
    """``scene name -> unit result dict`` (picklable: the process pools and Ray send it to workers)."""
    source = NuScenesSource(dataroot, str(version), split, recipe, masks, box2d)
    return functools.partial(curate_scene, source, on_error=on_error)


def curate_scene(source: NuScenesSource, scene_name: str, on_error: str = "error") -> dict:
    """Rows of one scene plus per-rule removal counts and skipped records."""
    nusc = open_nuscenes(source.dataroot, source.version)
    recipe = source.recipe
    root = Path(source.dataroot)
    scene = next(s for s in nusc.scene if s["name"] == scene_name)
    log = nusc.get("log", scene["log_token"])
    hour = int(log["logfile"].split("-")[4])
    daytime = True
    if recipe.daytime_max_log_hour is not None:
        daytime &= hour < recipe.daytime_max_log_hour
    if recipe.daytime_exclude_description:
        daytime &= recipe.daytime_exclude_description.lower() not in scene["description"].lower()
    result = UnitResult()
    token = scene["first_sample_token"]
    while token:
        sample = nusc.get("sample", token)
        token = sample["next"]
        lidar_sd = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
        try:
            lidar_path = data_path(root, source.version, lidar_sd)
        except CurationError as exc:
            exc.views = len(sample["anns"])
            result.skip(exc, on_error)
            continue
        try:
            world_from_lidar = _checked_pose(
                root, source.version, "ego_pose", nusc.get("ego_pose", lidar_sd["ego_pose_token"])
            ) @ _checked_pose(
                root,
                source.version,
                "calibrated_sensor",
                nusc.get("calibrated_sensor", lidar_sd["calibrated_sensor_token"]),
            )
        except CurationError as exc:
            exc.views = len(sample["anns"])
            result.skip(exc, on_error)
            continue
        lidar_world = None
        good_anns = []
        for ann_token in sample["anns"]:
            ann = nusc.get("sample_annotation", ann_token)
            values = np.concatenate([ann["translation"], ann["rotation"], ann["size"]]).astype(float)
            if np.all(np.isfinite(values)):
                good_anns.append(ann_token)
                continue
            result.skip(
                CurationError(
                    str(root / source.version / "sample_annotation.json"), ann_token, "pose is not finite (NaN or inf)"
                ),
                on_error,
            )
        anns = annotation_arrays(nusc, good_anns)  # shared by the sample's cameras
        for channel in sorted(c for c in sample["data"] if c.startswith("CAM")):
            sd = nusc.get("sample_data", sample["data"][channel])
            try:
                rows_cam, removed_cam, n_views, lidar_world = _curate_camera(
                    nusc, source, sample, sd, anns, daytime, lidar_path, world_from_lidar, lidar_world, result
                )
            except CurationError as exc:
                # One unreadable lidar sweep fails every camera of the sample: listed once, and
                # each camera's views are counted.
                result.skip(exc, on_error)
                continue
            result.add(rows_cam, removed_cam, n_views)
    return result.to_dict()


def _curate_camera(
    nusc,
    source: NuScenesSource,
    sample: dict,
    sd: dict,
    anns: AnnotationArrays,
    daytime: bool,
    lidar_path: Path,
    world_from_lidar: np.ndarray,
    lidar_world: np.ndarray | None,
    result: UnitResult,
):
    root = Path(source.dataroot)
    cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    # Checked before the devkit projects boxes with them. The camera's views cannot be counted
    # without a usable projection: the record is listed, its views are not.
    K = camera_intrinsics(root, source.version, cs)
    world_from_cam = _checked_pose(
        root, source.version, "ego_pose", nusc.get("ego_pose", sd["ego_pose_token"])
    ) @ _checked_pose(root, source.version, "calibrated_sensor", cs)
    cam_from_world = invert_transform(world_from_cam)
    hw = (int(sd["height"]), int(sd["width"]))
    # The devkit's get_sample_data(..., BoxVisibility.ANY, selected_anntokens) and box_in_image(ALL),
    # vectorised over the camera's boxes, with the devkit's floats and decisions (nuscenes_boxes).
    boxes = camera_boxes(nusc, sd, anns, K, hw)
    try:
        return _curate_boxes(
            nusc,
            source,
            sample,
            sd,
            boxes,
            daytime,
            lidar_path,
            world_from_lidar,
            lidar_world,
            K,
            world_from_cam,
            cam_from_world,
            hw,
            result,
        )
    except CurationError as exc:
        exc.views = len(boxes.tokens)
        raise


def _curate_boxes(
    nusc,
    source: NuScenesSource,
    sample: dict,
    sd: dict,
    boxes: CameraBoxes,
    daytime: bool,
    lidar_path: Path,
    world_from_lidar: np.ndarray,
    lidar_world: np.ndarray | None,
    K: np.ndarray,
    world_from_cam: np.ndarray,
    cam_from_world: np.ndarray,
    hw: tuple[int, int],
    result: UnitResult,
):
    recipe = source.recipe
    root = Path(source.dataroot)
    removed: dict[str, int] = {}
    out_rows: list[dict] = []
    image = masks = lidar_cam = None
    for i, token in enumerate(boxes.tokens):
        ann = nusc.get("sample_annotation", token)
        view = ObjectView(
            object_id=f"{token}_{sd['channel']}",
            instance_id=ann["instance_token"],
            ann_token=token,
            frame_id=sample["token"],
            camera=sd["channel"],
            image_path=sd["filename"],
            image_hw=hw,
            K=K,
            R_o2c=boxes.R_o2c[i],
            T_o2c=boxes.T_o2c[i],
            wlh=boxes.wlh[i],
            category_ok=ann["category_name"] in recipe.categories,
            daytime_ok=daytime,
            fully_in_image=bool(boxes.fully_in_image[i]),
            visibility=int(ann["visibility_token"]) if ann["visibility_token"] else None,
            world_from_camera=world_from_cam,
        )
        if masks is None and early_failed_rule(view, recipe) is None:
            masks = source.masks.get(sd["filename"], hw)
            if lidar_world is None:
                points, dropped = load_lidar_points(lidar_path, sd["sample_token"])
                result.count_nonfinite(str(lidar_path), dropped)
                lidar_world = transform_points(world_from_lidar, points)
            lidar_cam = transform_points_in_front(cam_from_world, lidar_world, 1.0)
        failed, meas, extra = select_view(view, masks, lidar_cam, recipe)
        if failed is not None:
            removed[failed] = removed.get(failed, 0) + 1
            continue
        if image is None:
            image = load_image_rgb(data_path(root, source.version, sd), sd["token"])
            if image.shape[:2] != hw:
                raise CurationError(
                    str(root / sd["filename"]),
                    sd["token"],
                    f"image is {image.shape[1]}x{image.shape[0]}, sample_data says {hw[1]}x{hw[0]}",
                )
        out_rows.append(build_row(view, image, masks, meas, extra, recipe, "nuscenes", source.split, source.crop_from))
    return out_rows, removed, len(boxes.tokens), lidar_world
