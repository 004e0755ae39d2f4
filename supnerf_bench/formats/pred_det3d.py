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

Pose rule of the release (the same function reads it back in :mod:`supnerf_bench.formats.pred_det3d`):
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
it. :func:`supnerf_bench.synth.pred_det3d.write_world_kitti_pred` writes it for KITTI-synth (KITTI's 2 decimals).

This toolkit writes the per-image JSON layout for its three datasets with one file naming rule
(:func:`pred_det3d_location`): the channel folder is the object table's ``camera``
(``CAM_FRONT``, ``image_2``, ``FRONT``), the file stem the image file's stem (nuScenes, KITTI)
or ``<segment>_<timestamp>`` (Waymo v2, whose image keys are ``segment/timestamp/camera``).

Reading (shared by the run stage's start poses and by anyone checking a folder):
The association of a box to an object view follows the
release's ``get_associate_box_3d`` (``src/data_nuscenes.py``): among the image's boxes of the
target class (``car``), the one whose projected corners' extent has the highest IoU with the
extent of the target's instance mask wins, ties to the first; no box with an IoU above 0 leaves
the view without a start (counted as unmatched in ``run.json``). The mask extent is the release's:
the first and last pixel index holding the mask, in x and in y (inclusive indices), here read
from the row's occupancy crop (``occ_png`` value 1 placed at ``crop_box``), which is the target
mask the curation kept, at full image resolution. The projection divides by the camera depth as
the devkit's ``view_points(..., normalize=True)`` does.

A folder is checked whole when it is loaded, before a run writes anything: a file that is not
JSON, lacks a key the release reads, or holds lists of unequal lengths or non-finite numbers
raises :class:`PredDet3dError` naming the file and the record. Files are only ever looked up
by the rows' own image names inside the folder (no path from a file or a row is followed).

KITTI's layout (``training/pred/<frame>.txt``, the KITTI label format, ``src/data_kitti.py``'s
``get_associate_box_3d``) is read too: the same association with the label's 2D box in place of
projected corners, class ``Car`` (compared in lower case), and the pose of the label
(:func:`supnerf_bench.formats.kitti.label_to_pose`) moved into camera 2 by the frame's calibration.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

import numpy as np

from supnerf_bench.fileio import InputFileError, checked_inside
from supnerf_bench.geometry import box_corners, rotation_about_y

DETECTIONS_FILE_MAX_BYTES = 64 << 20  # one image's boxes: kilobytes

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


KITTI_CAMERA = "image_2"


class PredDet3dError(ValueError):
    """A ``pred_det3d`` folder (or one of its files) that cannot be read as the authors' layout."""


@dataclass
class PredDet3d:
    """The boxes of a ``pred_det3d`` folder, by ``(channel, file stem)``.

    Each value holds ``classes`` (list of str) and, for the JSON layout (``kind == "json"``),
    ``corners_3d [N, 8, 3]``, ``boxes_center [N, 3]`` and ``boxes_yaw [N]`` (radians), camera frame
    of that image; for the KITTI layout (``"kitti"``) ``boxes2d [N, 4]`` and the poses ``R [N, 3, 3]``,
    ``T [N, 3]``.
    """

    folder: Path
    kind: str = "json"
    images: dict[tuple[str, str], dict] = field(default_factory=dict)

    def boxes_of(self, row: dict) -> dict | None:
        """The boxes of a row's image, or None where the folder has no file for it."""
        return self.images.get(pred_det3d_location(row["image_path"], row["camera"]))


def find_pred_det3d(path: str | Path) -> tuple[Path, str] | None:
    """The detections folder that ``--detections PATH`` names and its kind, or None where PATH is not a folder.

    ``json``: the per-image JSON layout, PATH being the folder itself (``.../pred_det3d``, or any
    folder of ``<CHANNEL>/<image>.json``) or a dataroot holding ``pred_det3d/`` (preferred where a
    dataroot holds both). ``kitti``: the authors' KITTI layout, PATH being a KITTI root holding
    ``training/pred/`` or that ``pred`` folder itself (beside ``calib/``).
    """
    path = Path(path)
    if not path.is_dir():
        return None
    if (path / PRED_DET3D).is_dir():
        return path / PRED_DET3D, "json"
    if (path / "training" / "pred").is_dir():
        return path / "training" / "pred", "kitti"
    if path.name == "pred" and (path.parent / "calib").is_dir() and any(path.glob("*.txt")):
        return path, "kitti"
    if (path / "validation" / "pred").is_dir():
        raise PredDet3dError(
            f"--detections {path}: validation/pred is the authors' Waymo layout, whose files are numbered by "
            "their own KITTI-format conversion of Waymo (frame indices the v2 files do not carry): it cannot be "
            "matched to a v2 object table; give a pred_det3d/<CHANNEL>/<segment>_<timestamp>.json folder"
        )
    return path, "json"


FLOAT32_MAX = float(np.finfo(np.float32).max)


def _numbers(value, shape: tuple[int, ...], where: str, key: str) -> np.ndarray:
    """``value`` as a float64 array of ``shape`` whose numbers are finite in float32 too (the models compute
    in float32: a centre of 1e39 m would give rows of inf and NaN, not an error)."""
    if shape and shape[0] == 0 and value == []:
        return np.zeros(shape, dtype=np.float64)  # an image where the detector found nothing
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise PredDet3dError(f"{where}: {key} is not a list of numbers") from None
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise PredDet3dError(f"{where}: {key} must be {list(shape)} finite numbers, got shape {list(arr.shape)}")
    if np.any(np.abs(arr) > FLOAT32_MAX):
        raise PredDet3dError(f"{where}: {key} holds {np.abs(arr).max():g}, beyond float32's range")
    return arr


def read_image_file(path: Path) -> dict:
    """One image's JSON, checked: the keys the release reads, parallel lists, finite numbers."""
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise PredDet3dError(f"{path}: malformed JSON: {exc.msg} (line {exc.lineno})") from None
    except UnicodeDecodeError:
        raise PredDet3dError(f"{path}: not a JSON text file") from None
    if not isinstance(data, dict):
        raise PredDet3dError(f"{path}: not a pred_det3d object (a {type(data).__name__})")
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise PredDet3dError(f"{path}: missing key {missing[0]!r} (a pred_det3d file holds {', '.join(REQUIRED_KEYS)})")
    lists = {k: data[k] for k in REQUIRED_KEYS}
    bad = [k for k, v in lists.items() if not isinstance(v, list)]
    if bad:
        raise PredDet3dError(f"{path}: {bad[0]} is a {type(lists[bad[0]]).__name__}, not a list (one entry per box)")
    n = len(lists["classes"])
    for k, v in lists.items():
        if len(v) != n:
            raise PredDet3dError(f"{path}: {k} has {len(v)} entries, classes has {n}")
    for i, name in enumerate(lists["classes"]):
        if not isinstance(name, str):
            raise PredDet3dError(f"{path}: box {i}: classes[{i}] {name!r} is not a class name")
    return {
        "classes": list(lists["classes"]),
        "corners_3d": _numbers(lists["corners_3d"], (n, 8, 3), str(path), "corners_3d"),
        "boxes_center": _numbers(lists["boxes_center"], (n, 3), str(path), "boxes_center"),
        "boxes_yaw": _numbers(lists["boxes_yaw"], (n,), str(path), "boxes_yaw"),
    }


def load_pred_det3d(path: str | Path) -> PredDet3d:
    """Every file of a detections folder (see :func:`find_pred_det3d`), checked.

    A folder with no such file raises :class:`PredDet3dError` (a wrong folder would otherwise
    start every object from the random pose).
    """
    found = find_pred_det3d(path)
    if found is None:
        raise PredDet3dError(f"--detections {path}: not a folder")
    folder, kind = found
    out = PredDet3d(folder, kind)
    inside = folder.resolve()
    files = sorted(folder.glob("*.txt")) if kind == "kitti" else sorted(folder.glob("*/*.json"))
    for f in files:
        if not f.resolve().is_relative_to(inside):
            raise PredDet3dError(f"{f}: a link to {f.resolve()}, outside the --detections folder {folder}")
        if not f.is_file():
            continue  # a folder, or a named pipe (reading one would block forever)
        try:
            checked_inside(folder, f.relative_to(folder), max_bytes=DETECTIONS_FILE_MAX_BYTES)
        except InputFileError as exc:
            raise PredDet3dError(str(exc)) from None
        if kind == "kitti":
            out.images[(KITTI_CAMERA, f.stem)] = read_kitti_pred(f)
        else:
            out.images[(f.parent.name, f.stem)] = read_image_file(f)
    if not out.images:
        expected = "<frame>.txt" if kind == "kitti" else "<CHANNEL>/<image>.json"
        raise PredDet3dError(
            f"--detections {path}: no detections file ({expected}) in {folder}; expected the authors' layout "
            "<dataroot>/pred_det3d/<CHANNEL>/<image>.json (or KITTI's training/pred/<frame>.txt)"
        )
    return out


def read_kitti_pred(path: Path) -> dict:
    """One frame of the authors' KITTI layout: classes (lower case), 2D boxes ``[N, 4]`` and the
    start poses ``R [N, 3, 3]``, ``T [N, 3]`` (box centre, camera 2), from the label lines and the
    frame's ``../calib/<frame>.txt`` (``src/data_kitti.py``'s rule, in our box convention)."""
    from supnerf_bench.formats.kitti import label_to_pose, read_calib, read_labels

    try:
        labels = read_labels(path)
    except (ValueError, UnicodeDecodeError) as exc:
        raise PredDet3dError(str(exc) if str(path) in str(exc) else f"{path}: {exc}") from None
    calib_path = path.parent.parent / "calib" / f"{path.stem}.txt"
    try:
        offset = read_calib(calib_path).cam_from_rect(2)[:3, 3] if labels else np.zeros(3)
    except (OSError, ValueError) as exc:
        raise PredDet3dError(f"{calib_path}: the calibration of {path} cannot be read ({exc})") from None
    poses = [label_to_pose(lab) for lab in labels]
    n = len(labels)
    for i, lab in enumerate(labels):
        numbers = np.concatenate([np.ravel(lab.bbox), np.ravel(poses[i][1])])
        if not np.all(np.abs(numbers) <= FLOAT32_MAX):  # finite in the text, infinite in the models' float32
            raise PredDet3dError(f"{path}: line {i + 1}: a box beyond float32's range ({np.abs(numbers).max():g})")
    return {
        "classes": [lab.type.lower() for lab in labels],
        "boxes2d": np.array([lab.bbox for lab in labels], dtype=np.float64).reshape(n, 4),
        "R": np.array([p[0] for p in poses], dtype=np.float64).reshape(n, 3, 3),
        "T": np.array([p[1] + offset for p in poses], dtype=np.float64).reshape(n, 3),
    }
