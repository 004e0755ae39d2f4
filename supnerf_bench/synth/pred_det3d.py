"""The synthetic world's copy of its simulated detections in the authors' ``pred_det3d`` layouts.

The layout, its pose rule and its readers are :mod:`supnerf_bench.formats.pred_det3d`.
"""

from __future__ import annotations

import json
from pathlib import Path, PurePosixPath

import numpy as np

from supnerf_bench.formats.pred_det3d import PRED_DET3D, image_record, pred_det3d_location
from supnerf_bench.geometry import box_corners, invert_transform, make_transform, pose_in_frame, quaternion_to_matrix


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
