"""The authors' per-image FCOS3D layout (``pred_det3d``), and the world's copy of its simulated detections in it.

The SUP-NeRF release reads third-party monocular 3D detections for its AutoRF+FCOS3D row from
``<dataroot>/pred_det3d/<CHANNEL>/<image stem>.json`` (``src/data_nuscenes.py``,
``NuScenesData.__getitem__`` with ``add_pose_err == 3``), one JSON object per camera image whose
keys are parallel lists, one entry per detected box, all in that camera's (OpenCV) frame:

* ``classes``: class names (``"car"``; compared with the last part of ``vehicle.car``);
* ``corners_3d``: ``[8, 3]`` box corners (the association projects them with the intrinsics);
* ``boxes_center``: ``[3]`` the box centre, metres (the start pose's translation as it is);
* ``boxes_yaw``: the heading, radians, a rotation about the camera's y axis;
* ``boxes_dims``: ``[3]`` sizes in mmdet3d's camera-box order ``(l, h, w)`` (the release's
  commented-out code reorders them with ``[2, 0, 1]`` into ``w, l, h``), ``scores``, ``labels``
  (mmdet3d's nuScenes class index): written, but not read by the release.

Pose rule of the release (the same function reads it back in :mod:`supnerf_bench.bench.pred_det3d`):
``R_o2c = R_y(yaw) @ R_UNIT`` with ``R_UNIT`` taking the box frame of
:mod:`supnerf_bench.geometry` (x forward, y left, z up) to the camera-aligned frame of a box at
yaw 0 (forward along camera +x, up along camera -y, left along camera +z); ``T_o2c = boxes_center``.
With this ``R_UNIT`` (the release's, kept although its comment calls it odd) the pose is a proper
rotation in our box convention: no other change of frame is needed.

KITTI (and the authors' KITTI-format conversion of Waymo) comes in another layout:
``<root>/training/pred/<frame>.txt`` in the KITTI label format (``src/data_kitti.py``,
``KittiData.__getitem__``, ``kitti_object.get_pred_objects``): the box is associated by its 2D
box (columns 5-8) and posed by ``rotation_y`` about the rect y axis (KITTI's object frame, x
forward, y down, z left: ``R_y(ry) @ R_UNIT`` in ours, :func:`supnerf_bench.formats.kitti.label_to_pose`)
and its bottom centre moved into camera 2 (``+ K^-1 P2[:, 3]``); the box centre is ``h / 2`` above
it. :func:`write_world_kitti_pred` writes it for KITTI-synth (KITTI's 2 decimals).

This toolkit writes the per-image JSON layout for its three datasets with one file naming rule
(:func:`pred_det3d_location`): the channel folder is the object table's ``camera``
(``CAM_FRONT``, ``image_2``, ``FRONT``), the file stem the image file's stem (nuScenes, KITTI)
or ``<segment>_<timestamp>`` (Waymo v2, whose image keys are ``segment/timestamp/camera``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path, PurePosixPath

import numpy as np

from supnerf_bench.geometry import (
    box_corners,
    invert_transform,
    make_transform,
    pose_in_frame,
    quaternion_to_matrix,
    rotation_about_y,
)

PRED_DET3D = "pred_det3d"
# mmdet3d's nuScenes class order (the ``labels`` of FCOS3D's nuScenes model).
NUSCENES_CLASSES = (
    "car",
    "truck",
    "trailer",
    "bus",
    "construction_vehicle",
    "bicycle",
    "motorcycle",
    "pedestrian",
    "traffic_cone",
    "barrier",
)
# Box frame (x forward, y left, z up) -> camera-aligned frame of a yaw-0 box (src/data_nuscenes.py's R_unit).
R_UNIT = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
# What the reader requires in every file (what the release reads of it).
REQUIRED_KEYS = ("classes", "corners_3d", "boxes_center", "boxes_yaw")


def pred_det3d_location(image_path: str, camera: str) -> tuple[str, str]:
    """``(channel folder, file stem)`` of an image in the layout (see the module docstring)."""
    p = PurePosixPath(image_path)
    if p.suffix:
        return camera, p.stem
    parts = p.parts  # Waymo v2 key: segment/timestamp/camera number
    return camera, f"{parts[0]}_{parts[1]}" if len(parts) >= 2 else p.name


def pose_from_yaw(yaw: float, centre) -> tuple[np.ndarray, np.ndarray]:
    """The release's start pose of one box: ``R_o2c [3, 3] = R_y(yaw) @ R_UNIT``, ``T_o2c [3] = centre``."""
    return rotation_about_y(float(yaw)) @ R_UNIT, np.asarray(centre, dtype=np.float64).reshape(3)


def yaw_of(R_o2c: np.ndarray) -> float:
    """The heading about the camera's y axis of a box rotation (inverse of :func:`pose_from_yaw`
    where ``R_o2c`` has no tilt): the angle of the box's forward axis in the camera's x-z plane."""
    R = np.asarray(R_o2c, dtype=np.float64).reshape(3, 3)
    return math.atan2(-R[2, 0], R[0, 0])


def image_record(boxes: list[tuple[str, float, np.ndarray, np.ndarray, np.ndarray]]) -> dict:
    """One image's JSON object from ``(class, score, centre [3], R_o2c [3, 3], wlh [3])`` camera-frame boxes."""
    rec: dict[str, list] = {k: [] for k in ("classes", "labels", "scores", *REQUIRED_KEYS[1:], "boxes_dims")}
    for name, score, centre, R, wlh in boxes:
        w, l, h = (float(v) for v in wlh)
        rec["classes"].append(name)
        rec["labels"].append(NUSCENES_CLASSES.index(name) if name in NUSCENES_CLASSES else -1)
        rec["scores"].append(float(score))
        rec["corners_3d"].append(box_corners(wlh, R, centre).tolist())
        rec["boxes_center"].append([float(v) for v in centre])
        rec["boxes_yaw"].append(yaw_of(R))
        rec["boxes_dims"].append([l, h, w])
    return rec


def _camera_boxes(dets: list[dict], cam_from_frame: np.ndarray) -> list[tuple]:
    """Results-format detections moved into a camera frame (``cam_from_frame [4, 4]``)."""
    out = []
    for d in dets:
        R, T = pose_in_frame(cam_from_frame, quaternion_to_matrix(d["rotation"]), d["translation"])
        out.append((d["detection_name"], d["detection_score"], T, R, np.asarray(d["size"], dtype=np.float64)))
    return out


def _seen(box: tuple, K: np.ndarray, hw: tuple[int, int]) -> bool:
    """Whether a camera-frame box lies in front of the camera and overlaps the image (what a
    per-image detector can report)."""
    corners = box_corners(box[4], box[3], box[2])
    if np.any(corners[:, 2] <= 0.1):
        return False
    uv = corners @ K.T
    uv = uv[:, :2] / uv[:, 2:3]
    h, w = hw
    return bool(uv[:, 0].max() > 0 and uv[:, 0].min() < w and uv[:, 1].max() > 0 and uv[:, 1].min() < h)


def _write(root: Path, images: dict[str, tuple[str, list[tuple]]]) -> int:
    for image, (camera, boxes) in sorted(images.items()):
        channel, stem = pred_det3d_location(image, camera)
        path = root / PRED_DET3D / channel / f"{stem}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(image_record(boxes), sort_keys=True))
    return len(images)


def write_world_pred_det3d(
    dataset: str, root: str | Path, version: str | None = None, out: str | Path | None = None
) -> int:
    """Write ``<out or root>/pred_det3d/`` from the world's ``detections/fcos3d_simulated.json`` (one
    dataset's tree ``root``); returns the number of images written.

    nuScenes: the sample's global-frame detections are moved into each keyframe camera of the
    sample (``cam_from_world`` from the ``sample_data``, ``calibrated_sensor`` and ``ego_pose``
    tables) and kept where the box is in front of the camera and overlaps its image. KITTI and
    Waymo: the per-image camera-frame detections as they are. The Waymo channel folder is the
    camera's name (``FRONT``), as in the object table.
    """
    root = Path(root)
    results = json.loads((root / "detections" / "fcos3d_simulated.json").read_text())["results"]
    images: dict[str, tuple[str, list[tuple]]] = {}
    if dataset == "nuscenes":
        tables = {
            name: {r["token"]: r for r in json.loads((root / str(version) / f"{name}.json").read_text())}
            for name in ("sample_data", "calibrated_sensor", "ego_pose")
        }
        for sd in tables["sample_data"].values():
            parts = PurePosixPath(sd["filename"]).parts
            if not sd["is_key_frame"] or parts[0] != "samples" or not parts[1].startswith("CAM"):
                continue
            cs, ep = (
                tables["calibrated_sensor"][sd["calibrated_sensor_token"]],
                tables["ego_pose"][sd["ego_pose_token"]],
            )
            world_from_cam = make_transform(quaternion_to_matrix(ep["rotation"]), ep["translation"]) @ make_transform(
                quaternion_to_matrix(cs["rotation"]), cs["translation"]
            )
            K = np.asarray(cs["camera_intrinsic"], dtype=np.float64)
            boxes = _camera_boxes(results.get(sd["sample_token"], []), invert_transform(world_from_cam))
            images[sd["filename"]] = (parts[1], [b for b in boxes if _seen(b, K, (sd["height"], sd["width"]))])
    elif dataset in ("kitti", "waymo"):
        from supnerf_bench.formats.waymo_v2 import CameraName

        for image, dets in results.items():
            camera = "image_2" if dataset == "kitti" else CameraName(int(PurePosixPath(image).name)).name
            images[image] = (camera, _camera_boxes(dets, np.eye(4)))
    else:
        raise ValueError(f"no pred_det3d layout for dataset {dataset!r}")
    return _write(Path(out) if out is not None else root, images)


KITTI_TYPES = {"car": "Car", "truck": "Truck", "pedestrian": "Pedestrian"}


def write_world_kitti_pred(root: str | Path, out: str | Path | None = None) -> int:
    """Write ``<out or root>/training/pred/<frame>.txt`` (the authors' KITTI layout) from KITTI-synth's
    ``detections/fcos3d_simulated.json``: per box, the label fields of its pose in the rect frame
    (``pose_to_label_fields``), its 2D box the projected corners' extent clipped to the image, and its
    score. Returns the number of frames written."""
    import cv2

    from supnerf_bench.formats.kitti import KittiLabel, pose_to_label_fields, read_calib, write_labels

    root = Path(root)
    results = json.loads((root / "detections" / "fcos3d_simulated.json").read_text())["results"]
    folder = (Path(out) if out is not None else root) / "training" / "pred"
    folder.mkdir(parents=True, exist_ok=True)
    for image, dets in sorted(results.items()):
        frame = PurePosixPath(image).stem
        calib = read_calib(root / "training" / "calib" / f"{frame}.txt")
        h_img, w_img = cv2.imread(str(root / image), cv2.IMREAD_UNCHANGED).shape[:2]
        K, offset = calib.K(2), calib.cam_from_rect(2)[:3, 3]
        labels = []
        for name, score, T, R, wlh in _camera_boxes(dets, np.eye(4)):
            dims, loc, ry, alpha = pose_to_label_fields(R, T - offset, wlh)
            corners = box_corners(wlh, R, T)
            uv = corners @ K.T
            uv = uv[:, :2] / uv[:, 2:3]
            bbox = (
                float(np.clip(uv[:, 0].min(), 0, w_img - 1)),
                float(np.clip(uv[:, 1].min(), 0, h_img - 1)),
                float(np.clip(uv[:, 0].max(), 0, w_img - 1)),
                float(np.clip(uv[:, 1].max(), 0, h_img - 1)),
            )
            labels.append(KittiLabel(KITTI_TYPES.get(name, name), 0.0, 0, alpha, bbox, dims, loc, ry, float(score)))
        write_labels(folder / f"{frame}.txt", labels)
    return len(results)
